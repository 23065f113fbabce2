"""Joint solves of one track under each motion model, and the choice between them by BIC.

Static: one pose (4 parameters) against every observed frame; the depth comes from all frames at
once (under ego-motion the lines of sight of a parked car cross: parallax). Moving: the bounded
controls of :mod:`tracking.refit.bounded` (every solution within the motion bounds); the prior fuses
the depth over time. Both are solved with ``scipy.optimize.least_squares`` ('trf'; the moving model
with its chained Jacobian, in windows for long tracks).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from tracking.refit import motion
from tracking.refit.bounded import Priors, solve_bounded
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


def _effective_dof(jac: np.ndarray, n_obs_rows: int) -> float:
    """Trace of the hat matrix restricted to the observation rows: ``tr((J^T J)^-1 J_o^T J_o)``."""
    J = np.asarray(jac)
    Jo = J[:n_obs_rows]
    H = J.T @ J + 1e-9 * np.eye(J.shape[1])
    try:
        return float(np.trace(np.linalg.solve(H, Jo.T @ Jo)))
    except np.linalg.LinAlgError:
        return float(J.shape[1])


def fit_moving(obs: ObservationArrays, times_s: np.ndarray, outline: np.ndarray, positions: np.ndarray,
               yaw: np.ndarray, cfg: RefitConfig) -> ModelFit:
    """The moving model's solution (bounded controls over all K steps of the track, observed or not),
    started from the track's poses."""
    subsets: dict[tuple[int, int], ObservationArrays] = {}

    def data(rows, states):
        key = (int(rows[0]) if len(rows) else 0, len(rows))
        sub = subsets.get(key)
        if sub is None:
            sub = subsets[key] = obs.take(rows)
        return observation_residuals(states[:, :3], states[:, 3], outline, sub, cfg)

    t = np.asarray(times_s, np.float64)
    fit = solve_bounded(t, cfg.motion_bounds(), Priors(cfg.accel_std, cfg.yaw_accel_std, cfg.z_step_std_m), data,
                        obs.steps, positions, motion.travel_heading(positions, yaw, t, cfg), cfg.max_nfev, cfg.tol,
                        cfg.window_states, cfg.window_overlap, guess_sigma_m=cfg.guess_sigma_m)
    r = data(np.arange(len(obs)), fit.states[obs.steps]).ravel()
    dof = sum(_effective_dof(w.jac, w.n_data_rows) for w in fit.windows)
    pad = (lambda a: np.r_[a, a[-1:]]) if len(fit.speed) else (lambda a: np.zeros(len(t)))
    return ModelFit("moving", fit.states[:, :3].copy(), fit.states[:, 3].copy(), pad(fit.speed), pad(fit.yaw_rate),
                    float(r @ r), active_observation_terms(obs), dof)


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
