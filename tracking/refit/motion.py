"""Motion models of the refit: a static vehicle (one world pose) and a moving one (per step position,
heading, speed and yaw rate tied by a CTRV-like kinematic model, velocity along the heading).

Each model maps its parameter vector to one pose per step of the track, gives its prior residuals,
their Jacobian sparsity and the parameter bounds; all pure functions of numpy arrays.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import lil_matrix

from tracking.refit.config import RefitConfig

STATIC_PARAMS = 4
"""x, y, z (metres, world) and yaw (radians) of the one pose."""
MOVING_STATE = 6
"""Per step: x, y, z (metres, world), yaw (radians), speed along the heading (m/s), yaw rate (rad/s)."""


def static_poses(theta: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) positions and (K,) yaws of the static model: the same pose at every step."""
    return np.broadcast_to(theta[:3], (k, 3)), np.full(k, theta[3])


def moving_poses(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) positions and (K,) yaws of the moving model's states."""
    s = theta.reshape(-1, MOVING_STATE)
    return s[:, :3], s[:, 3]


def moving_prior_residuals(theta: np.ndarray, times_s: np.ndarray, cfg: RefitConfig) -> np.ndarray:
    """Whitened residuals of the kinematic model between consecutive steps, and of the bounds.

    Between steps k and k+1 (dt apart): the displacement along the mean heading against the mean speed
    times dt, the displacement across it (lateral slip), the heading change against the mean yaw rate
    times dt, the changes of speed and yaw rate (random walks: white acceleration and yaw
    acceleration), the height change; then hinge terms on the acceleration and on the lateral
    acceleration (speed times yaw rate) beyond their bounds (speed and yaw rate are bounded by the
    solver's box bounds)."""
    s = theta.reshape(-1, MOVING_STATE)
    dt = np.diff(times_s)
    a, b = s[:-1], s[1:]
    vm = 0.5 * (a[:, 4] + b[:, 4])
    wm = 0.5 * (a[:, 5] + b[:, 5])
    ym = 0.5 * (a[:, 3] + b[:, 3])
    d = b[:, :2] - a[:, :2]
    h = np.stack([np.cos(ym), np.sin(ym)], axis=1)
    along = np.sum(d * h, axis=1) - vm * dt
    slip = h[:, 0] * d[:, 1] - h[:, 1] * d[:, 0]
    dyaw = b[:, 3] - a[:, 3] - wm * dt
    acc = (b[:, 4] - a[:, 4]) / dt
    r = [along / (cfg.step_std_m + 0.5 * cfg.accel_std * dt ** 2),
         slip / (cfg.slip_std * dt),
         dyaw / (1e-3 + 0.5 * cfg.yaw_accel_std * dt ** 2),
         (b[:, 4] - a[:, 4]) / (cfg.accel_std * np.sqrt(dt)),
         (b[:, 5] - a[:, 5]) / (cfg.yaw_accel_std * np.sqrt(dt)),
         (b[:, 2] - a[:, 2]) / cfg.z_step_std_m,
         cfg.bound_weight * np.maximum(np.abs(acc) - cfg.accel_max, 0.0) / cfg.accel_max]
    lat = np.abs(s[:, 4] * s[:, 5])
    r_lat = cfg.bound_weight * np.maximum(lat - cfg.lateral_accel_max, 0.0) / cfg.lateral_accel_max
    return np.concatenate([np.stack(r, axis=1).ravel(), r_lat])


MOVING_PAIR_TERMS = 7
"""Prior residuals per pair of consecutive steps (see :func:`moving_prior_residuals`)."""


def moving_prior_sparsity(k: int) -> lil_matrix:
    """Jacobian sparsity of :func:`moving_prior_residuals` for K steps: each pair term touches the
    two steps' states, each lateral term its own step's speed and yaw rate."""
    n = MOVING_STATE * k
    S = lil_matrix((MOVING_PAIR_TERMS * (k - 1) + k, n), dtype=np.int8)
    for j in range(k - 1):
        S[MOVING_PAIR_TERMS * j:MOVING_PAIR_TERMS * (j + 1), MOVING_STATE * j:MOVING_STATE * (j + 2)] = 1
    base = MOVING_PAIR_TERMS * (k - 1)
    for j in range(k):
        S[base + j, MOVING_STATE * j + 4:MOVING_STATE * j + 6] = 1
    return S


def moving_bounds(k: int, cfg: RefitConfig) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of the moving model's parameters (speed and yaw rate bounded)."""
    lo = np.full((k, MOVING_STATE), -np.inf)
    hi = np.full((k, MOVING_STATE), np.inf)
    lo[:, 4], hi[:, 4] = -cfg.reverse_max, cfg.speed_max
    lo[:, 5], hi[:, 5] = -cfg.yaw_rate_max, cfg.yaw_rate_max
    return lo.ravel(), hi.ravel()


def unwrap_towards(yaw: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``yaw`` moved by whole turns to lie within pi of ``ref``."""
    return ref + np.mod(yaw - ref + np.pi, 2 * np.pi) - np.pi


def moving_initial(positions: np.ndarray, yaw: np.ndarray, times_s: np.ndarray,
                   cfg: RefitConfig) -> np.ndarray:
    """Initial moving states from a track's positions (K, 3) and yaws (K,): speeds and yaw rates from
    finite differences; a track whose motion runs against its heading is turned round (moving
    vehicles face their direction of travel)."""
    k = len(times_s)
    yaw = np.unwrap(np.asarray(yaw, np.float64))
    if k > 1:
        vel = np.gradient(positions[:, :2], times_s, axis=0)
        h = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
        v = np.sum(vel * h, axis=1)
        if np.median(v) < -cfg.reverse_max:
            yaw, v = yaw + np.pi, -v
        w = np.gradient(yaw, times_s)
    else:
        v, w = np.zeros(k), np.zeros(k)
    lo, hi = moving_bounds(k, cfg)
    s = np.column_stack([positions, yaw, v, w]).ravel()
    # Strictly inside the box bounds (least_squares requires a feasible start).
    eps = 1e-6
    return np.clip(s, lo + eps, hi - eps)
