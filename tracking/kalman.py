"""Linear Kalman filter for one vehicle in the world frame (AB3DMOT-like, pure functions).

State (8,): ``x, y, z, yaw, vx, vy, vz, yaw_rate`` (metres, radians, m/s, rad/s): constant velocity
in position and constant rate in yaw, white-acceleration process noise. Measurement (4,):
``x, y, z, yaw``. The yaw in the state is kept continuous (not wrapped), so smoothing and blending
never see a jump of 2 pi; only outputs are wrapped.

Orientation correction (AB3DMOT): a monocular fit often returns the vehicle turned by 180 degrees.
Before an update the measured yaw is moved by multiples of 2 pi next to the predicted yaw, and if the
remaining difference exceeds 90 degrees it is turned by 180 degrees.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from tracking.config import TrackerConfig

DIM_X = 8
DIM_Z = 4
H = np.hstack([np.eye(DIM_Z), np.zeros((DIM_Z, DIM_X - DIM_Z))])
"""(4, 8) measurement matrix."""


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def correct_yaw(yaw_meas: float, yaw_ref: float) -> tuple[float, bool]:
    """Measured yaw moved next to ``yaw_ref`` (same 2 pi branch), turned by pi where the remaining
    difference exceeds 90 degrees. Returns (corrected yaw, whether it was flipped)."""
    d = float(wrap_angle(yaw_meas - yaw_ref))
    flipped = abs(d) > np.pi / 2
    if flipped:
        d = float(wrap_angle(d + np.pi))
    return yaw_ref + d, flipped


def transition(dt: float) -> np.ndarray:
    """(8, 8) state transition over ``dt`` seconds (read-only: shared between calls)."""
    return _transition(float(dt))


# A video's frames come at one rate, so the same few dt recur every frame: caching the matrices
# takes a fifth of the tracker's time off (they are read-only so that no caller can change them).
@functools.lru_cache(maxsize=256)
def _transition(dt: float) -> np.ndarray:
    F = np.eye(DIM_X)
    F[0, 4] = F[1, 5] = F[2, 6] = F[3, 7] = dt
    F.setflags(write=False)
    return F


def process_noise(dt: float, cfg: TrackerConfig) -> np.ndarray:
    """(8, 8) discrete white-acceleration process noise over ``dt`` seconds (read-only)."""
    return _process_noise(float(dt), cfg.accel_std, cfg.accel_z_std, cfg.yaw_accel_std)


@functools.lru_cache(maxsize=256)
def _process_noise(dt: float, accel_std: float, accel_z_std: float, yaw_accel_std: float) -> np.ndarray:
    Q = np.zeros((DIM_X, DIM_X))
    block = np.array([[dt ** 4 / 4.0, dt ** 3 / 2.0], [dt ** 3 / 2.0, dt ** 2]])
    for i, std in enumerate((accel_std, accel_std, accel_z_std, yaw_accel_std)):
        Q[np.ix_([i, i + 4], [i, i + 4])] = block * std ** 2
    Q.setflags(write=False)
    return Q


def measurement_noise(cfg: TrackerConfig, position: np.ndarray | None = None,
                      camera_xyz: np.ndarray | None = None) -> np.ndarray:
    """(4, 4) measurement noise. With the measured ``position`` and the ``camera_xyz`` that saw it,
    the X-Y block is an ellipse along the (BEV) line of sight: std hypot(meas_pos_std,
    meas_range_frac * range) along it, hypot(meas_pos_std, meas_lateral_frac * range) across;
    otherwise it is isotropic with ``meas_pos_std``."""
    R = np.diag([cfg.meas_pos_std ** 2, cfg.meas_pos_std ** 2, cfg.meas_z_std ** 2, cfg.meas_yaw_std ** 2])
    if position is None or camera_xyz is None:
        return R
    d = np.asarray(position, dtype=np.float64)[:2] - np.asarray(camera_xyz, dtype=np.float64)[:2]
    r = float(np.hypot(d[0], d[1]))
    if r < 1e-6:
        return R
    u = d / r
    s_along = cfg.meas_pos_std ** 2 + (cfg.meas_range_frac * r) ** 2
    s_across = cfg.meas_pos_std ** 2 + (cfg.meas_lateral_frac * r) ** 2
    v = np.array([-u[1], u[0]])
    R[:2, :2] = s_along * np.outer(u, u) + s_across * np.outer(v, v)
    return R


def initial_state(z: np.ndarray, cfg: TrackerConfig, R: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """State and covariance of a new track from its first measurement ``z`` = (x, y, z, yaw) with
    noise ``R`` (default :func:`measurement_noise` of ``cfg``)."""
    x = np.zeros(DIM_X)
    x[:DIM_Z] = z
    P = np.zeros((DIM_X, DIM_X))
    P[:DIM_Z, :DIM_Z] = measurement_noise(cfg) if R is None else R
    P[4, 4] = P[5, 5] = cfg.init_speed_std ** 2
    P[6, 6] = (0.1 * cfg.init_speed_std) ** 2
    P[7, 7] = cfg.init_yaw_rate_std ** 2
    return x, P


def predict(x: np.ndarray, P: np.ndarray, dt: float, cfg: TrackerConfig) -> tuple[np.ndarray, np.ndarray]:
    """Prior state and covariance ``dt`` seconds later."""
    F = transition(dt)
    return F @ x, F @ P @ F.T + process_noise(dt, cfg)


@dataclass(frozen=True)
class UpdateResult:
    x: np.ndarray
    """(8,) posterior state."""
    P: np.ndarray
    """(8, 8) posterior covariance."""
    flipped: bool
    """Whether the measured yaw was turned by 180 degrees to match the prediction."""
    innovation: np.ndarray
    """(4,) measurement minus prediction (after the yaw correction)."""


def update(x: np.ndarray, P: np.ndarray, z: np.ndarray, cfg: TrackerConfig, R: np.ndarray | None = None
           ) -> UpdateResult:
    """Posterior after the measurement ``z`` = (x, y, z, yaw) with noise ``R`` (default
    :func:`measurement_noise` of ``cfg``), with the orientation correction."""
    z = np.asarray(z, dtype=np.float64).copy()
    z[3], flipped = correct_yaw(z[3], x[3])
    R = measurement_noise(cfg) if R is None else R
    y = z - H @ x
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T  # P H^T S^-1 (S symmetric)
    x_new = x + K @ y
    I_KH = np.eye(DIM_X) - K @ H
    P_new = I_KH @ P @ I_KH.T + K @ R @ K.T  # Joseph form: stays symmetric positive definite
    return UpdateResult(x_new, 0.5 * (P_new + P_new.T), flipped, y)


def bev_position_std(P: np.ndarray, cfg: TrackerConfig | None = None) -> float:
    """Root mean of the X and Y variances (plus the measurement noise when ``cfg`` is given: the
    spread of the innovation), metres."""
    var = 0.5 * (P[0, 0] + P[1, 1])
    if cfg is not None:
        var += cfg.meas_pos_std ** 2
    return float(np.sqrt(var))


def flip_heading(x: np.ndarray) -> np.ndarray:
    """State turned by 180 degrees (yaw + pi); velocities unchanged."""
    x = x.copy()
    x[3] += np.pi
    return x
