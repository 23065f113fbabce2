"""The bounded motion model (tracking.refit.bounded): whatever its controls, the trajectory passes the
export check's bounds; fitted to states that ask for more, it stays within them; long tracks are
solved in anchored windows that join into one trajectory within the bounds."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from core.types import Track
from tracking.config import PlausibilityConfig
from tracking.finalize import yaw_to_quaternions
from tracking.plausibility import kinematic_figures, motion_bounds
from tracking.refit import DEFAULT
from tracking.refit.bounded import (
    Layout,
    Priors,
    integrate,
    solve_bounded,
    speed_of,
    speed_preimage,
    window_starts,
)

CHECK = PlausibilityConfig()
PRIORS = Priors(accel_std=3.0, yaw_accel_std=0.3, z_step_std_m=0.05)


def _as_track(times, states) -> Track:
    k = len(times)
    return Track(track_id=1, frame_indices=np.arange(k), times_s=np.asarray(times, np.float64),
                 translations=np.asarray(states)[:, :3], quaternions_xyzw=yaw_to_quaternions(np.asarray(states)[:, 3]),
                 observed=np.ones(k, bool), vehicle_type="notchback", shape_coeffs=np.zeros(0, np.float32),
                 dimensions_lwh=np.array([4.4, 1.8, 1.5], np.float32), mesh=None, texture=None, confidence=0.9)


def _positions_data(target):
    def data(rows, states):
        return (states[:, :3] - target[rows]) / 0.5
    return data


@pytest.mark.parametrize("seed", range(6))
def test_any_controls_at_the_bounds_pass_the_export_check(seed):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.03, 0.25, 60))  # uneven frame times
    b = motion_bounds(CHECK)
    lay = Layout(t, None)
    lo, hi = lay.bounds(b)
    theta = rng.uniform(-60.0, 60.0, lay.n)
    a = slice(lay.n_start, lay.n_start + lay.n_a)
    theta[a] = rng.choice([-1.0, 1.0], lay.n_a) * b.accel_max  # the hardest accelerations allowed
    theta = np.clip(theta, lo, hi)
    states, _, v, w = integrate(theta, lay, b)
    figs = kinematic_figures(_as_track(t, states[0]), CHECK)
    assert figs.within(CHECK), figs
    assert np.all(v >= -b.reverse_max) and np.all(v <= b.speed_max)  # (the limits are reached in rounding)
    assert np.all(np.abs(w) <= CHECK.max_yaw_rate(v) + 1e-12)


def test_the_speed_map_is_the_identity_away_from_its_limits_and_inverts():
    b = motion_bounds(CHECK)
    v = np.array([-2.0, 0.0, 5.0, 20.0, 35.0])
    assert np.allclose(speed_of(speed_preimage(v, b), b), v, atol=1e-6)
    s = np.linspace(-100.0, 100.0, 2001)
    g = speed_of(s, b)
    assert g.min() >= -b.reverse_max and g.max() <= b.speed_max
    assert np.all(np.diff(g) >= 0) and np.all(np.diff(g) <= np.diff(s) + 1e-12)  # slope in [0, 1]
    assert abs(speed_of(np.array([10.0]), b)[0] - 10.0) < 0.01


def test_states_that_demand_20_mps2_come_out_within_the_bounds_and_near_them():
    t = np.arange(40) / 10.0
    v = np.where(t < 1.5, 12.0, np.maximum(12.0 - 20.0 * (t - 1.5), 0.0))  # a stop at 20 m/s^2
    x = np.r_[0.0, np.cumsum(v[:-1] * 0.1)]
    target = np.c_[x, np.zeros(40), np.zeros(40)]
    assert kinematic_figures(_as_track(t, np.c_[target, np.zeros(40)]), CHECK).max_accel_mps2 > 19.0
    fit = solve_bounded(t, motion_bounds(CHECK), PRIORS, _positions_data(target), np.arange(40), target,
                        np.zeros(40), max_nfev=30, tol=1e-6)
    assert kinematic_figures(_as_track(t, fit.states), CHECK).within(CHECK)
    assert np.abs(fit.states[:, 0] - x).max() < 2.0
    assert fit.speed[:10].min() > 9.0 and fit.speed[-5:].max() < 1.0  # it still drives, then stops


def test_window_starts_cover_the_track_with_overlaps():
    assert window_starts(50, 120, 30) == [0]
    starts = window_starts(400, 120, 30)
    assert starts[0] == 0 and starts[-1] == 400 - 120
    assert all(0 < b - a <= 90 for a, b in itertools.pairwise(starts))


def test_a_long_track_is_solved_in_windows_joined_within_the_bounds():
    rng = np.random.default_rng(0)
    k = 300
    t = np.arange(k) / 10.0
    truth = np.c_[10.0 * t, 3.0 * np.sin(0.3 * t), np.zeros(k)]
    noisy = truth + rng.normal(0.0, 0.3, (k, 3))
    fit = solve_bounded(t, motion_bounds(CHECK), PRIORS, _positions_data(noisy), np.arange(k), noisy, np.zeros(k),
                        max_nfev=20, tol=1e-6, window=100, overlap=20)
    assert len(fit.windows) >= 3
    assert kinematic_figures(_as_track(t, fit.states), CHECK).within(CHECK)
    assert np.sqrt(np.mean(np.sum((fit.states[:, :2] - truth[:, :2]) ** 2, axis=1))) < 0.3


def test_the_refit_bounds_lie_within_the_export_check():
    b = DEFAULT.motion_bounds()
    v = np.linspace(-b.reverse_max, b.speed_max, 500)
    assert b.speed_max <= CHECK.max_speed_mps and b.reverse_max < CHECK.slip_min_speed_mps
    assert b.accel_max + b.lateral_accel_max <= CHECK.max_accel_mps2
    assert np.all(b.yaw_rate_cap(v) <= CHECK.max_yaw_rate(v))
    assert np.all(np.abs(v) * b.yaw_rate_cap(v) <= b.lateral_accel_max + 1e-9)
