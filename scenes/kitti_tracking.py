"""All tracks as KITTI tracking-format text (one sequence), for standard evaluators.

One line per track state, sorted by frame then track id, 17 fields plus a score::

    frame track_id type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y score

* ``x y z`` is the bottom centre of the 3D box in the camera frame of that frame (our vehicle-frame
  origin, transformed by the camera pose), ``rotation_y`` the yaw about camera y; both via
  :func:`perceive.geometry.T_cam_from_vehicle_to_kitti` (roll and pitch are dropped, as in KITTI).
* ``alpha = rotation_y - atan2(x, z)`` (observation angle), wrapped to [-pi, pi].
* The 2D box is the image-clipped bounding rectangle of the projected 3D box corners; ``truncated``
  is 0 when the projection lies inside the image, 1 when it is cut by the border, 2 when the box is
  mostly (> 50 %) outside or behind the camera. ``occluded`` is 3 (unknown): the capture does not
  estimate occlusion.
* States of a track outside the camera's view (box entirely behind it or off-image) are skipped.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perceive.fsio import check_output_file, write_text_atomic
from perceive.geometry import T_cam_from_vehicle_to_kitti, invert_T, make_T, matrix_from_quat
from perceive.types import CameraIntrinsics, TrafficScene

KITTI_TYPE = {"coupe": "Car", "hatchback": "Car", "notchback": "Car", "suv": "Car", "mpv": "Car",
              "pickup": "Car", "van": "Van"}
"""KITTI class per vehicle type (KITTI labels minivans and SUVs as Car, vans as Van)."""


@dataclass(frozen=True)
class KittiRow:
    """One parsed line of a KITTI tracking file."""

    frame: int
    track_id: int
    type: str
    truncated: int
    occluded: int
    alpha: float
    box_xyxy: tuple[float, float, float, float]
    dimensions_hwl: tuple[float, float, float]
    location: tuple[float, float, float]
    rotation_y: float
    score: float | None


def box_corners(lwh: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a vehicle-frame box (origin at the bottom-face centre)."""
    l, w, h = (float(v) for v in lwh)
    xs, ys, zs = np.meshgrid([-l / 2, l / 2], [-w / 2, w / 2], [0.0, h], indexing="ij")
    return np.stack([xs.ravel(), ys.ravel(), zs.ravel()], axis=1)


def project_box(T_cam_from_vehicle: np.ndarray, lwh: np.ndarray, cam: CameraIntrinsics
                ) -> tuple[np.ndarray, int] | None:
    """(clipped box (4,), truncation level) of a 3D box, or None when nothing of it is in view."""
    c = box_corners(lwh) @ T_cam_from_vehicle[:3, :3].T + T_cam_from_vehicle[:3, 3]
    front = c[:, 2] > 0.1
    if not front.any():
        return None
    uv = (c[front, :2] / c[front, 2:3]) * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    raw = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
    # Pixel edges are at -0.5 and W - 0.5 (OpenCV centres), KITTI boxes use the same pixel grid.
    clipped = np.clip(raw, [-0.5, -0.5, -0.5, -0.5], [cam.width - 0.5, cam.height - 0.5] * 2)
    area = (clipped[2] - clipped[0]) * (clipped[3] - clipped[1])
    if area <= 0:
        return None
    raw_area = max((raw[2] - raw[0]) * (raw[3] - raw[1]), 1e-9)
    if not front.all() or area < 0.5 * raw_area:
        level = 2 if (area < 0.5 * raw_area) else 1
    else:
        level = 0 if np.allclose(raw, clipped) else 1
    return clipped, level


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def kitti_rows(scene: TrafficScene) -> list[KittiRow]:
    """The rows of every track state that is in the camera's view, by frame then track id."""
    pose_by_frame = {int(f): T for f, T in zip(scene.frame_indices, scene.T_world_from_cam)}
    rows = []
    for track in scene.tracks:
        for f, t, q in zip(track.frame_indices, track.translations, track.quaternions_xyzw):
            T_wc = pose_by_frame.get(int(f))
            if T_wc is None:
                continue
            T_cv = invert_T(T_wc) @ make_T(matrix_from_quat(q), t)
            proj = project_box(T_cv, track.dimensions_lwh, scene.camera)
            if proj is None:
                continue
            box, level = proj
            loc, ry = T_cam_from_vehicle_to_kitti(T_cv)
            l, w, h = (float(v) for v in track.dimensions_lwh)
            rows.append(KittiRow(frame=int(f), track_id=int(track.track_id), type=KITTI_TYPE[track.vehicle_type],
                                 truncated=level, occluded=3, alpha=_wrap(ry - np.arctan2(loc[0], loc[2])),
                                 box_xyxy=tuple(float(v) for v in box), dimensions_hwl=(h, w, l),
                                 location=tuple(float(v) for v in loc), rotation_y=_wrap(ry),
                                 score=float(track.confidence)))
    rows.sort(key=lambda r: (r.frame, r.track_id))
    return rows


def format_row(r: KittiRow) -> str:
    fields = [str(r.frame), str(r.track_id), r.type, str(r.truncated), str(r.occluded), f"{r.alpha:.6f}",
              *(f"{v:.2f}" for v in r.box_xyxy), *(f"{v:.4f}" for v in r.dimensions_hwl),
              *(f"{v:.4f}" for v in r.location), f"{r.rotation_y:.6f}"]
    if r.score is not None:
        fields.append(f"{r.score:.6f}")
    return " ".join(fields)


def kitti_text(scene: TrafficScene) -> str:
    return "".join(format_row(r) + "\n" for r in kitti_rows(scene))


def write_kitti_tracking(scene: TrafficScene, out_path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write the tracks as one KITTI tracking sequence file (.txt), atomically."""
    out = check_output_file(out_path, overwrite=overwrite)
    return write_text_atomic(out, kitti_text(scene))


def parse_kitti_tracking(text: str) -> list[KittiRow]:
    """Parse KITTI tracking lines (17 fields, or 18 with a score); blank lines are skipped."""
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        p = line.split()
        if not p:
            continue
        if len(p) not in (17, 18):
            raise ValueError(f"line {n}: expected 17 or 18 fields, got {len(p)}")
        v = [float(x) for x in p[5:17]]
        rows.append(KittiRow(frame=int(p[0]), track_id=int(p[1]), type=p[2], truncated=int(float(p[3])),
                             occluded=int(float(p[4])), alpha=v[0], box_xyxy=tuple(v[1:5]),
                             dimensions_hwl=tuple(v[5:8]), location=tuple(v[8:11]), rotation_y=v[11],
                             score=float(p[17]) if len(p) == 18 else None))
    return rows
