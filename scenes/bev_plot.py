"""A bird's-eye view of a captured scene: the camera's path and every track's trajectory on the world
ground plane (X forward at the first frame, Y left), each vehicle's footprint at its first and last
state, static vehicles filled, a 10 m grid. The picture to look at before believing a trajectory
figure: a parked car that slides, a track that jumps or flies off, two tracks for one car."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from core.fsio import write_bytes_atomic
from core.geometry import footprint_corners, matrix_from_quat
from core.types import TrafficScene
from scenes.preview import track_colour

GRID_M = 10.0
MARGIN_PX = 40


def _yaw(q_xyzw: np.ndarray) -> float:
    R = matrix_from_quat(q_xyzw)
    return float(np.arctan2(R[1, 0], R[0, 0]))


def _extent(scene: TrafficScene) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) world XY of the camera path and every state, metres, padded by 5 m."""
    pts = [np.asarray(scene.T_world_from_cam, np.float64)[:, :2, 3]]
    pts += [np.asarray(t.translations, np.float64)[:, :2] for t in scene.tracks if len(t.translations)]
    xy = np.concatenate(pts)
    return xy.min(axis=0) - 5.0, xy.max(axis=0) + 5.0


def bev_mapping(scene: TrafficScene, size_px: int = 900):
    """(to_pixel, width, height, lo, hi) of the view: ``to_pixel((N, 2) world XY, metres) -> (N, 2)
    int32`` pixel (column, row), world X up the picture and Y to the left, one scale for both axes;
    lo/hi the world XY extent shown."""
    lo, hi = _extent(scene)
    span = hi - lo
    scale = (size_px - 2 * MARGIN_PX) / max(span.max(), 1.0)  # pixels per metre
    w = round(span[1] * scale) + 2 * MARGIN_PX
    h = round(span[0] * scale) + 2 * MARGIN_PX

    def to_pixel(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        return np.stack([MARGIN_PX + (hi[1] - xy[:, 1]) * scale, MARGIN_PX + (hi[0] - xy[:, 0]) * scale],
                        axis=1).round().astype(np.int32)

    return to_pixel, w, h, lo, hi


def bev_image(scene: TrafficScene, size_px: int = 900) -> np.ndarray:
    """(H, W, 3) uint8 RGB bird's-eye view of ``scene`` (:func:`bev_mapping`)."""
    px, w, h, lo, hi = bev_mapping(scene, size_px)
    img = np.full((h, w, 3), 24, np.uint8)
    for x in np.arange(np.ceil(lo[0] / GRID_M) * GRID_M, hi[0], GRID_M):
        (a, b) = px(np.array([[x, hi[1]], [x, lo[1]]]))
        cv2.line(img, tuple(a), tuple(b), (60, 60, 60), 1)
        cv2.putText(img, f"{x:.0f} m", (4, int(a[1]) - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (120, 120, 120), 1)
    for y in np.arange(np.ceil(lo[1] / GRID_M) * GRID_M, hi[1], GRID_M):
        (a, b) = px(np.array([[hi[0], y], [lo[0], y]]))
        cv2.line(img, tuple(a), tuple(b), (60, 60, 60), 1)
    cam = px(np.asarray(scene.T_world_from_cam, np.float64)[:, :2, 3])
    cv2.polylines(img, [cam], False, (255, 255, 255), 2)
    cv2.circle(img, tuple(cam[0]), 5, (255, 255, 255), -1)
    for t in scene.tracks:
        if not len(t.translations):
            continue
        colour = track_colour(t.track_id)
        xy = np.asarray(t.translations, np.float64)[:, :2]
        cv2.polylines(img, [px(xy)], False, colour, 1)
        l, wd = float(t.dimensions_lwh[0]), float(t.dimensions_lwh[1])
        for k in {0, len(xy) - 1}:
            corners = px(footprint_corners(xy[k], _yaw(t.quaternions_xyzw[k]), l, wd))
            if t.motion == "static":
                cv2.fillPoly(img, [corners], colour)
            else:
                cv2.polylines(img, [corners], True, colour, 2 if k else 1)
        tip = px(xy[-1])[0]
        cv2.putText(img, str(t.track_id), (int(tip[0]) + 6, int(tip[1])), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1)
    legend = (f"{len(scene.tracks)} tracks ({sum(t.motion == 'static' for t in scene.tracks)} static, filled); "
              f"camera path white; grid {GRID_M:.0f} m")
    cv2.putText(img, legend, (8, h - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (200, 200, 200), 1)
    return img


def write_bev_plot(path: str | os.PathLike, scene: TrafficScene, size_px: int = 900) -> Path:
    """Write :func:`bev_image` as a PNG (atomically)."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(bev_image(scene, size_px), cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return write_bytes_atomic(path, buf.tobytes())
