"""The road's horizon from the video alone (lane and road-edge lines) and the captured camera's horizon.

Lines on the road (lane markings, kerbs, the road's edges) are parallel in the world, so in the image
they meet at a vanishing point on the horizon. Per sampled frame: Canny edges below the upper third,
probabilistic Hough segments of plausible slope (15 to 75 degrees from horizontal, both leanings
needed), and the point that most segment length passes near (RANSAC over segment pairs, then a
least-squares refinement on the inliers). The median over frames is the video's vanishing point.

The captured camera's horizon is the image of the ground plane's line at infinity, ``l = K^-T n``
with ``n`` the ground normal in the camera frame; its row at the principal point's column is what the
preview shows and what is compared with the video's.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.types import CameraIntrinsics


@dataclass(frozen=True)
class VanishingPoint:
    """The road's vanishing point in one image."""

    xy: np.ndarray
    """(2,) float64 pixel (u, v)."""
    support_px: float
    """Total length of the inlier segments, pixels."""
    segments: int
    """Number of inlier segments."""


def road_segments(image_rgb: np.ndarray, top_frac: float = 0.4, bottom_frac: float = 0.92) -> np.ndarray:
    """(S, 4) float64 segments (x1, y1, x2, y2) of plausible road lines in the band of rows
    [top_frac H, bottom_frac H] (the sky and trees above, a car's bonnet below, are left out)."""
    H, W = image_rgb.shape[:2]
    grey = cv2.cvtColor(np.asarray(image_rgb), cv2.COLOR_RGB2GRAY)
    grey = cv2.GaussianBlur(grey, (5, 5), 0)
    edges = cv2.Canny(grey, 60, 150)
    edges[: int(top_frac * H)] = 0
    edges[int(bottom_frac * H):] = 0
    lines = cv2.HoughLinesP(edges, 1, np.pi / 360, threshold=40, minLineLength=max(20, W // 40),
                            maxLineGap=max(5, W // 120))
    if lines is None:
        return np.zeros((0, 4))
    seg = lines[:, 0, :].astype(np.float64)
    ang = np.degrees(np.arctan2(np.abs(seg[:, 3] - seg[:, 1]), np.abs(seg[:, 2] - seg[:, 0])))
    return seg[(ang >= 15) & (ang <= 75)]


def _lines(seg: np.ndarray) -> np.ndarray:
    """(S, 3) homogeneous lines through the segments, normalised so |l . (u, v, 1)| is a pixel distance."""
    p = np.c_[seg[:, :2], np.ones(len(seg))]
    q = np.c_[seg[:, 2:], np.ones(len(seg))]
    line = np.cross(p, q)
    return line / np.maximum(np.linalg.norm(line[:, :2], axis=1, keepdims=True), 1e-12)


def vanishing_point(seg: np.ndarray, image_size: tuple[int, int], tol_px: float | None = None,
                    iterations: int = 300, seed: int = 0) -> VanishingPoint | None:
    """The point most segment length passes within ``tol_px`` of (default 1% of the width), with
    segments leaning both ways among its inliers; None when there is no such point."""
    W, H = image_size
    if len(seg) < 2:
        return None
    tol = tol_px or 0.01 * W
    lines = _lines(seg)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    lean = np.sign((seg[:, 2] - seg[:, 0]) * (seg[:, 3] - seg[:, 1]))
    rng = np.random.default_rng(seed)
    best, best_score = None, 0.0
    for _ in range(iterations):
        i, j = rng.choice(len(seg), 2, replace=False)
        if lean[i] == lean[j]:
            continue
        v = np.cross(lines[i], lines[j])
        if abs(v[2]) < 1e-9:
            continue
        v = v[:2] / v[2]
        if not (-0.5 * W < v[0] < 1.5 * W and -0.5 * H < v[1] < H):
            continue
        inl = np.abs(lines @ np.r_[v, 1.0]) < tol
        if not (np.any(inl & (lean > 0)) and np.any(inl & (lean < 0))):
            continue
        score = float(length[inl].sum())
        if score > best_score:
            best, best_score = v, score
    if best is None:
        return None
    inl = np.abs(lines @ np.r_[best, 1.0]) < tol
    # Least squares: min sum w (a u + b v + c)^2 over the inliers, weighted by segment length.
    A, c, w = lines[inl, :2], lines[inl, 2], length[inl]
    sol, *_ = np.linalg.lstsq(A * w[:, None], -c * w, rcond=None)
    return VanishingPoint(xy=sol, support_px=float(length[inl].sum()), segments=int(inl.sum()))


def video_vanishing_point(images, image_size: tuple[int, int]) -> dict | None:
    """Median vanishing point over several frames: {'u', 'v', 'frames', 'spread_v_px'} or None."""
    vps = [vp for img in images if (vp := vanishing_point(road_segments(img), image_size)) is not None]
    if not vps:
        return None
    xy = np.array([vp.xy for vp in vps])
    med = np.median(xy, axis=0)
    return {"u": float(med[0]), "v": float(med[1]), "frames": len(vps),
            "spread_v_px": float(np.median(np.abs(xy[:, 1] - med[1]))) if len(vps) > 1 else None}


def horizon_row(T_world_from_cam: np.ndarray, cam: CameraIntrinsics, u: float | None = None) -> float | None:
    """Row of the captured ground plane's horizon at column ``u`` (default cx); None if it has none
    (a camera looking straight down or up)."""
    n_cam = np.asarray(T_world_from_cam)[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # world up, camera frame
    line = np.linalg.inv(cam.K).T @ n_cam
    u = cam.cx if u is None else u
    if abs(line[1]) < 1e-12:
        return None
    return float(-(line[0] * u + line[2]) / line[1])


def horizon_check(scene, vps: list[tuple[int, VanishingPoint | None]], cam: CameraIntrinsics) -> dict | None:
    """The captured horizon against the video's: per frame with a vanishing point, the scene camera's
    horizon row at the point's column minus the point's row. {'frames', 'video_row_px',
    'scene_row_px', 'error_px' (median signed, + = scene's horizon lower), 'abs_error_px' (median)}."""
    index = {int(f): i for i, f in enumerate(scene.frame_indices)}
    rows = []
    for f, vp in vps:
        if vp is None or int(f) not in index:
            continue
        r = horizon_row(scene.T_world_from_cam[index[int(f)]], cam, float(vp.xy[0]))
        if r is not None:
            rows.append((float(vp.xy[1]), r))
    if not rows:
        return None
    a = np.array(rows)
    err = a[:, 1] - a[:, 0]
    return {"frames": len(a), "video_row_px": float(np.median(a[:, 0])), "scene_row_px": float(np.median(a[:, 1])),
            "error_px": float(np.median(err)), "abs_error_px": float(np.median(np.abs(err)))}
