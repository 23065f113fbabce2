"""Ego-motion refined by a sliding-window bundle adjustment over the road, the background and parked cars.

Each camera pose is six numbers over a flat world road (z = 0): position (x, y, z), yaw about world Z,
pitch and roll over the road (the :func:`core.road.camera_rotation` convention), so the road plane of
every frame is read off its pose (:func:`core.road.ground_plane_from_pose`) and varies from frame to
frame (the body pitches when the car brakes). One ``scipy.optimize.least_squares`` problem (sparse
``jac_sparsity``, Huber loss on residuals in units of their standard deviation) holds:

* the reprojection of every tracked background corner (:mod:`tracking.feature_tracks`) in every frame
  of the window, the corners being free 3D landmarks;
* the road: corners that start in the road band below the horizon lie on z = 0 (robustly: a kerb or a
  leaked car corner gets the loss's linear tail);
* the camera height: every frame's z equals the one camera height (within the suspension's travel).
  This is also where the direction of travel helps the horizon: the camera moves parallel to the road,
  so its focus of expansion lies on the horizon and a wrong pitch shows as a climbing camera;
* smoothness: pitch, roll, yaw and position change smoothly (second differences);
* parked vehicles, when given: each is a landmark whose per-frame metric centre in the camera frame
  (from the vehicle fit: the size prior makes it metric) is matched in bearing and in log depth.

Metric scale comes from the camera height over the fitted road; with parked vehicles the height itself
is a free parameter (:meth:`BundleEgoMotion.calibrate_height`). Poses older than the window stay
fixed and anchor it; frame 0 keeps its position and yaw (the world frame's gauge).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix

from core.geometry import R_WORLD_FROM_CAM_LEVEL, invert_T, make_T
from core.log import get_logger
from core.road import ground_plane_from_pose
from core.types import CameraIntrinsics
from tracking.feature_tracks import FeatureObservations, FeatureTrackConfig, FeatureTracks
from tracking.types import EgoTrajectory

log = get_logger(__name__)


@dataclass(frozen=True)
class BundleConfig:
    """Settings of the sliding-window bundle adjustment (standard deviations in their units)."""

    window: int = 6
    """Frames whose poses are adjusted at each new frame."""
    anchor_frames: int = 6
    """Older frames, fixed, whose observations of the window's landmarks anchor it."""
    sigma_px: float = 1.0
    """Reprojection noise of a corner, pixels."""
    sigma_road_m: float = 0.03
    """Height of a road corner above the plane z = 0, metres."""
    sigma_height_m: float = 0.02
    """A frame's camera height about the one camera height (suspension travel), metres."""
    sigma_pitch_acc_rad: float = 0.004
    """Second difference of pitch and roll per frame: small enough to ride out noise, large enough to
    follow braking (about 1 degree over a few frames)."""
    sigma_yaw_acc_rad: float = 0.01
    """Second difference of yaw per frame."""
    sigma_pos_acc_m: float = 0.3
    """Second difference of the camera position per frame, metres (weak: constant velocity)."""
    sigma_vehicle_px: float = 3.0
    """Bearing of a parked vehicle's fitted centre, pixels."""
    sigma_vehicle_log_depth: float = 0.15
    """Log depth of a parked vehicle's fitted centre (a single-image fit is good to about 15 %)."""
    sigma_height_prior_m: float = 1.0
    """When the height is calibrated: prior about the starting height (weak)."""
    loss: str = "huber"
    """Robust loss, 'huber' or 'cauchy' (:func:`robust_weights`)."""
    huber: float = 2.0
    """Threshold of the robust loss, standard deviations."""
    reweight_rounds: int = 3
    """Rounds of reweighted least squares per adjustment."""
    outlier_sigma: float = 4.0
    """A landmark whose median reprojection error exceeds this many ``sigma_px`` is dropped."""
    min_parallax_deg: float = 1.0
    """An off-road corner becomes a landmark once its rays are this far apart."""
    max_depth_m: float = 150.0
    """... and if it triangulates closer than this."""
    max_nfev: int = 15
    """Solver evaluations per reweighting round."""
    min_landmarks: int = 30
    """A window with fewer corner landmarks keeps the odometry's poses."""
    max_tilt_deg: float = 5.0
    """A solution tilting the camera further from its starting pitch or roll is rejected."""
    max_height_dev_m: float = 0.3
    """... as is one moving a camera centre further from the camera height."""


POSE_DOF = ("x", "y", "z", "yaw", "pitch", "roll")


def _rz(a: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations about Z by angles ``a`` (N,)."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((len(a), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def _drz(a: np.ndarray) -> np.ndarray:
    """(N, 3, 3) derivative of :func:`_rz` by its angle."""
    c, s = np.cos(a), np.sin(a)
    D = np.zeros((len(a), 3, 3))
    D[:, 0, 0], D[:, 0, 1], D[:, 1, 0], D[:, 1, 1] = -s, -c, c, -s
    return D


def _rx_pitch(pitch: np.ndarray, derivative: bool = False) -> np.ndarray:
    """(N, 3, 3) the pitch factor of :func:`rotations` (a rotation about camera x by -pitch), or its
    derivative by the pitch."""
    c, s = np.cos(-pitch), np.sin(-pitch)
    R = np.zeros((len(pitch), 3, 3))
    if derivative:
        R[:, 1, 1], R[:, 1, 2], R[:, 2, 1], R[:, 2, 2] = s, c, -c, s
    else:
        R[:, 0, 0], R[:, 1, 1], R[:, 1, 2], R[:, 2, 1], R[:, 2, 2] = 1.0, c, -s, s, c
    return R


def rotations(params: np.ndarray) -> np.ndarray:
    """(N, 3, 3) R_world_from_cam of (N, 6) pose parameters: rot_z(yaw) @ camera_rotation(pitch, roll)."""
    p = np.asarray(params, np.float64).reshape(-1, 6)
    return _rz(p[:, 3]) @ R_WORLD_FROM_CAM_LEVEL @ _rx_pitch(p[:, 4]) @ _rz(p[:, 5])


def rotation_derivatives(params: np.ndarray) -> np.ndarray:
    """(N, 3, 3, 3) derivatives of :func:`rotations` by yaw, pitch and roll (axis 1)."""
    p = np.asarray(params, np.float64).reshape(-1, 6)
    Y, X, Z = _rz(p[:, 3]), _rx_pitch(p[:, 4]), _rz(p[:, 5])
    L = R_WORLD_FROM_CAM_LEVEL
    return np.stack([_drz(p[:, 3]) @ L @ X @ Z, Y @ L @ _rx_pitch(p[:, 4], True) @ Z, Y @ L @ X @ _drz(p[:, 5])],
                    axis=1)


def T_from_params(params: np.ndarray) -> np.ndarray:
    """(4, 4) T_world_from_cam of (6,) pose parameters."""
    return make_T(rotations(params)[0], np.asarray(params, np.float64)[:3])


def params_from_T(T: np.ndarray) -> np.ndarray:
    """(6,) pose parameters of a (4, 4) T_world_from_cam (inverse of :func:`T_from_params`)."""
    R = np.asarray(T, np.float64)[:3, :3]
    fwd = R[:, 2]
    pitch = float(np.arcsin(np.clip(-fwd[2], -1.0, 1.0)))
    yaw = float(np.arctan2(fwd[1], fwd[0]))
    M = rotations(np.array([0, 0, 0, yaw, pitch, 0.0]))[0].T @ R
    roll = float(np.arctan2(M[1, 0], M[0, 0]))
    return np.array([*np.asarray(T, np.float64)[:3, 3], yaw, pitch, roll])


@dataclass(frozen=True)
class BundleProblem:
    """One bundle adjustment: initial values, which pose parameters are free, and the observations."""

    poses: np.ndarray
    """(F, 6) float64 initial pose parameters (:data:`POSE_DOF`), world frame, metres and radians."""
    free: np.ndarray
    """(F, 6) bool: which pose parameters the solver may change."""
    points: np.ndarray
    """(L, 3) float64 initial world positions of the corner landmarks, metres."""
    road: np.ndarray
    """(L,) bool: landmark lies on the road plane z = 0."""
    obs_frame: np.ndarray
    """(M,) int: frame (row of ``poses``) of each corner observation."""
    obs_point: np.ndarray
    """(M,) int: landmark (row of ``points``) of each corner observation."""
    obs_uv: np.ndarray
    """(M, 2) float64 observed pixel."""
    height_m: float
    """Initial camera height, metres."""
    height_free: bool = False
    """True: the height is a parameter (needs ``vehicles`` for its scale)."""
    vehicles: np.ndarray | None = None
    """(V, 3) float64 initial world centres of parked vehicles, or None."""
    vobs_frame: np.ndarray | None = None
    """(Q,) int: frame of each vehicle observation."""
    vobs_vehicle: np.ndarray | None = None
    """(Q,) int: vehicle (row of ``vehicles``) of each observation."""
    vobs_cam: np.ndarray | None = None
    """(Q, 3) float64 fitted vehicle centre in that frame's camera frame, metres."""


@dataclass(frozen=True)
class BundleSolution:
    """What :func:`adjust_bundle` found."""

    poses: np.ndarray
    """(F, 6) float64 pose parameters."""
    points: np.ndarray
    """(L, 3) float64 landmark world positions, metres."""
    height_m: float
    """Camera height, metres."""
    vehicles: np.ndarray
    """(V, 3) float64 parked vehicles' world centres (empty when none were given)."""
    point_error_px: np.ndarray
    """(L,) float64 median reprojection error of each landmark, pixels (inf when unobserved)."""
    cost: float
    """Final robust cost."""


class _Layout:
    """Column indices of the unknowns of one problem."""

    def __init__(self, pb: BundleProblem):
        free = np.asarray(pb.free, bool)
        self.pose_col = np.full(free.shape, -1)
        self.pose_col[free] = np.arange(int(free.sum()))
        n = int(free.sum())
        self.point0 = n
        n += 3 * len(pb.points)
        self.h_col = n if pb.height_free else -1
        n += int(pb.height_free)
        self.veh0 = n
        nv = 0 if pb.vehicles is None else len(pb.vehicles)
        self.n = n + 3 * nv

    def unpack(self, x: np.ndarray, pb: BundleProblem):
        poses = np.array(pb.poses, np.float64)
        m = self.pose_col >= 0
        poses[m] = x[self.pose_col[m]]
        pts = x[self.point0:self.point0 + 3 * len(pb.points)].reshape(-1, 3)
        h = float(x[self.h_col]) if self.h_col >= 0 else float(pb.height_m)
        veh = x[self.veh0:].reshape(-1, 3)
        return poses, pts, h, veh

    def pack(self, pb: BundleProblem) -> np.ndarray:
        x = np.zeros(self.n)
        m = self.pose_col >= 0
        x[self.pose_col[m]] = np.asarray(pb.poses)[m]
        x[self.point0:self.point0 + 3 * len(pb.points)] = np.asarray(pb.points).ravel()
        if self.h_col >= 0:
            x[self.h_col] = pb.height_m
        if pb.vehicles is not None:
            x[self.veh0:] = np.asarray(pb.vehicles).ravel()
        return x


def _project(R: np.ndarray, c: np.ndarray, X: np.ndarray, cam: CameraIntrinsics):
    """(pixels (M, 2), depth (M,)) of world points X (M, 3) in cameras (R (M, 3, 3), centres c (M, 3))."""
    Xc = np.einsum("mji,mj->mi", R, X - c)
    z = np.maximum(Xc[:, 2], 0.05)
    uv = np.stack([cam.fx * Xc[:, 0] / z + cam.cx, cam.fy * Xc[:, 1] / z + cam.cy], axis=1)
    return uv, z


def _triplets(n_frames: int) -> np.ndarray:
    """(T, 3) consecutive frame triples for the second differences."""
    k = np.arange(1, n_frames - 1)
    return np.stack([k - 1, k, k + 1], axis=1) if len(k) else np.zeros((0, 3), int)


def _residuals(x, pb: BundleProblem, lay: _Layout, cam: CameraIntrinsics, cfg: BundleConfig) -> np.ndarray:
    """All residuals, each in units of its standard deviation (order as in :func:`_sparsity`)."""
    poses, pts, h, veh = lay.unpack(x, pb)
    R = rotations(poses)
    f = pb.obs_frame
    uv, _ = _project(R[f], poses[f, :3], pts[pb.obs_point], cam)
    out = [((uv - pb.obs_uv) / cfg.sigma_px).ravel(), pts[pb.road, 2] / cfg.sigma_road_m,
           (poses[:, 2] - h) / cfg.sigma_height_m]
    tr = _triplets(len(poses))
    d2 = poses[tr[:, 0]] - 2.0 * poses[tr[:, 1]] + poses[tr[:, 2]]
    sig = np.array([cfg.sigma_pos_acc_m] * 3 + [cfg.sigma_yaw_acc_rad] + [cfg.sigma_pitch_acc_rad] * 2)
    out.append((d2 / sig).ravel())
    if pb.vehicles is not None and len(pb.vehicles):
        g = pb.vobs_frame
        uvv, zv = _project(R[g], poses[g, :3], veh[pb.vobs_vehicle], cam)
        obs = np.asarray(pb.vobs_cam, np.float64)
        zo = np.maximum(obs[:, 2], 0.05)
        uvo = np.stack([cam.fx * obs[:, 0] / zo + cam.cx, cam.fy * obs[:, 1] / zo + cam.cy], axis=1)
        out += [((uvv - uvo) / cfg.sigma_vehicle_px).ravel(), np.log(zv / zo) / cfg.sigma_vehicle_log_depth]
    if pb.height_free:
        out.append(np.array([(h - pb.height_m) / cfg.sigma_height_prior_m]))
    return np.concatenate(out)


def _projection_jacobian(R: np.ndarray, dR: np.ndarray, c: np.ndarray, X: np.ndarray, cam: CameraIntrinsics):
    """Derivatives of :func:`_project` of world points X (M, 3) in cameras (R (M, 3, 3), their
    :func:`rotation_derivatives` dR (M, 3, 3, 3), centres c (M, 3)): (d uv / d pose (M, 2, 6) over
    :data:`POSE_DOF`, d uv / d X (M, 2, 3), d depth / d pose (M, 6), d depth / d X (M, 3)); zero through
    a depth clamped at 5 cm, as in :func:`_project`."""
    d = X - c
    Xc = np.einsum("mji,mj->mi", R, d)
    clamped = Xc[:, 2] < 0.05
    z = np.maximum(Xc[:, 2], 0.05)
    A = np.zeros((len(X), 2, 3))  # d uv / d Xc
    A[:, 0, 0], A[:, 1, 1] = cam.fx / z, cam.fy / z
    A[:, 0, 2] = np.where(clamped, 0.0, -cam.fx * Xc[:, 0] / z ** 2)
    A[:, 1, 2] = np.where(clamped, 0.0, -cam.fy * Xc[:, 1] / z ** 2)
    Rt = np.transpose(R, (0, 2, 1))
    dXc_dpose = np.concatenate([-Rt, np.einsum("mkji,mj->mik", dR, d)], axis=2)  # (M, 3, 6)
    dz = np.where(clamped[:, None], 0.0, 1.0)
    return A @ dXc_dpose, A @ Rt, dz * dXc_dpose[:, 2], dz * Rt[:, 2]


def _jacobian(x, pb: BundleProblem, lay: _Layout, cam: CameraIntrinsics, cfg: BundleConfig):
    """The analytic Jacobian of :func:`_residuals` (sparse CSR, rows in its order). Finite differences
    over the sparsity pattern cost one residual evaluation per pose column (every landmark row touches
    the window's poses), about 40 per Jacobian."""
    poses, pts, _, veh = lay.unpack(x, pb)
    R, dR = rotations(poses), rotation_derivatives(poses)
    pc = lay.pose_col
    rows, cols, vals = [], [], []
    r0 = 0

    def add(r, c, v):
        r, c = np.asarray(r), np.asarray(c)
        if c.ndim == 2:
            r = np.repeat(r[:, None], c.shape[1], axis=1)
        keep = c >= 0
        rows.append(r[keep])
        cols.append(c[keep])
        vals.append(np.broadcast_to(v, c.shape)[keep])

    def projection_rows(frames, X, point_cols, sigma):
        J_pose, J_pt, Jz_pose, Jz_pt = _projection_jacobian(R[frames], dR[frames], poses[frames, :3], X, cam)
        n = len(frames)
        for k in range(2):
            r = r0 + 2 * np.arange(n) + k
            add(r, pc[frames], J_pose[:, k] / sigma)
            add(r, point_cols, J_pt[:, k] / sigma)
        return Jz_pose, Jz_pt

    M = len(pb.obs_frame)
    pt_cols = lay.point0 + 3 * np.asarray(pb.obs_point)[:, None] + np.arange(3)
    projection_rows(pb.obs_frame, pts[pb.obs_point], pt_cols, cfg.sigma_px)
    r0 += 2 * M
    road = np.flatnonzero(pb.road)
    add(r0 + np.arange(len(road)), lay.point0 + 3 * road + 2, np.full(len(road), 1.0 / cfg.sigma_road_m))
    r0 += len(road)
    F = len(poses)
    add(r0 + np.arange(F), pc[:, 2], np.full(F, 1.0 / cfg.sigma_height_m))
    add(r0 + np.arange(F), np.full(F, lay.h_col), np.full(F, -1.0 / cfg.sigma_height_m))
    r0 += F
    tr = _triplets(F)
    sig = np.array([cfg.sigma_pos_acc_m] * 3 + [cfg.sigma_yaw_acc_rad] + [cfg.sigma_pitch_acc_rad] * 2)
    for d in range(6):
        r = r0 + 6 * np.arange(len(tr)) + d
        for j, w in enumerate((1.0, -2.0, 1.0)):
            add(r, pc[tr[:, j], d], np.full(len(tr), w / sig[d]))
    r0 += 6 * len(tr)
    if pb.vehicles is not None and len(pb.vehicles):
        g, Q = pb.vobs_frame, len(pb.vobs_frame)
        v_cols = lay.veh0 + 3 * np.asarray(pb.vobs_vehicle)[:, None] + np.arange(3)
        Xv = veh[pb.vobs_vehicle]
        Jz_pose, Jz_pt = projection_rows(g, Xv, v_cols, cfg.sigma_vehicle_px)
        _, zv = _project(R[g], poses[g, :3], Xv, cam)
        r = r0 + 2 * Q + np.arange(Q)
        scale = 1.0 / (zv * cfg.sigma_vehicle_log_depth)
        add(r, pc[g], Jz_pose * scale[:, None])
        add(r, v_cols, Jz_pt * scale[:, None])
        r0 += 3 * Q
    if pb.height_free:
        add(np.array([r0]), np.array([lay.h_col]), np.array([1.0 / cfg.sigma_height_prior_m]))
        r0 += 1
    r, c, v = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    return coo_matrix((v, (r, c)), shape=(r0, lay.n)).tocsr()


def _sparsity(pb: BundleProblem, lay: _Layout) -> coo_matrix:
    """Which unknowns each residual of :func:`_residuals` depends on."""
    rows, cols = [], []
    r0 = 0

    def add(r, c):
        r, c = np.asarray(r), np.asarray(c)
        if c.ndim == 2:
            r = np.repeat(r[:, None], c.shape[1], axis=1)
        keep = c >= 0
        rows.append(r[keep].ravel())
        cols.append(c[keep].ravel())

    pc, M = lay.pose_col, len(pb.obs_frame)
    pt_cols = lay.point0 + 3 * np.asarray(pb.obs_point)[:, None] + np.arange(3)
    for k in range(2):
        r = r0 + 2 * np.arange(M) + k
        add(r, pc[pb.obs_frame])
        add(r, pt_cols)
    r0 += 2 * M
    road = np.flatnonzero(pb.road)
    add(r0 + np.arange(len(road)), lay.point0 + 3 * road + 2)
    r0 += len(road)
    F = len(pb.poses)
    add(r0 + np.arange(F), pc[:, 2])
    add(r0 + np.arange(F), np.full(F, lay.h_col))
    r0 += F
    tr = _triplets(F)
    for d in range(6):
        r = r0 + 6 * np.arange(len(tr)) + d
        for j in range(3):
            add(r, pc[tr[:, j], d])
    r0 += 6 * len(tr)
    if pb.vehicles is not None and len(pb.vehicles):
        Q = len(pb.vobs_frame)
        v_cols = lay.veh0 + 3 * np.asarray(pb.vobs_vehicle)[:, None] + np.arange(3)
        for r in (r0 + 2 * np.arange(Q), r0 + 2 * np.arange(Q) + 1, r0 + 2 * Q + np.arange(Q)):
            add(r, pc[pb.vobs_frame])
            add(r, v_cols)
            add(r, np.full(Q, lay.h_col))
        r0 += 3 * Q
    if pb.height_free:
        add(np.array([r0]), np.array([lay.h_col]))
        r0 += 1
    r, c = np.concatenate(rows), np.concatenate(cols)
    return coo_matrix((np.ones(len(r)), (r, c)), shape=(r0, lay.n))


def robust_weights(r: np.ndarray, loss: str, k: float) -> np.ndarray:
    """Square roots of the iteratively reweighted least-squares weights of residuals ``r`` (in
    standard deviations) under ``loss`` ('huber' or 'cauchy') with threshold ``k``."""
    a = np.abs(r) / k
    if loss == "huber":
        return np.sqrt(np.minimum(1.0, 1.0 / np.maximum(a, 1e-12)))
    if loss == "cauchy":
        return np.sqrt(1.0 / (1.0 + a ** 2))
    raise ValueError(f"unknown robust loss {loss!r}: 'huber' or 'cauchy'")


def _robust_rows(pb: BundleProblem) -> np.ndarray:
    """(R,) bool over the residuals of :func:`_residuals`: the observations (corners, road, vehicles),
    which get the robust loss; the camera height and smoothness priors stay quadratic (a robust
    prior gives way exactly where it is needed)."""
    F, T = len(pb.poses), len(_triplets(len(pb.poses)))
    Q = 0 if pb.vehicles is None or not len(pb.vehicles) else len(pb.vobs_frame)
    parts = [(2 * len(pb.obs_frame) + int(np.sum(pb.road)), True), (F + 6 * T, False), (3 * Q, True),
             (int(pb.height_free), False)]
    return np.concatenate([np.full(n, flag) for n, flag in parts])


def adjust_bundle(pb: BundleProblem, cam: CameraIntrinsics, cfg: BundleConfig = BundleConfig()) -> BundleSolution:
    """Solve one bundle adjustment (deterministic: no random start).

    The robust loss is applied by reweighting (a few rounds of plain least squares, each residual
    scaled by its weight at the previous solution): ``least_squares``' own robust losses converged
    about a hundred times slower here (1000 evaluations against 11 for the same minimum)."""
    lay = _Layout(pb)
    x = lay.pack(pb)
    cost = 0.0
    if lay.n:
        sparsity = _sparsity(pb, lay)
        w = np.ones(sparsity.shape[0])
        robust = _robust_rows(pb)
        for _ in range(cfg.reweight_rounds):
            res = least_squares(lambda v, w=w: w * _residuals(v, pb, lay, cam, cfg), x,
                                jac=lambda v, w=w: _jacobian(v, pb, lay, cam, cfg).multiply(w[:, None]).tocsr(),
                                method="trf", x_scale="jac", max_nfev=cfg.max_nfev, tr_solver="lsmr")
            x = res.x
            r = _residuals(x, pb, lay, cam, cfg)
            w = np.where(robust, robust_weights(r, cfg.loss, cfg.huber), 1.0)
        wr = w
        cost = 0.5 * float(np.sum((wr * r) ** 2))
        log.debug("bundle: %d residuals, %d unknowns, %d evaluations in the last round, cost %.1f",
                  r.size, lay.n, res.nfev, cost)
    poses, pts, h, veh = lay.unpack(x, pb)
    R = rotations(poses)
    uv, _ = _project(R[pb.obs_frame], poses[pb.obs_frame, :3], pts[pb.obs_point], cam)
    err = np.linalg.norm(uv - pb.obs_uv, axis=1)
    med = np.full(len(pts), np.inf)
    if len(err):
        order = np.argsort(pb.obs_point, kind="stable")
        ids, starts = np.unique(np.asarray(pb.obs_point)[order], return_index=True)
        med[ids] = [np.median(s) for s in np.split(err[order], starts[1:])]
    return BundleSolution(poses, pts.copy(), h, veh.copy(), med, cost)


def _rays(cam: CameraIntrinsics, uv: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(N, 3) unit world directions of pixels ``uv`` (N, 2) seen by cameras R (N, 3, 3) world <- cam."""
    d = np.stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy, np.ones(len(uv))], axis=1)
    d = np.einsum("nij,nj->ni", R, d)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def road_row(cam: CameraIntrinsics, pitch_rad: float) -> float:
    """First image row of the road band: well below the horizon of a camera pitched by ``pitch_rad``."""
    horizon = cam.cy - cam.fy * np.tan(pitch_rad)
    return float(horizon + max(20.0, 0.35 * (cam.height - horizon)))


def initial_landmarks(cam: CameraIntrinsics, uv0: np.ndarray, P0: np.ndarray, uv1: np.ndarray, P1: np.ndarray,
                      road: np.ndarray, cfg: BundleConfig) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3), ok (N,)) first world positions of corners seen at ``uv0`` from pose parameters
    ``P0`` (N, 6) and at ``uv1`` from ``P1``: a road corner where its first ray meets z = 0, any other
    by the midpoint of its two rays, once they are ``min_parallax_deg`` apart."""
    R0, R1 = rotations(P0), rotations(P1)
    c0, c1 = P0[:, :3], P1[:, :3]
    d0, d1 = _rays(cam, uv0, R0), _rays(cam, uv1, R1)
    X = np.zeros((len(uv0), 3))
    ok = np.zeros(len(uv0), bool)
    down = d0[:, 2] < -1e-3
    t_road = np.where(down, -c0[:, 2] / np.where(down, d0[:, 2], -1.0), np.inf)
    Xr = c0 + t_road[:, None] * d0
    # Midpoint of the closest approach of the two rays (c0 + s d0, c1 + t d1).
    w = c0 - c1
    b = np.sum(d0 * d1, axis=1)
    den = np.maximum(1.0 - b ** 2, 1e-12)
    s = (b * np.sum(d1 * w, axis=1) - np.sum(d0 * w, axis=1)) / den
    t = (np.sum(d1 * w, axis=1) - b * np.sum(d0 * w, axis=1)) / den
    Xt = 0.5 * (c0 + s[:, None] * d0 + c1 + t[:, None] * d1)
    parallax = np.degrees(np.arccos(np.clip(b, -1.0, 1.0)))
    tri_ok = (parallax >= cfg.min_parallax_deg) & (s > 0.5) & (t > 0.5) & (s < cfg.max_depth_m)
    X[road], ok[road] = Xr[road], (down & (t_road < cfg.max_depth_m))[road]
    X[~road], ok[~road] = Xt[~road], tri_ok[~road]
    return X, ok


class BundleEgoMotion:
    """Thin state around :func:`adjust_bundle`: the corner tracks, the poses so far, the landmarks.

    :meth:`update` takes each frame with the visual odometry's frame-to-frame motion
    (:class:`tracking.ego_motion.EgoMotion`, which owns this refiner when ``EgoMotionConfig.bundle``
    is set): that motion, applied to the refined previous pose, starts the new pose."""

    def __init__(self, cam: CameraIntrinsics, T_world_from_cam0: np.ndarray, cfg: BundleConfig = BundleConfig(),
                 track_cfg: FeatureTrackConfig | None = None):
        self.cam, self.cfg = cam, cfg
        self._start = params_from_T(T_world_from_cam0)
        self.height, self.height_source = float(self._start[2]), "given"
        self.tracks = FeatureTracks(road_row(cam, float(self._start[4])), track_cfg or FeatureTrackConfig())
        self.poses: list[np.ndarray] = []
        self.observations: list[FeatureObservations] = []
        self.points: dict[int, np.ndarray] = {}
        self.road: dict[int, bool] = {}
        self.dropped: set[int] = set()
        self._first: dict[int, tuple[int, np.ndarray]] = {}
        self.vehicle_obs: list[tuple[int, int, np.ndarray]] = []
        self.vehicles: dict[int, np.ndarray] = {}

    def update(self, image_rgb: np.ndarray, T_cur_from_prev: np.ndarray | None, blocked: np.ndarray | None = None,
               vehicle_ids: np.ndarray | None = None, vehicle_centres_cam: np.ndarray | None = None) -> np.ndarray:
        """Feed the next frame with the odometry's motion from the previous one (None on the first
        frame); ``blocked``: (H, W) bool vehicle pixels; ``vehicle_ids`` (V,) and ``vehicle_centres_cam``
        (V, 3), metres: the parked vehicles' fitted centres in this camera. Returns the frame's refined
        T_world_from_cam (4, 4)."""
        k = len(self.poses)
        if k == 0 or T_cur_from_prev is None:
            self.poses.append(self._start.copy() if k == 0 else self.poses[-1].copy())
        else:
            self.poses.append(params_from_T(T_from_params(self.poses[-1]) @ invert_T(T_cur_from_prev)))
        fo = self.tracks.update(image_rgb, blocked)
        self.observations.append(fo)
        self._remember(fo, k)
        if vehicle_ids is not None and len(vehicle_ids):
            self._add_vehicles(k, np.asarray(vehicle_ids), np.asarray(vehicle_centres_cam, np.float64))
        if k > 0:
            self._new_landmarks(fo, k)
            self._adjust(max(0, k - self.cfg.window + 1), k, max(0, k - self.cfg.window - self.cfg.anchor_frames + 1))
        self.tracks.road_row = road_row(self.cam, float(self.poses[-1][4]))
        return T_from_params(self.poses[-1])

    def _remember(self, fo: FeatureObservations, k: int) -> None:
        """First sighting of each corner, and whether it starts in the road band of that frame."""
        rr = road_row(self.cam, float(self.poses[k][4]))
        W = self.cam.width
        for i, uv in zip(fo.ids.tolist(), fo.uv):
            if i not in self._first:
                self._first[i] = (k, uv)
                self.road[i] = bool(uv[1] >= rr and 0.1 * W <= uv[0] <= 0.9 * W)

    def _add_vehicles(self, k: int, ids: np.ndarray, centres: np.ndarray) -> None:
        T = T_from_params(self.poses[k])
        for vid, c in zip(ids.tolist(), centres):
            self.vehicle_obs.append((k, int(vid), c.copy()))
            if vid not in self.vehicles:
                self.vehicles[int(vid)] = T[:3, :3] @ c + T[:3, 3]

    def _new_landmarks(self, fo: FeatureObservations, k: int) -> None:
        """Landmarks for the corners seen twice or more that have none yet (:func:`initial_landmarks`)."""
        new = [j for j, i in enumerate(fo.ids.tolist()) if i not in self.points and i not in self.dropped
               and self._first[i][0] < k]
        if not new:
            return
        ids = fo.ids[new]
        uv0 = np.array([self._first[i][1] for i in ids.tolist()])
        P0 = np.array([self.poses[self._first[i][0]] for i in ids.tolist()])
        P1 = np.repeat(self.poses[k][None], len(ids), axis=0)
        road = np.array([self.road[i] for i in ids.tolist()])
        X, ok = initial_landmarks(self.cam, uv0, P0, fo.uv[new], P1, road, self.cfg)
        for i, x in zip(ids[ok].tolist(), X[ok]):
            self.points[i] = x

    def problem(self, lo: int, hi: int, anchor_lo: int, height_free: bool = False) -> tuple[BundleProblem, list[int], list[int]]:
        """(problem, frame of each pose row, landmark id of each point row) over frames ``anchor_lo``..``hi``,
        of which ``lo``..``hi`` are free (frame 0 keeps its position and yaw)."""
        frames = list(range(anchor_lo, hi + 1))
        free = np.zeros((len(frames), 6), bool)
        free[lo - anchor_lo:] = True
        if anchor_lo == 0 and lo == 0:
            free[0, [0, 1, 3]] = False
        of, oi, ouv = [], [], []
        for r, f in enumerate(frames):
            o = self.observations[f]
            m = np.array([i in self.points for i in o.ids.tolist()], bool)
            of.append(np.full(int(m.sum()), r))
            oi.append(o.ids[m])
            ouv.append(o.uv[m])
        of, oi, ouv = np.concatenate(of), np.concatenate(oi), np.concatenate(ouv)
        n_all = np.bincount(np.unique(oi, return_inverse=True)[1]) if len(oi) else np.zeros(0, int)
        uniq = np.unique(oi)
        in_free = np.unique(oi[of >= lo - anchor_lo])
        keep_ids = uniq[(n_all >= 2) & np.isin(uniq, in_free)]
        m = np.isin(oi, keep_ids)
        row_of = {i: r for r, i in enumerate(keep_ids.tolist())}
        pb_kw = self._vehicle_terms(frames)
        pb = BundleProblem(
            poses=np.array([self.poses[f] for f in frames]), free=free,
            points=np.array([self.points[i] for i in keep_ids.tolist()]).reshape(-1, 3),
            road=np.array([self.road[i] for i in keep_ids.tolist()], bool),
            obs_frame=of[m], obs_point=np.array([row_of[i] for i in oi[m].tolist()], int).reshape(-1),
            obs_uv=ouv[m].reshape(-1, 2), height_m=self.height, height_free=height_free, **pb_kw)
        return pb, frames, keep_ids.tolist()

    def _vehicle_terms(self, frames: list[int]) -> dict:
        """The parked vehicles' part of a :class:`BundleProblem` over ``frames``."""
        obs = [o for o in self.vehicle_obs if frames[0] <= o[0] <= frames[-1]]
        if not obs:
            return {}
        vids = sorted({o[1] for o in obs})
        row = {v: r for r, v in enumerate(vids)}
        return {"vehicles": np.array([self.vehicles[v] for v in vids]),
                "vobs_frame": np.array([o[0] - frames[0] for o in obs]),
                "vobs_vehicle": np.array([row[o[1]] for o in obs]), "vobs_cam": np.array([o[2] for o in obs])}

    def _adjust(self, lo: int, hi: int, anchor_lo: int, height_free: bool = False,
                cfg: BundleConfig | None = None) -> BundleSolution | None:
        """Adjust frames ``lo``..``hi`` and write the result back; drop landmarks that do not fit.
        Returns None, leaving the poses as they were (the odometry's), when the window holds too few
        landmarks or the solution tilts or lifts the camera implausibly (:meth:`_plausible`)."""
        pb, frames, ids = self.problem(lo, hi, anchor_lo, height_free)
        if len(pb.points) < self.cfg.min_landmarks:
            return None
        sol = adjust_bundle(pb, self.cam, cfg or self.cfg)
        if not self._plausible(sol):
            log.debug("bundle: window %d..%d rejected (tilt or height off), odometry kept", lo, hi)
            return None
        for r, f in enumerate(frames):
            if f >= lo:
                self.poses[f] = sol.poses[r]
        bad = sol.point_error_px > self.cfg.outlier_sigma * self.cfg.sigma_px
        for i, x, b in zip(ids, sol.points, bad):
            if b:
                self.dropped.add(i)
                self.points.pop(i, None)
            else:
                self.points[i] = x
        vids = sorted({o[1] for o in self.vehicle_obs if frames[0] <= o[0] <= frames[-1]})
        for v, x in zip(vids, sol.vehicles):
            self.vehicles[v] = x
        return sol

    def _plausible(self, sol: BundleSolution) -> bool:
        """The camera stays within ``max_tilt_deg`` of its starting pitch and roll over the road and
        within ``max_height_dev_m`` of the camera height: a view filled by a vehicle or darkness
        leaves corners that fit a camera pitched 20 degrees as well."""
        tilt = np.degrees(np.abs(sol.poses[:, 4:6] - self._start[4:6]))
        return bool(np.all(tilt <= self.cfg.max_tilt_deg)
                    and np.all(np.abs(sol.poses[:, 2] - sol.height_m) <= self.cfg.max_height_dev_m))

    def calibrate_height(self, min_observations: int = 6) -> float | None:
        """Self-calibrate the camera height over all frames so far from the parked vehicles' metric
        depth (the road and the corners fix everything but the scale; the vehicles fix the scale).
        Rescales the whole reconstruction; returns the height, or None (too few vehicle observations:
        the height stays as it was)."""
        if len(self.vehicle_obs) < min_observations or len(self.poses) < 2:
            return None
        # A closed-form start (median depth ratio), so the solver only refines the scale.
        T = [T_from_params(p) for p in self.poses]
        ratio = []
        for k, v, c in self.vehicle_obs:
            z_pred = (invert_T(T[k])[:3, :3] @ self.vehicles[v] + invert_T(T[k])[:3, 3])[2]
            if z_pred > 0.5:
                ratio.append(c[2] / z_pred)
        if len(ratio) < min_observations:
            return None
        s = float(np.median(ratio))
        for p in self.poses:
            p[:3] *= s
        for d in (self.points, self.vehicles):
            for key in d:
                d[key] = d[key] * s
        self.height *= s
        cfg = BundleConfig(**{**self.cfg.__dict__, "max_nfev": 4 * self.cfg.max_nfev})
        sol = self._adjust(0, len(self.poses) - 1, 0, height_free=True, cfg=cfg)
        if sol is None:
            return None
        self.height, self.height_source = float(sol.height_m), "calibrated"
        log.info("camera height self-calibrated over %d frames from %d parked-vehicle sightings: %.3f m",
                 len(self.poses), len(self.vehicle_obs), self.height)
        return self.height

    def trajectory(self) -> EgoTrajectory:
        """The refined camera poses and road planes of every frame fed so far."""
        T = np.array([T_from_params(p) for p in self.poses]).reshape(-1, 4, 4)
        planes = [ground_plane_from_pose(t) for t in T]
        P = np.array(self.poses).reshape(-1, 6)
        return EgoTrajectory(T_world_from_cam=T, road_normal_cam=np.array([p.normal for p in planes]).reshape(-1, 3),
                             road_offset_m=np.array([p.offset for p in planes]), pitch_rad=P[:, 4],
                             roll_rad=P[:, 5], height_m=self.height, height_source=self.height_source)
