"""Residual terms of the track-level refit, vectorised over a track's observed frames.

Every term is whitened (divided by its standard deviation) so that the terms add up to one
negative log-likelihood; the observation terms are robustified here (:func:`robustify`), the motion
prior is not, so that a bad frame is absorbed by the data term instead of bending the motion.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from core.geometry import invert_T
from core.types import VehicleEvidence, _freeze_fields
from tracking.refit.config import RefitConfig

OBS_TERMS = 9
"""Residuals per observed frame: 3 position (along the line of sight, two across), 1 yaw, 4 box
edges (x1, y1, x2, y2), 1 ground contact."""

_MIN_DEPTH_M = 0.1
_OUTLINE_DIRECTIONS = 64
"""Directions whose extreme mesh points stand for the vehicle's outline (:func:`outline_points`)."""


@dataclass(frozen=True)
class ObservationArrays:
    """A track's evidence as arrays (M observed frames), in the order of ``steps``."""

    steps: np.ndarray
    """(M,) int64 index of each observation's step in the track (``Track.frame_indices``)."""
    T_cam_from_world: np.ndarray
    """(M, 4, 4) float64 world -> camera of each frame."""
    intrinsics: np.ndarray
    """(M, 4) float64 fx, fy, cx, cy, pixels."""
    position_cam: np.ndarray
    """(M, 3) float64 the single-frame fit's vehicle origin, camera frame, metres."""
    yaw_world: np.ndarray
    """(M,) float64 the fit's yaw about world Z, radians."""
    box: np.ndarray
    """(M, 4) float64 detection box x1, y1, x2, y2, pixels (0 where unknown)."""
    box_used: np.ndarray
    """(M, 4) bool: the edge is known and not cut by the image border."""
    ground_normal_cam: np.ndarray
    """(M, 3) float64 road plane normal, camera frame."""
    ground_offset: np.ndarray
    """(M,) float64 road plane offset, metres."""
    weight: np.ndarray
    """(M,) float64 square root of the fit confidence (scales the frame's residuals)."""

    def __post_init__(self) -> None:
        _freeze_fields(self, {"steps": np.int64, "T_cam_from_world": np.float64, "intrinsics": np.float64,
                              "position_cam": np.float64, "yaw_world": np.float64, "box": np.float64,
                              "box_used": bool, "ground_normal_cam": np.float64, "ground_offset": np.float64,
                              "weight": np.float64})

    def __len__(self) -> int:
        return len(self.steps)

    @property
    def position_world(self) -> np.ndarray:
        """(M, 3) the fits' vehicle origins in the world frame."""
        T_wc = np.linalg.inv(self.T_cam_from_world)
        return np.einsum("mij,mj->mi", T_wc[:, :3, :3], self.position_cam) + T_wc[:, :3, 3]


def observation_arrays(evidence: Sequence[VehicleEvidence], frame_indices: np.ndarray,
                       cfg: RefitConfig) -> ObservationArrays:
    """Arrays of the evidence whose frame is one of the track's ``frame_indices`` (others are left out)."""
    step_of = {int(f): k for k, f in enumerate(frame_indices)}
    ev = [e for e in evidence if int(e.frame_index) in step_of]
    m = len(ev)
    T_cw = np.stack([invert_T(e.T_world_from_cam) for e in ev]) if m else np.zeros((0, 4, 4))
    T_wv = [e.T_world_from_cam @ e.T_cam_from_vehicle for e in ev]
    box = np.zeros((m, 4))
    used = np.zeros((m, 4), bool)
    for i, e in enumerate(ev):
        if e.box_xyxy is None:
            continue
        box[i] = e.box_xyxy
        b, w, h = cfg.box_border_px, e.camera.width, e.camera.height
        used[i] = [box[i, 0] > b, box[i, 1] > b, box[i, 2] < w - 1 - b, box[i, 3] < h - 1 - b]
    return ObservationArrays(
        steps=np.array([step_of[int(e.frame_index)] for e in ev], np.int64), T_cam_from_world=T_cw,
        intrinsics=np.array([[e.camera.fx, e.camera.fy, e.camera.cx, e.camera.cy] for e in ev]).reshape(m, 4),
        position_cam=np.array([e.T_cam_from_vehicle[:3, 3] for e in ev]).reshape(m, 3),
        yaw_world=np.array([np.arctan2(T[1, 0], T[0, 0]) for T in T_wv]), box=box, box_used=used,
        ground_normal_cam=np.array([e.ground_normal_cam for e in ev]).reshape(m, 3),
        ground_offset=np.array([e.ground_offset_m for e in ev]),
        weight=np.sqrt(np.clip([e.confidence for e in ev], 0.05, 1.0)))


def robustify(r: np.ndarray, loss: str, f_scale: float) -> np.ndarray:
    """Residuals ``r'`` with ``sum(r'**2) == sum(f**2 rho((r/f)**2))`` for scipy's robust losses:
    ``r' = r sqrt(rho(z) / z)``, smooth through 0 (``rho(z) / z -> 1``)."""
    if loss == "linear":
        return r
    z = (r / f_scale) ** 2
    zs = np.maximum(z, 1e-12)
    if loss == "soft_l1":
        rho = 2.0 * (np.sqrt(1.0 + zs) - 1.0)
    elif loss == "huber":
        rho = np.where(zs <= 1.0, zs, 2.0 * np.sqrt(zs) - 1.0)
    elif loss == "cauchy":
        rho = np.log1p(zs)
    else:  # arctan
        rho = np.arctan(zs)
    return r * np.sqrt(np.where(z < 1e-12, 1.0, rho / zs))


def box_corners(dims_lwh: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the vehicle's 3D box in the vehicle frame (origin at the bottom face's centre)."""
    l, w, h = (float(v) for v in dims_lwh)
    x, y, z = np.meshgrid([-l / 2, l / 2], [-w / 2, w / 2], [0.0, h], indexing="ij")
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)


def outline_points(mesh_vertices: np.ndarray | None, dims_lwh: np.ndarray) -> np.ndarray:
    """(P, 3) vehicle-frame points whose image extent is the vehicle's image box: the convex hull
    vertices of its mesh. The 3D box's corners stand out of a car's rounded body (on a generated
    driving clip they pushed the refitted vehicles 0.44 m too far, median); they are used only where
    there is no usable mesh."""
    from scipy.spatial import ConvexHull, QhullError

    v = None if mesh_vertices is None else np.asarray(mesh_vertices, np.float64).reshape(-1, 3)
    if v is None or len(v) < 4 or not np.all(np.isfinite(v)):
        return box_corners(dims_lwh)
    try:
        hull = v[ConvexHull(v).vertices]
    except QhullError:
        return box_corners(dims_lwh)
    # The extreme points along evenly spread directions: a few dozen points instead of the hull's
    # hundreds, with image boxes within a few millimetres' worth of the whole hull's.
    n = _OUTLINE_DIRECTIONS
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5 ** 0.5) * k
    dirs = np.stack([np.sqrt(1.0 - z ** 2) * np.cos(phi), np.sqrt(1.0 - z ** 2) * np.sin(phi), z], axis=1)
    return hull[np.unique(np.argmax(hull @ dirs.T, axis=0))]


def _wrap_half_turn(a: np.ndarray) -> np.ndarray:
    """Angles modulo pi, in [-pi/2, pi/2): a fit's yaw is known up to front and back."""
    return np.mod(a + np.pi / 2, np.pi) - np.pi / 2


def observation_residuals(pos_w: np.ndarray, yaw: np.ndarray, outline: np.ndarray,
                          obs: ObservationArrays, cfg: RefitConfig) -> np.ndarray:
    """(M, OBS_TERMS) whitened, robustified residuals of the poses (``pos_w`` (M, 3) vehicle origins in
    the world, ``yaw`` (M,) radians, one per observation) against the evidence; ``outline``: (P, 3)
    :func:`outline_points` of the vehicle."""
    R, t = obs.T_cam_from_world[:, :3, :3], obs.T_cam_from_world[:, :3, 3]
    p_cam = np.einsum("mij,mj->mi", R, pos_w) + t
    # Position: split along the fitted line of sight (the depth, good to depth_frac of the range) and across.
    rng = np.linalg.norm(obs.position_cam, axis=1)
    ray = obs.position_cam / np.maximum(rng, 1e-6)[:, None]
    d = p_cam - obs.position_cam
    along = np.sum(d * ray, axis=1)
    across = d - along[:, None] * ray
    e1 = np.cross(ray, [0.0, 1.0, 0.0])
    e1 /= np.maximum(np.linalg.norm(e1, axis=1), 1e-9)[:, None]
    e2 = np.cross(ray, e1)
    s_along = np.maximum(cfg.position_floor_m, cfg.depth_frac * rng)
    s_across = np.maximum(cfg.position_floor_m, cfg.lateral_frac * rng)
    r_pos = np.stack([along / s_along, np.sum(across * e1, 1) / s_across, np.sum(across * e2, 1) / s_across], 1)
    r_yaw = _wrap_half_turn(yaw - obs.yaw_world) / cfg.yaw_std
    # Box: the detection box against the image box of the projected vehicle (its bottom edge on the road
    # gives the depth where the fitted depth is poor).
    c, s = np.cos(yaw), np.sin(yaw)
    cw = np.stack([c[:, None] * outline[:, 0] - s[:, None] * outline[:, 1],
                   s[:, None] * outline[:, 0] + c[:, None] * outline[:, 1],
                   np.broadcast_to(outline[:, 2], (len(yaw), len(outline)))], axis=2) + pos_w[:, None, :]
    cc = np.einsum("mij,mkj->mki", R, cw) + t[:, None, :]
    z = np.maximum(cc[..., 2], _MIN_DEPTH_M)
    fx, fy, cx, cy = obs.intrinsics.T
    u = fx[:, None] * cc[..., 0] / z + cx[:, None]
    v = fy[:, None] * cc[..., 1] / z + cy[:, None]
    pred = np.stack([u.min(1), v.min(1), u.max(1), v.max(1)], axis=1)
    r_box = np.where(obs.box_used, (pred - obs.box) / cfg.box_std_px, 0.0)
    r_ground = (np.sum(obs.ground_normal_cam * p_cam, axis=1) + obs.ground_offset) / cfg.ground_std_m
    r = np.concatenate([r_pos, r_yaw[:, None], r_box, r_ground[:, None]], axis=1)
    return robustify(r, cfg.loss, cfg.f_scale) * obs.weight[:, None]


def active_observation_terms(obs: ObservationArrays) -> int:
    """Number of observation residuals that carry evidence (the n of the BIC)."""
    return int(len(obs) * (OBS_TERMS - 4) + obs.box_used.sum())
