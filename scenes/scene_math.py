"""Shared maths of the scene exporters: time codes, camera models and per-track visibility.

Pure functions on :mod:`core.types` objects. Time code = frame index (``TrafficScene``); a time
in seconds is ``frame_index / fps`` in every format (USD ``timeCodesPerSecond = fps``, glTF
animation times, OpenSCENARIO trajectory times after subtracting the first frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.types import CameraIntrinsics, TrafficScene

T_CV_FROM_GLCAM = np.diag([1.0, -1.0, -1.0, 1.0])
"""(4, 4) OpenCV camera <- USD/glTF camera (x right, y up, looking along -z): flip y and z."""

FILM_WIDTH_MM = 36.0
"""Horizontal aperture written for every camera (a full-frame film back, what DCC tools expect);
the focal length is scaled to it, so only the ratio carries the intrinsics."""


@dataclass(frozen=True)
class FilmCamera:
    """Pinhole intrinsics in film-back terms (USD ``UsdGeom.Camera``, Blender), millimetres."""

    focal_length: float
    """Focal length, mm (USD: tenths of a scene unit, read by tools as mm)."""
    horizontal_aperture: float
    """Film width, mm."""
    vertical_aperture: float
    """Film height, mm."""
    horizontal_offset: float
    """Film-back shift to the right, mm: the principal point's offset from the image centre."""
    vertical_offset: float
    """Film-back shift upwards, mm."""


def film_camera(cam: CameraIntrinsics, film_width_mm: float = FILM_WIDTH_MM) -> FilmCamera:
    """Film-back parameters reproducing ``cam``'s projection (no distortion).

    With the film window [offset - aperture / 2, offset + aperture / 2] (USD's Gf.Camera), the
    optical axis lands on pixel (cx, cy) when the offsets are -(cx - (W - 1) / 2) * W_film / W and
    +(cy - (H - 1) / 2) * H_film / H (film y is up, pixel v is down; OpenCV pixel centres at integers).
    """
    mm_per_px_x = film_width_mm / cam.width
    focal = cam.fx * mm_per_px_x
    vertical = focal * cam.height / cam.fy
    return FilmCamera(
        focal_length=float(focal), horizontal_aperture=float(film_width_mm), vertical_aperture=float(vertical),
        horizontal_offset=float(-(cam.cx - (cam.width - 1) / 2.0) * mm_per_px_x),
        vertical_offset=float((cam.cy - (cam.height - 1) / 2.0) * vertical / cam.height),
    )


def camera_is_static(T_world_from_cam: np.ndarray, tol: float = 1e-9) -> bool:
    """True when every pose in the (N, 4, 4) stack equals the first within ``tol``."""
    T = np.asarray(T_world_from_cam)
    return bool(len(T) <= 1 or np.max(np.abs(T - T[0])) <= tol)


def time_s(frame_index: np.ndarray | int, fps: float) -> np.ndarray:
    """Seconds of frame indices (time code / fps)."""
    return np.asarray(frame_index, dtype=np.float64) / float(fps)


def visibility_keys(track_frames: np.ndarray, scene_frames: np.ndarray) -> list[tuple[int, bool]]:
    """Held (step) visibility keys of a track over the scene: (frame index, visible) pairs.

    Invisible from the scene start until the track's first frame, visible until its last, invisible
    again from the frame after it. Keys that would say nothing (track covering the whole clip) are
    left out, but there is always at least the key at the track's first frame.
    """
    first, last = int(track_frames[0]), int(track_frames[-1])
    s0, s1 = int(scene_frames[0]), int(scene_frames[-1])
    keys = []
    if first > s0:
        keys.append((s0, False))
    keys.append((first, True))
    if last < s1:
        keys.append((last + 1, False))
    return keys


def scene_extent_xy(scene: TrafficScene) -> tuple[np.ndarray, np.ndarray]:
    """(min (2,), max (2,)) of all track positions and camera centres on the ground, metres."""
    pts = [np.asarray(scene.T_world_from_cam)[:, :2, 3]]
    pts += [np.asarray(t.translations)[:, :2] for t in scene.tracks if len(t.translations)]
    allp = np.concatenate(pts, axis=0)
    return allp.min(axis=0), allp.max(axis=0)


def gated_matches(cost: np.ndarray, ok: np.ndarray) -> list[tuple[int, int]]:
    """(row, column) pairs of a one-to-one assignment that has as many allowed pairs (``ok``) as
    possible and, among those, the least total ``cost``. Plain ``linear_sum_assignment`` on the raw
    cost assigns every row it can, so a pair beyond a gate can displace an allowed one (a near match
    traded for a lower total); pairs outside the gate are priced out instead."""
    from scipy.optimize import linear_sum_assignment

    cost = np.asarray(cost, np.float64)
    ok = np.asarray(ok, bool)
    if cost.size == 0 or not ok.any():
        return []
    # Any price above the sum of all allowed costs' spread makes one more allowed pair always win.
    span = float(np.ptp(cost[ok])) if ok.sum() > 1 else 0.0
    gated = np.where(ok, cost, float(cost[ok].max()) + (span + 1.0) * (min(cost.shape) + 1))
    rows, cols = linear_sum_assignment(gated)
    return [(int(r), int(c)) for r, c in zip(rows, cols) if ok[r, c]]
