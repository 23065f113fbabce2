"""KITTI object (``label_2/``, ``calib/``), KITTI tracking and ApolloCar3D-style pose exports.

The synthetic camera *is* KITTI's rectified camera 2: ``P2 = [K | 0]``, ``R0_rect = I``; P0, P1, P3
are written with the same K (P3 with KITTI's 0.54 m stereo baseline) so readers that expect all
lines find them. ``Tr_velo_to_cam`` maps a LiDAR-style frame (x forward, y left, z up) with the same
origin to the camera. Label lines follow the devkit (see :mod:`perceive.formats.kitti`).
"""

from __future__ import annotations

import json

import numpy as np

from core.types import CameraIntrinsics
from perceive.formats.kitti import KittiObject, format_line

R_CAM_FROM_VELO = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def _row(a) -> str:
    return " ".join(f"{float(v):.12e}" for v in np.asarray(a, np.float64).reshape(-1))


def calib_text(cam: CameraIntrinsics) -> str:
    K = cam.K
    P = np.hstack([K, np.zeros((3, 1))])
    P3 = P.copy()
    P3[0, 3] = -0.54 * K[0, 0]
    Tr = np.hstack([R_CAM_FROM_VELO, np.zeros((3, 1))])
    Timu = np.hstack([np.eye(3), np.zeros((3, 1))])
    return (f"P0: {_row(P)}\nP1: {_row(P3)}\nP2: {_row(P)}\nP3: {_row(P3)}\nR0_rect: {_row(np.eye(3))}\n"
            f"Tr_velo_to_cam: {_row(Tr)}\nTr_imu_to_velo: {_row(Timu)}\n")


def kitti_object(fields: dict) -> KittiObject:
    return KittiObject(type=fields["type"], truncated=float(fields["truncated"]), occluded=int(fields["occluded"]),
                       alpha=float(fields["alpha"]), bbox=tuple(float(b) for b in fields["bbox"]),
                       dimensions=tuple(float(d) for d in fields["dimensions"]),
                       location=tuple(float(c) for c in fields["location"]), rotation_y=float(fields["rotation_y"]))


def label_text(objects: list[dict]) -> str:
    return "".join(format_line(kitti_object(o)) + "\n" for o in objects)


def tracking_line(frame: int, track_id: int, fields: dict) -> str:
    """KITTI tracking label line: ``frame track_id type truncated occluded alpha bbox dims loc ry``.

    In the tracking benchmark ``truncated`` is an integer (0, 1, 2 = not, partly, largely truncated).
    """
    o = kitti_object(fields)
    t = float(fields["truncated"])
    trunc_level = 0 if t <= 0.05 else (1 if t <= 0.5 else 2)
    body = format_line(o).split(" ", 3)[3]  # drop type truncated occluded, keep alpha onwards
    return f"{frame} {track_id} {o.type} {trunc_level} {o.occluded} {body}"


def apollo_json(cars: list[dict]) -> str:
    """ApolloCar3D-style pose list (one JSON per image): pose, area, visible_rate, plus our shape."""
    # One line per car: the C encoder (indenting is pure Python and several times slower).
    return "[\n" + ",\n".join(json.dumps(c, sort_keys=True) for c in cars) + "\n]\n"
