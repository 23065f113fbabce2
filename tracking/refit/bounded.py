"""The bounded motion model: a moving vehicle's trajectory as the integral of bounded controls, so
that no trajectory outside the motion bounds can be represented at all.

Per step k (state k to k+1, ``dt_k`` seconds) the speed ``v_k`` and the yaw rate ``w_k`` are constant:
the heading turns by ``w_k dt_k`` and the vehicle moves ``v_k dt_k`` along the step's mean heading
(velocity along the heading, no lateral slip). The free parameters are controls with box bounds:

- speed: ``v_k = g(s_k)`` with ``s_k = s_0 + sum_{0<i<=k} a_i m_i`` (``m_i`` the mean of the two time
  steps at state i) and ``|a_i| <= accel_max``; ``g`` maps the line onto (-reverse_max, speed_max)
  with slope in (0, 1], so consecutive step speeds differ by at most ``accel_max m_i``;
- yaw rate: ``w_k = cap(v_k) u_k`` with ``|u_k| <= 1`` and ``cap(v) = min(yaw_rate_max, max(floor,
  min(|v| / min_turn_radius, L / |v|)), L / |v|)`` (L the lateral acceleration bound), so that
  ``|v_k w_k| <= L``;
- height: one free z per state (the export check does not bound it; a random-walk prior ties it).

What follows for the finite differences of consecutive states (the export check,
:func:`tracking.plausibility.step_kinematics`): step speed ``|v_k|``; yaw rate ``w_k``; the direction of
travel is the mean heading (slip 0 forward; reversing is slower than ``reverse_max``); and the change
of velocity between two steps is at most ``|v_k - v_{k-1}| + min(|v_{k-1}|, |v_k|) |mean heading
change| <= (accel_max + L) m_k`` (the chord of a turn is shorter than its arc). Bounds chosen inside
the export check's (:func:`bounds_within`) therefore make every solution pass it.

Long tracks are solved in overlapping windows, each anchored at the last kept state of the one before
(its position, heading, height and speed fixed), so the whole track is still one control sequence.
All functions are pure (numpy and ``scipy.optimize.least_squares``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

_BETA = 1.0
"""Sharpness of the speed map's saturation, per m/s (it bends over about 2 m/s at either limit)."""
MARGIN = 0.995
"""Bounds of the model as a share of the bounds they must stay within (rounding and the triangle
inequality's slack)."""


@dataclass(frozen=True)
class MotionBounds:
    """Hard bounds of the bounded motion model (each one strictly kept by every solution)."""

    speed_max: float
    """Largest forward speed, m/s."""
    reverse_max: float
    """Largest reversing speed, m/s."""
    accel_max: float
    """Largest change of speed per second (longitudinal acceleration), m/s^2."""
    lateral_accel_max: float
    """Largest speed times yaw rate (lateral acceleration), m/s^2."""
    yaw_rate_max: float
    """Largest |yaw rate| at any speed, rad/s."""
    yaw_rate_floor: float
    """|yaw rate| allowed at low speed whatever the turning radius, rad/s (within the lateral bound)."""
    min_turn_radius_m: float
    """Smallest turning radius, metres: |yaw rate| <= |v| / radius above the floor."""

    def __post_init__(self) -> None:
        vals = (self.speed_max, self.accel_max, self.lateral_accel_max, self.yaw_rate_max, self.min_turn_radius_m)
        if not all(np.isfinite(v) and v > 0 for v in vals) or not self.reverse_max >= 0 or not self.yaw_rate_floor >= 0:
            raise ValueError("motion bounds must be positive and finite (reverse_max and yaw_rate_floor >= 0)")

    def yaw_rate_cap(self, speed: np.ndarray) -> np.ndarray:
        """Largest |yaw rate| (rad/s) at each speed (m/s)."""
        av = np.maximum(np.abs(np.asarray(speed, np.float64)), 1e-6)
        turn = np.maximum(self.yaw_rate_floor, np.minimum(av / self.min_turn_radius_m, self.lateral_accel_max / av))
        return np.minimum(np.minimum(turn, self.yaw_rate_max), self.lateral_accel_max / av)


def bounds_within(max_speed_mps: float, max_accel_mps2: float, max_lateral_accel_mps2: float,
                  yaw_rate_floor_radps: float, min_turn_radius_m: float, slip_min_speed_mps: float,
                  reverse_max: float = np.inf, yaw_rate_max: float = np.inf) -> MotionBounds:
    """The model's bounds that keep every solution inside a check of these figures: the speed, the
    acceleration magnitude (split evenly between its longitudinal and lateral parts), the lateral
    acceleration and turning radius of the yaw-rate bound, and a reversing speed below the speed at
    which the heading is checked against the travel (a reversing car faces away from it)."""
    m = MARGIN
    lat = m * min(max_lateral_accel_mps2, 0.5 * max_accel_mps2)
    return MotionBounds(speed_max=m * max_speed_mps, reverse_max=m * min(reverse_max, slip_min_speed_mps),
                        accel_max=m * 0.5 * max_accel_mps2, lateral_accel_max=lat,
                        yaw_rate_max=min(yaw_rate_max, 1e3), yaw_rate_floor=m * yaw_rate_floor_radps,
                        min_turn_radius_m=min_turn_radius_m / m)


def _softplus(x: np.ndarray) -> np.ndarray:
    return np.logaddexp(0.0, _BETA * x) / _BETA


def _softplus_inv(y: np.ndarray) -> np.ndarray:
    y = np.maximum(y, 1e-9)
    return y + np.log(-np.expm1(-_BETA * y)) / _BETA


def speed_of(s: np.ndarray, b: MotionBounds) -> np.ndarray:
    """The speed map g: the real line onto (-reverse_max, speed_max), slope in (0, 1], the identity
    away from the limits."""
    lo, hi = -b.reverse_max, b.speed_max
    return lo + _softplus(hi - _softplus(hi - np.asarray(s, np.float64)) - lo) * (1.0 - 1e-9)


def speed_preimage(v: np.ndarray, b: MotionBounds) -> np.ndarray:
    """The inverse of :func:`speed_of`, for speeds clipped just inside the limits."""
    lo, hi = -b.reverse_max, b.speed_max
    v = np.clip(np.asarray(v, np.float64), lo + 0.05, hi - 0.05)
    h = lo + _softplus_inv((v - lo) / (1.0 - 1e-9))
    return hi - _softplus_inv(hi - h)


@dataclass(frozen=True)
class Anchor:
    """The fixed start of a window: the state before it, as the previous window solved it."""

    x: float
    y: float
    yaw: float
    z: float
    s: float
    """The speed parameter (pre-image of the speed) of the step into the anchored state."""
    dt_before: float
    """Seconds of that step."""


@dataclass(frozen=True)
class Priors:
    """Whitening of the model's random-walk priors."""

    accel_std: float
    """Longitudinal acceleration, m/s^2."""
    yaw_accel_std: float
    """Change of the yaw rate per second, rad/s^2."""
    z_step_std_m: float
    """Height change per step, metres."""


class Layout:
    """Where each control sits in the parameter vector of K states (free start or anchored)."""

    def __init__(self, times_s: np.ndarray, anchor: Anchor | None) -> None:
        self.t = np.asarray(times_s, np.float64)
        self.k = len(self.t)
        self.dt = np.maximum(np.diff(self.t), 1e-6)
        self.anchor = anchor
        self.n_start = 4 if anchor is None else 0
        # One acceleration per state that has a step on both sides (the anchored state included).
        if anchor is None:
            self.mid = 0.5 * (self.dt[1:] + self.dt[:-1])
        else:
            self.mid = 0.5 * (np.r_[anchor.dt_before, self.dt[:-1]] + self.dt)
        self.n_a, self.n_u = len(self.mid), self.k - 1
        self.n = self.n_start + self.n_a + self.n_u + self.k

    def bounds(self, b: MotionBounds) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = np.full(self.n, -np.inf), np.full(self.n, np.inf)
        a = slice(self.n_start, self.n_start + self.n_a)
        u = slice(a.stop, a.stop + self.n_u)
        lo[a], hi[a] = -b.accel_max, b.accel_max
        lo[u], hi[u] = -1.0, 1.0
        return lo, hi


def integrate(theta: np.ndarray, lay: Layout, b: MotionBounds):
    """States of a batch of parameter vectors ``theta`` (B, n): (B, K, 4) x, y, z, yaw (world, metres,
    radians), (B, K-1) step speeds s and v (m/s) and yaw rates w (rad/s)."""
    th = np.atleast_2d(theta)
    nb, dt = len(th), lay.dt
    i = lay.n_start
    a, u, z = th[:, i:i + lay.n_a], th[:, i + lay.n_a:i + lay.n_a + lay.n_u], th[:, i + lay.n_a + lay.n_u:]
    if lay.anchor is None:
        x0, y0, yaw0, s0 = th[:, 0], th[:, 1], th[:, 2], th[:, 3]
        s = s0[:, None] + np.concatenate([np.zeros((nb, 1)), np.cumsum(a * lay.mid, axis=1)], axis=1)
    else:
        an = lay.anchor
        x0, y0, yaw0 = np.full(nb, an.x), np.full(nb, an.y), np.full(nb, an.yaw)
        s = an.s + np.cumsum(a * lay.mid, axis=1)
    v = speed_of(s, b)
    w = b.yaw_rate_cap(v) * u
    dth = w * dt
    yaw = yaw0[:, None] + np.concatenate([np.zeros((nb, 1)), np.cumsum(dth, axis=1)], axis=1)
    m = yaw[:, :-1] + 0.5 * dth
    x = x0[:, None] + np.concatenate([np.zeros((nb, 1)), np.cumsum(v * dt * np.cos(m), axis=1)], axis=1)
    y = y0[:, None] + np.concatenate([np.zeros((nb, 1)), np.cumsum(v * dt * np.sin(m), axis=1)], axis=1)
    return np.stack([x, y, z, yaw], axis=2), s, v, w


def prior_residuals(theta: np.ndarray, lay: Layout, b: MotionBounds, pr: Priors) -> np.ndarray:
    """(B, R) whitened random-walk priors of a batch: accelerations, changes of the yaw rate, height
    steps (and, anchored, the height against the anchor's)."""
    th = np.atleast_2d(theta)
    states, _, _, w = integrate(th, lay, b)
    a = th[:, lay.n_start:lay.n_start + lay.n_a]
    z = states[:, :, 2]
    r = [a * np.sqrt(lay.mid) / pr.accel_std,
         np.diff(w, axis=1) / (pr.yaw_accel_std * np.sqrt(0.5 * (lay.dt[1:] + lay.dt[:-1]))),
         np.diff(z, axis=1) / pr.z_step_std_m]
    if lay.anchor is not None:
        r.append((z[:, :1] - lay.anchor.z) / pr.z_step_std_m)
    return np.concatenate(r, axis=1)


DataFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""Data residuals: (rows (M,) indices of the data rows, their states (M, 4) x, y, z, yaw) -> (M, T),
row m depending on ``states[m]`` only."""
RowsFn = Callable[[np.ndarray], np.ndarray]
"""A window's data residuals: its rows' states (M, 4) -> (M, T)."""


def _jacobian(theta: np.ndarray, lay: Layout, b: MotionBounds, pr: Priors, data: RowsFn, steps: np.ndarray):
    """Dense Jacobian of [data rows, prior rows]: the data rows' derivatives with respect to their own
    state (finite differences, vectorised over the rows) chained with the states' derivatives with
    respect to the parameters (finite differences of the cheap integrator)."""
    h = 1e-6 * np.maximum(1.0, np.abs(theta))
    batch = np.vstack([theta, theta + np.diag(h)])
    states, _, _, _ = integrate(batch, lay, b)
    d_states = (states[1:] - states[:1]) / h[:, None, None]  # (n, K, 4)
    prior = prior_residuals(batch, lay, b, pr)
    d_prior = ((prior[1:] - prior[:1]) / h[:, None]).T
    base = states[0, steps]
    r0 = data(base)
    m, t = r0.shape
    d_data = np.empty((m, t, 4))
    for c in range(4):
        e = 1e-6 * max(1.0, float(np.max(np.abs(base[:, c]))) if len(base) else 1.0)
        moved = base.copy()
        moved[:, c] += e
        d_data[:, :, c] = (data(moved) - r0) / e
    j_data = np.einsum("mtc,pmc->mtp", d_data, d_states[:, steps, :]).reshape(m * t, lay.n)
    return np.vstack([j_data, d_prior])


@dataclass(frozen=True)
class WindowFit:
    """The solution of one window."""

    theta: np.ndarray
    states: np.ndarray
    """(K, 4) x, y, z, yaw."""
    s: np.ndarray
    v: np.ndarray
    w: np.ndarray
    jac: np.ndarray
    """Dense Jacobian at the solution (data rows first)."""
    n_data_rows: int


def initial_theta(lay: Layout, b: MotionBounds, positions: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Controls whose integral starts on ``positions`` (K, 3) and ``yaw`` (K,) (unwrapped): step speeds
    along the mean heading and yaw rates by finite differences, clipped into the bounds."""
    p, yaw = np.asarray(positions, np.float64), np.asarray(yaw, np.float64)
    dt = lay.dt
    dy = np.diff(yaw)
    mh = yaw[:-1] + 0.5 * dy
    v = np.sum(np.diff(p[:, :2], axis=0) * np.stack([np.cos(mh), np.sin(mh)], axis=1), axis=1) / dt
    s = speed_preimage(v, b)
    eps = 1e-6
    if lay.anchor is None:
        a = np.diff(s) / lay.mid
        start = [p[0, 0], p[0, 1], yaw[0], s[0]]
    else:
        a = np.diff(np.r_[lay.anchor.s, s]) / lay.mid
        start = []
    a = np.clip(a, -b.accel_max + eps, b.accel_max - eps)
    u = np.clip(dy / dt / b.yaw_rate_cap(speed_of(s, b)), -1.0 + eps, 1.0 - eps)
    return np.concatenate([start, a, u, p[:, 2]])


def solve_window(lay: Layout, b: MotionBounds, pr: Priors, data: RowsFn, steps: np.ndarray, theta0: np.ndarray,
                 max_nfev: int, tol: float) -> WindowFit:
    """``least_squares`` ('trf', box bounds on the controls) of one window's data rows (``data`` of the
    states ``steps`` (M,), window indices) and prior rows."""
    steps = np.asarray(steps, np.int64)

    def fun(th):
        states, _, _, _ = integrate(th, lay, b)
        return np.concatenate([data(states[0, steps]).ravel(), prior_residuals(th, lay, b, pr)[0]])

    lo, hi = lay.bounds(b)
    x0 = np.clip(theta0, lo + 1e-9, hi - 1e-9)
    res = least_squares(fun, x0, jac=lambda th: _jacobian(th, lay, b, pr, data, steps), bounds=(lo, hi),
                        method="trf", x_scale="jac", tr_solver="lsmr", max_nfev=max_nfev, ftol=tol, xtol=tol)
    states, s, v, w = integrate(res.x, lay, b)
    n_rows = int(data(states[0, steps]).size)
    return WindowFit(res.x, states[0], s[0], v[0], w[0], np.asarray(res.jac), n_rows)


@dataclass(frozen=True)
class BoundedFit:
    """A whole track's bounded trajectory."""

    states: np.ndarray
    """(K, 4) float64 x, y, z (world, metres) and yaw (radians, continuous) per state."""
    speed: np.ndarray
    """(K-1,) float64 speed of each step along its mean heading, m/s."""
    yaw_rate: np.ndarray
    """(K-1,) float64 yaw rate of each step, rad/s."""
    windows: tuple[WindowFit, ...]
    """The solved windows (one for a short track)."""


def window_starts(k: int, window: int, overlap: int) -> list[int]:
    """First state of each window over K states: windows of ``window`` states overlapping by
    ``overlap``, the last one ending at K."""
    if k <= window:
        return [0]
    step = max(1, window - overlap)
    starts = list(range(0, k - window, step))
    return starts + [k - window] if starts[-1] != k - window else starts


def _follow_guess(lay: Layout, b: MotionBounds, pr: Priors, positions: np.ndarray, theta0: np.ndarray,
                  sigma_m: float) -> np.ndarray:
    """Controls whose integral follows the guessed ``positions`` (K, 3) of a window (soft-L1 at
    ``sigma_m``): the start of the data solve, since controls from finite differences of noisy
    positions drift once integrated."""
    steps = np.arange(lay.k)

    def rows(x):
        return _soft_l1((x[:, :3] - positions) / sigma_m)

    return solve_window(lay, b, pr, rows, steps, theta0, _GUESS_NFEV, 1e-6).theta


_GUESS_NFEV = 40
"""Function evaluations of :func:`_follow_guess` (a cheap problem)."""


def _soft_l1(r: np.ndarray) -> np.ndarray:
    """Residuals whose squares sum to scipy's 'soft_l1' cost of ``r``."""
    z = np.maximum(r * r, 1e-24)
    return r * np.sqrt(2.0 * (np.sqrt(1.0 + z) - 1.0) / z)


def solve_bounded(times_s: np.ndarray, b: MotionBounds, pr: Priors, data: DataFn, steps: np.ndarray,
                  guess_positions: np.ndarray, guess_yaw: np.ndarray, max_nfev: int, tol: float,
                  window: int = 120, overlap: int = 30, guess_sigma_m: float | None = None) -> BoundedFit:
    """The bounded trajectory of K >= 2 states best explaining the data rows (``data``; row m belongs
    to state ``steps[m]`` of the track), started from a guess ((K, 3) positions, (K,) yaws). Windows
    after the first are anchored at the first state they take over from the one before, so the joined
    controls are one sequence within the bounds. With ``guess_sigma_m`` each window first follows the
    guessed positions (robustly, at that scale) before it is solved against the data."""
    t = np.asarray(times_s, np.float64)
    k = len(t)
    if k < 2:
        raise ValueError("the bounded motion model needs at least 2 states")
    steps = np.asarray(steps, np.int64)
    starts = window_starts(k, window, overlap)
    states = np.empty((k, 4))
    s_all, v_all, w_all = np.empty(k - 1), np.empty(k - 1), np.empty(k - 1)
    guess_p, guess_y = np.array(guess_positions, np.float64), np.unwrap(np.asarray(guess_yaw, np.float64))
    fits, anchor = [], None
    for n, b0 in enumerate(starts):
        e = min(k, b0 + window)
        lay = Layout(t[b0:e], anchor)
        rows = np.flatnonzero((steps >= b0) & (steps < e))
        theta0 = initial_theta(lay, b, guess_p[b0:e], guess_y[b0:e])
        if guess_sigma_m is not None:
            theta0 = _follow_guess(lay, b, pr, guess_p[b0:e], theta0, guess_sigma_m)
        fit = solve_window(lay, b, pr, lambda x, rows=rows: data(rows, x), steps[rows] - b0, theta0, max_nfev, tol)
        fits.append(fit)
        keep_to = starts[n + 1] if n + 1 < len(starts) else e
        states[b0:keep_to] = fit.states[:keep_to - b0]
        hi = min(keep_to, e - 1) - b0
        s_all[b0:b0 + hi], v_all[b0:b0 + hi], w_all[b0:b0 + hi] = fit.s[:hi], fit.v[:hi], fit.w[:hi]
        if n + 1 < len(starts):
            j = keep_to - b0
            x, y, z, yaw = (float(c) for c in fit.states[j])
            anchor = Anchor(x, y, yaw, z, float(fit.s[j - 1]), float(lay.dt[j - 1]))
            # The next window's guess starts where this one's solution is.
            guess_p[keep_to:e] = fit.states[j:, :3]
            guess_y[keep_to:e] = fit.states[j:, 3]
    if k >= 2:
        states[-1] = fits[-1].states[-1]
    return BoundedFit(states, v_all, w_all, tuple(fits))
