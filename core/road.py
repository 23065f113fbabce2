"""The camera over the road: its pose above a flat ground and the road plane in its frame, written once.

Conventions (docs/design.md#world-frame-and-ground-plane): the world is Z up with its origin on the
ground below the camera; pitch is positive when the camera looks down, roll turns the image clockwise
as seen by the camera; ``R_world_from_cam = R_WORLD_FROM_CAM_LEVEL @ rot_x(-pitch) @ rot_z(roll)``. The
road plane in the camera frame is ``GroundPlane(n, d)`` with ``n . X + d = 0``, ``n`` the unit up
normal and ``d`` the camera's height above the road (metres).
"""

from __future__ import annotations

import math

import numpy as np

from core.geometry import R_WORLD_FROM_CAM_LEVEL, make_T, rot_x, rot_z
from core.types import GroundPlane


def camera_rotation(pitch_rad: float, roll_rad: float = 0.0) -> np.ndarray:
    """(3, 3) R_world_from_cam of a camera pitched down by ``pitch_rad`` and rolled by ``roll_rad``
    (world X along the camera's forward direction projected on the ground)."""
    return R_WORLD_FROM_CAM_LEVEL @ rot_x(-pitch_rad) @ rot_z(roll_rad)


def camera_pose(height_m: float, pitch_rad: float = 0.0, roll_rad: float = 0.0) -> np.ndarray:
    """(4, 4) T_world_from_cam, camera ``height_m`` above the world origin."""
    return make_T(camera_rotation(pitch_rad, roll_rad), [0.0, 0.0, height_m])


def ground_normal(pitch_rad: float, roll_rad: float = 0.0) -> np.ndarray:
    """(3,) unit up normal of the ground in the camera frame (row 2 of R_world_from_cam)."""
    return camera_rotation(pitch_rad, roll_rad)[2].copy()


def ground_plane(height_m: float, pitch_rad: float = 0.0, roll_rad: float = 0.0) -> GroundPlane:
    """Road plane (n, d) in the camera frame of a camera ``height_m`` above flat ground; a camera
    pitched down sees the up normal tilted towards it (negative z). Points on the road satisfy
    ``n . X = -height_m``."""
    return GroundPlane(ground_normal(pitch_rad, roll_rad), float(height_m))


def ground_plane_from_pose(T_world_from_cam: np.ndarray, ground_z: float = 0.0) -> GroundPlane:
    """Road plane (n, d) in the camera frame of the world plane z = ground_z (n points up)."""
    R, t = T_world_from_cam[:3, :3], T_world_from_cam[:3, 3]
    # z_w = e_z . (R X_c + t) = ground_z  <=>  (R^T e_z) . X_c + (t_z - ground_z) = 0
    return GroundPlane(R[2, :].copy(), float(t[2] - ground_z))


def pitch_words(pitch_down_rad: float, std_rad: float | None = None) -> str:
    """'pitch 3.03 deg up' for a pitch of -3.03 degrees down (optionally '+- 0.10'): no sign to decode."""
    deg = math.degrees(pitch_down_rad)
    spread = "" if std_rad is None else f" +- {math.degrees(std_rad):.2f}"
    return f"pitch {abs(deg):.2f}{spread} deg {'down' if deg >= 0 else 'up'}"
