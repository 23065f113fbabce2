"""Residual terms of the track-level refit, vectorised over a track's observed frames.

Every term is whitened (divided by its standard deviation) so that the terms add up to one
negative log-likelihood; the observation terms are robustified here (:func:`robustify`), the motion
prior is not, so that a bad frame is absorbed by the data term instead of bending the motion.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from core.geometry import invert_T, surface_points
from core.types import VehicleEvidence, VehicleMesh, _freeze_fields
from tracking.refit.config import RefitConfig

OBS_TERMS = 9
"""Residuals per observed frame before the dense ones: 3 position (along the line of sight, two
across), 1 yaw, 4 box edges (x1, y1, x2, y2), 1 ground contact; then (u, v) of each dense
correspondence (:attr:`ObservationArrays.rows_per_frame`)."""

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
    dense_pixels: np.ndarray
    """(M, N, 2) float64 image pixels (u, v) of each frame's dense correspondences (N the most any
    frame has, at most ``RefitConfig.dense_points``; 0 where unused)."""
    dense_points: np.ndarray
    """(M, N, 3) float64 their points on the track's one mesh, vehicle frame, metres."""
    dense_used: np.ndarray
    """(M, N) bool: the correspondence exists."""
    position_used: np.ndarray
    """(M,) bool: the frame's fitted-position terms count (False where the dense terms replace them,
    ``RefitConfig.dense_replaces_position``)."""

    def __post_init__(self) -> None:
        _freeze_fields(self, {"steps": np.int64, "T_cam_from_world": np.float64, "intrinsics": np.float64,
                              "position_cam": np.float64, "yaw_world": np.float64, "box": np.float64,
                              "box_used": bool, "ground_normal_cam": np.float64, "ground_offset": np.float64,
                              "weight": np.float64, "dense_pixels": np.float64, "dense_points": np.float64,
                              "dense_used": bool, "position_used": bool})

    def __len__(self) -> int:
        return len(self.steps)

    @property
    def rows_per_frame(self) -> int:
        """Residuals per observed frame: OBS_TERMS, then two (u, v) per dense correspondence."""
        return OBS_TERMS + 2 * self.dense_pixels.shape[1]

    @property
    def position_world(self) -> np.ndarray:
        """(M, 3) the fits' vehicle origins in the world frame."""
        T_wc = np.linalg.inv(self.T_cam_from_world)
        return np.einsum("mij,mj->mi", T_wc[:, :3, :3], self.position_cam) + T_wc[:, :3, 3]


def _dense_arrays(ev: Sequence[VehicleEvidence], mesh: VehicleMesh | None, template: str, cfg: RefitConfig
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M, N, 2) pixels, (M, N, 3) vehicle-frame points and (M, N) mask of the evidence's dense
    correspondences. A point is re-expressed on the track's ``mesh`` (same face, same barycentrics)
    where the frame was fitted with the track's ``template``, so that one shape explains every frame;
    otherwise the frame's own fitted point is used."""
    n = 0 if not cfg.dense else min(cfg.dense_points, max((len(e.samples) for e in ev if e.samples is not None),
                                                          default=0))
    pix, pts, used = np.zeros((len(ev), n, 2)), np.zeros((len(ev), n, 3)), np.zeros((len(ev), n), bool)
    if n == 0:
        return pix, pts, used
    for i, e in enumerate(ev):
        smp = e.samples
        if smp is None or len(smp) == 0:
            continue
        k = min(n, len(smp))
        pix[i, :k] = smp.pixels[:k]
        faces = smp.faces[:k].astype(np.int64)
        if mesh is not None and e.template == template and faces.max() < len(mesh.faces):
            pts[i, :k] = surface_points(mesh.vertices, mesh.faces, faces, smp.bary[:k])
        else:
            pts[i, :k] = smp.points_vehicle[:k]
        used[i, :k] = True
    return pix, pts, used


def observation_arrays(evidence: Sequence[VehicleEvidence], frame_indices: np.ndarray,
                       cfg: RefitConfig, mesh: VehicleMesh | None = None, template: str = "car"
                       ) -> ObservationArrays:
    """Arrays of the evidence whose frame is one of the track's ``frame_indices`` (others are left out);
    ``mesh`` and ``template``: the track's one shape, on which the dense correspondences are placed."""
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
    d_pix, d_pts, d_used = _dense_arrays(ev, mesh, template, cfg)
    position_used = (np.ones(m, bool) if not cfg.dense_replaces_position
                     else d_used.sum(axis=1) < cfg.dense_min_points)
    return ObservationArrays(
        steps=np.array([step_of[int(e.frame_index)] for e in ev], np.int64), T_cam_from_world=T_cw,
        intrinsics=np.array([[e.camera.fx, e.camera.fy, e.camera.cx, e.camera.cy] for e in ev]).reshape(m, 4),
        position_cam=np.array([e.T_cam_from_vehicle[:3, 3] for e in ev]).reshape(m, 3),
        yaw_world=np.array([np.arctan2(T[1, 0], T[0, 0]) for T in T_wv]), box=box, box_used=used,
        ground_normal_cam=np.array([e.ground_normal_cam for e in ev]).reshape(m, 3),
        ground_offset=np.array([e.ground_offset_m for e in ev]),
        weight=np.sqrt(np.clip([e.confidence for e in ev], 0.05, 1.0)), dense_pixels=d_pix, dense_points=d_pts,
        dense_used=d_used, position_used=position_used)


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
    """(M, ``obs.rows_per_frame``) whitened, robustified residuals of the poses (``pos_w`` (M, 3) vehicle origins in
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
    r_pos = np.where(obs.position_used[:, None], r_pos, 0.0)
    r_yaw = _wrap_half_turn(yaw - obs.yaw_world) / cfg.yaw_std
    # Box: the detection box against the image box of the projected vehicle (its bottom edge on the road
    # gives the depth where the fitted depth is poor).
    u, v = _project(np.broadcast_to(outline, (len(yaw),) + outline.shape), pos_w, yaw, obs)
    pred = np.stack([u.min(1), v.min(1), u.max(1), v.max(1)], axis=1)
    r_box = np.where(obs.box_used, (pred - obs.box) / cfg.box_std_px, 0.0)
    r_ground = (np.sum(obs.ground_normal_cam * p_cam, axis=1) + obs.ground_offset) / cfg.ground_std_m
    # Dense: every kept correspondence's point on the track's one shape reprojected with the step's pose.
    du, dv = _project(obs.dense_points, pos_w, yaw, obs)
    r_dense = np.where(obs.dense_used[..., None], np.stack([du, dv], axis=2) - obs.dense_pixels, 0.0)
    r = np.concatenate([r_pos, r_yaw[:, None], r_box, r_ground[:, None],
                        r_dense.reshape(len(yaw), -1) / cfg.dense_std_px], axis=1)
    return robustify(r, cfg.loss, cfg.f_scale) * obs.weight[:, None]


def _project(points_v: np.ndarray, pos_w: np.ndarray, yaw: np.ndarray, obs: ObservationArrays
             ) -> tuple[np.ndarray, np.ndarray]:
    """(M, P) image u and v of (M, P, 3) vehicle-frame points under each frame's pose (``pos_w`` (M, 3),
    ``yaw`` (M,) about world Z) and camera."""
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    pw = np.stack([c * points_v[..., 0] - s * points_v[..., 1], s * points_v[..., 0] + c * points_v[..., 1],
                   points_v[..., 2]], axis=2) + pos_w[:, None, :]
    pc = np.einsum("mij,mkj->mki", obs.T_cam_from_world[:, :3, :3], pw) + obs.T_cam_from_world[:, None, :3, 3]
    z = np.maximum(pc[..., 2], _MIN_DEPTH_M)
    fx, fy, cx, cy = obs.intrinsics.T
    return fx[:, None] * pc[..., 0] / z + cx[:, None], fy[:, None] * pc[..., 1] / z + cy[:, None]


def active_observation_terms(obs: ObservationArrays) -> int:
    """Number of observation residuals that carry evidence (the n of the BIC)."""
    return int(len(obs) * (OBS_TERMS - 7) + 3 * obs.position_used.sum() + obs.box_used.sum()
               + 2 * obs.dense_used.sum())
