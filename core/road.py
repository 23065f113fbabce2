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


def road_axes(plane: GroundPlane) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The camera's road frame in the camera frame: (foot, forward, left), each (3,) float64. ``foot``
    is the road point below the camera centre; ``forward`` the optical axis projected on the road
    (unit); ``left`` = normal x forward (unit, the camera's left on the road). A road point at lateral
    offset t (left, metres) and distance b ahead is ``foot + t left + b forward``."""
    n = np.asarray(plane.normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    forward = np.array([0.0, 0.0, 1.0]) - n[2] * n
    forward /= np.linalg.norm(forward)
    return -float(plane.offset) * n, forward, np.cross(n, forward)


def road_points_in_camera(plane: GroundPlane, t: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3) camera-frame points of the road at lateral offsets ``t`` (left) and distances ``b``
    ahead (metres; arrays broadcast together), in the frame of :func:`road_axes`."""
    foot, forward, left = road_axes(plane)
    t, b = np.broadcast_arrays(np.asarray(t, dtype=np.float64), np.asarray(b, dtype=np.float64))
    return foot + t[..., None] * left + b[..., None] * forward


def pitch_words(pitch_down_rad: float, std_rad: float | None = None) -> str:
    """'pitch 3.03 deg up' for a pitch of -3.03 degrees down (optionally '+- 0.10'): no sign to decode."""
    deg = math.degrees(pitch_down_rad)
    spread = "" if std_rad is None else f" +- {math.degrees(std_rad):.2f}"
    return f"pitch {abs(deg):.2f}{spread} deg {'down' if deg >= 0 else 'up'}"


# The plan view of a road (OpenDRIVE's reference line): a chain of pieces of constant curvature, each
# (length m, curvature 1/m; 0 is a straight line), from a start point and heading in the world's x, y.
# Arc length s runs along the chain, t is the lateral offset to its left (OpenDRIVE's s, t).

STRAIGHT_CURVATURE = 1e-6
"""Curvatures below this (1/m) are straight lines (off by 5 mm over 100 m)."""


def arc_points(x, y, h, k, u) -> np.ndarray:
    """(K, 3) x, y, heading (rad) at distances ``u`` (metres) along arcs of curvature ``k`` (1/m)
    that start at (x, y) with heading ``h``; each argument a scalar or K values."""
    x, y, h, k, u = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (x, y, h, k, u)))
    hu = h + k * u
    straight = np.abs(k) < STRAIGHT_CURVATURE
    k_safe = np.where(straight, 1.0, k)
    # below STRAIGHT_CURVATURE the series to first order in k (off by k^2 u^3 / 6: a micrometre at
    # 100 m) keeps the points differentiable in k at 0, which a fit of curvatures starting from
    # straight lines needs
    px = np.where(straight, x + u * np.cos(h) - 0.5 * k * u**2 * np.sin(h), x + (np.sin(hu) - np.sin(h)) / k_safe)
    py = np.where(straight, y + u * np.sin(h) + 0.5 * k * u**2 * np.cos(h), y - (np.cos(hu) - np.cos(h)) / k_safe)
    return np.stack([px, py, hu], axis=-1).reshape(-1, 3)


def _arc_end(x: float, y: float, h: float, k: float, u: float) -> tuple[float, float, float]:
    """:func:`arc_points` of one point, in scalars."""
    hu = h + k * u
    if abs(k) < STRAIGHT_CURVATURE:
        return (x + u * math.cos(h) - 0.5 * k * u * u * math.sin(h),
                y + u * math.sin(h) + 0.5 * k * u * u * math.cos(h), hu)
    return x + (math.sin(hu) - math.sin(h)) / k, y - (math.cos(hu) - math.cos(h)) / k, hu


def arc_chain_points(start_xy, start_heading: float, segments, s: np.ndarray) -> np.ndarray:
    """(K, 3) x, y, heading of a chain of arcs ``segments`` ((length, curvature), ...) at arc lengths
    ``s``; before the start and past the end the first and last pieces are extended."""
    s = np.asarray(s, dtype=np.float64).reshape(-1)
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 2)
    starts = np.r_[0.0, np.cumsum(seg[:, 0])[:-1]]
    pose = (float(start_xy[0]), float(start_xy[1]), float(start_heading))
    poses = [pose]  # the start pose of every piece, one piece after the other (scalars: fast)
    for length, k in seg[:-1].tolist():
        pose = _arc_end(*pose, k, length)
        poses.append(pose)
    poses = np.asarray(poses)
    idx = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(seg) - 1)
    return arc_points(poses[idx, 0], poses[idx, 1], poses[idx, 2], seg[idx, 1], s - starts[idx])


def arc_chain_world(start_xy, start_heading: float, segments, st: np.ndarray) -> np.ndarray:
    """(K, 3) world x, y and the chain's heading at road coordinates ``st`` (K, 2): s along the
    chain, t to its left (metres)."""
    st = np.asarray(st, dtype=np.float64).reshape(-1, 2)
    ref = arc_chain_points(start_xy, start_heading, segments, st[:, 0])
    left = np.stack([-np.sin(ref[:, 2]), np.cos(ref[:, 2])], axis=1)
    return np.concatenate([ref[:, :2] + st[:, 1:2] * left, ref[:, 2:]], axis=1)


def arc_chain_coordinates(start_xy, start_heading: float, segments, xy: np.ndarray,
                          step_m: float = 0.25) -> np.ndarray:
    """(K, 2) road coordinates (s, t; metres) of world points ``xy`` (K, 2) on a chain of arcs: the
    nearest of the chain's points sampled every ``step_m``, then Newton steps on the foot point (the
    tangent projection scaled by 1 / (1 - k t) on an arc), exact to well under a micrometre. Points
    beyond the ends get s < 0 or s > the chain's length."""
    from scipy.spatial import cKDTree

    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    total = float(sum(length for length, _ in segments))
    s_grid = np.linspace(0.0, total, max(2, int(np.ceil(total / step_m)) + 1))
    ref = arc_chain_points(start_xy, start_heading, segments, s_grid)
    s = s_grid[cKDTree(ref[:, :2]).query(xy)[1]] if len(xy) else np.zeros(0)
    lengths = np.array([length for length, _ in segments], dtype=np.float64)
    starts = np.r_[0.0, np.cumsum(lengths)[:-1]]
    curvature = np.array([k for _, k in segments], dtype=np.float64)
    for _ in range(6):
        at = arc_chain_points(start_xy, start_heading, segments, s)
        rel = xy - at[:, :2]
        along = rel[:, 0] * np.cos(at[:, 2]) + rel[:, 1] * np.sin(at[:, 2])
        t = np.cos(at[:, 2]) * rel[:, 1] - np.sin(at[:, 2]) * rel[:, 0]
        k = curvature[np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(segments) - 1)]
        # 1 - k t > 0 off the centre of curvature; the clip keeps a far point's step bounded
        s = s + along / np.clip(1.0 - k * t, 0.2, None)
    at = arc_chain_points(start_xy, start_heading, segments, s)
    rel = xy - at[:, :2]
    t = np.cos(at[:, 2]) * rel[:, 1] - np.sin(at[:, 2]) * rel[:, 0]
    return np.stack([s, t], axis=1)
