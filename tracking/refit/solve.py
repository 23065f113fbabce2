"""Joint solves of one track under each motion model, and the choice between them by BIC.

Static: one pose (4 parameters) against every observed frame; the depth comes from all frames at
once (under ego-motion the lines of sight of a parked car cross: parallax). Moving: per-step states
tied by :mod:`tracking.refit.motion`; the prior fuses the depth over time. Both are solved with
``scipy.optimize.least_squares`` (the static model by 'trf', the moving one by ``cfg.moving_method``
with a sparse ``jac_sparsity``, so its finite-difference Jacobian costs a few dozen evaluations
whatever the length).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix, lil_matrix, vstack

from tracking.refit import motion
from tracking.refit.config import RefitConfig
from tracking.refit.terms import ObservationArrays, active_observation_terms, observation_residuals


@dataclass(frozen=True)
class ModelFit:
    """One motion model's solution for one track."""

    model: str
    """'static' or 'moving'."""
    positions: np.ndarray
    """(K, 3) float64 vehicle origin per track step, world frame, metres."""
    yaw: np.ndarray
    """(K,) float64 yaw about world Z per step, radians (continuous)."""
    speed: np.ndarray
    """(K,) float64 speed along the heading, m/s (zeros for 'static')."""
    yaw_rate: np.ndarray
    """(K,) float64 yaw rate, rad/s (zeros for 'static')."""
    data_cost: float
    """Sum of the squared robustified observation residuals (twice the negative log-likelihood)."""
    n_data: int
    """Observation residuals that carry evidence."""
    dof: float
    """Effective number of parameters (4 for 'static'; the trace of the hat matrix of the
    observation rows for 'moving', whose per-step states are held by the prior)."""

    @property
    def bic(self) -> float:
        """Bayesian information criterion: data cost + dof ln(n)."""
        return float(self.data_cost + self.dof * np.log(max(self.n_data, 2)))


def _static_initial(obs: ObservationArrays, positions: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """One pose from the track: the median of the fitted world positions, the track's median yaw
    (unwrapped about its first step)."""
    p = np.median(obs.position_world, axis=0)
    y = motion.unwrap_towards(yaw[obs.steps], yaw[obs.steps][0])
    return np.array([p[0], p[1], p[2], float(np.median(y))])


def fit_static(obs: ObservationArrays, k: int, outline: np.ndarray, positions: np.ndarray, yaw: np.ndarray,
               cfg: RefitConfig) -> ModelFit:
    """The static model's solution (one world pose for all K steps)."""
    def fun(theta):
        return observation_residuals(np.broadcast_to(theta[:3], (len(obs), 3)), np.full(len(obs), theta[3]),
                                     outline, obs, cfg).ravel()

    res = least_squares(fun, _static_initial(obs, positions, yaw), method="trf", x_scale="jac",
                        max_nfev=cfg.max_nfev, ftol=cfg.tol, xtol=cfg.tol)
    pos, y = motion.static_poses(res.x, k)
    r = fun(res.x)
    return ModelFit("static", np.array(pos), y, np.zeros(k), np.zeros(k), float(r @ r),
                    active_observation_terms(obs), float(motion.STATIC_PARAMS))


def _moving_sparsity(obs: ObservationArrays, k: int):
    """Jacobian sparsity of the moving problem: the observation rows of a frame touch its step's
    position and yaw; the prior rows as :func:`motion.moving_prior_sparsity`."""
    rows = obs.rows_per_frame
    S = lil_matrix((rows * len(obs), motion.MOVING_STATE * k), dtype=np.int8)
    for i, step in enumerate(obs.steps):
        S[rows * i:rows * (i + 1), motion.MOVING_STATE * step:motion.MOVING_STATE * step + 4] = 1
    return vstack([S.tocsr(), motion.moving_prior_sparsity(k).tocsr()]).tocsr()


def _effective_dof(jac, n_obs_rows: int) -> float:
    """Trace of the hat matrix restricted to the observation rows: ``tr((J^T J)^-1 J_o^T J_o)``."""
    J = csr_matrix(jac)
    Jo = J[:n_obs_rows]
    H = (J.T @ J).toarray() + 1e-9 * np.eye(J.shape[1])
    try:
        return float(np.trace(np.linalg.solve(H, (Jo.T @ Jo).toarray())))
    except np.linalg.LinAlgError:
        return float(J.shape[1])


def fit_moving(obs: ObservationArrays, times_s: np.ndarray, outline: np.ndarray, positions: np.ndarray,
               yaw: np.ndarray, cfg: RefitConfig) -> ModelFit:
    """The moving model's solution (per-step states over all K steps of the track, observed or not)."""
    k = len(times_s)
    n_obs_rows = obs.rows_per_frame * len(obs)

    def fun(theta):
        pos, y = motion.moving_poses(theta)
        r_obs = observation_residuals(pos[obs.steps], y[obs.steps], outline, obs, cfg).ravel()
        return np.concatenate([r_obs, motion.moving_prior_residuals(theta, times_s, cfg)])

    x0 = motion.moving_initial(positions, yaw, times_s, cfg)
    res = least_squares(fun, x0, jac_sparsity=_moving_sparsity(obs, k), bounds=motion.moving_bounds(k, cfg),
                        method=cfg.moving_method, x_scale="jac", max_nfev=cfg.max_nfev, ftol=cfg.tol, xtol=cfg.tol)
    s = res.x.reshape(k, motion.MOVING_STATE)
    r = fun(res.x)[:n_obs_rows]
    return ModelFit("moving", s[:, :3].copy(), s[:, 3].copy(), s[:, 4].copy(), s[:, 5].copy(), float(r @ r),
                    active_observation_terms(obs), _effective_dof(res.jac, n_obs_rows))


def select(static: ModelFit, moving: ModelFit, cfg: RefitConfig, observed: int, span_s: float) -> ModelFit:
    """The model with the lower BIC (moving only when lower by more than ``cfg.bic_margin``), where the
    track has at least ``cfg.static_min_observations`` observed frames over ``cfg.static_min_span_s``;
    shorter tracks stay moving: over a few frames a vehicle driving along the line of sight moves less
    than its depth noise, and a moving vehicle frozen is worse than a parked one left to drift. Nor
    is a track static whose moving solution drives faster than ``cfg.static_max_speed`` (median): the
    robust loss makes a far vehicle's frames cheap to ignore, so BIC alone can prefer a frozen pose."""
    if observed < cfg.static_min_observations or span_s < cfg.static_min_span_s:
        return moving
    if float(np.median(np.abs(moving.speed))) > cfg.static_max_speed:
        return moving
    return moving if moving.bic + cfg.bic_margin < static.bic else static
