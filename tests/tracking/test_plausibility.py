"""The export check: kinematic bounds (split or drop), one pose for static vehicles, heading along
the motion, no overlapping vehicles, and the wrong-frame-rate warning."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from benchmarks.tracking.scenario import box_mesh
from core.geometry import footprint_corners, footprint_penetration, footprint_push_along
from core.types import Track
from tracking.config import PlausibilityConfig
from tracking.plausibility import (
    kinematic_figures,
    make_plausible,
    pair_overlaps,
    suggest_frame_rate,
    track_yaws,
)

CFG = PlausibilityConfig()


def _track(track_id, xy, yaw, fps=10.0, start=0, confidence=0.8, motion="moving", observed=None):
    xy = np.asarray(xy, np.float64)
    k = len(xy)
    frames = np.arange(start, start + k)
    yaw = np.broadcast_to(np.asarray(yaw, np.float64), (k,))
    return Track(track_id=track_id, frame_indices=frames, times_s=frames / fps,
                 translations=np.c_[xy, np.zeros(k)], quaternions_xyzw=Rotation.from_euler("z", yaw[:, None]).as_quat(),
                 observed=np.ones(k, bool) if observed is None else observed, vehicle_type="notchback",
                 shape_coeffs=np.zeros(3, np.float32), dimensions_lwh=np.array([4.4, 1.8, 1.5], np.float32),
                 mesh=box_mesh(np.zeros(3)), texture=None, confidence=confidence, motion=motion)


def _straight(track_id, n=30, speed=10.0, y=0.0, x0=0.0, **kw):
    t = np.arange(n) / 10.0
    return _track(track_id, np.c_[x0 + speed * t, np.full(n, y)], 0.0, **kw)


def test_footprint_penetration_is_the_separating_push():
    a = footprint_corners([0.0, 0.0], 0.0, 4.0, 2.0)
    b = footprint_corners([0.0, 1.5], 0.0, 4.0, 2.0)  # 0.5 m into a from the left
    depth, axis = footprint_penetration(a, b)
    assert depth == pytest.approx(0.5)
    assert axis == pytest.approx([0.0, 1.0])
    moved = footprint_corners(np.array([0.0, 1.5]) + depth * axis, 0.0, 4.0, 2.0)
    assert footprint_penetration(a, moved)[0] == pytest.approx(0.0, abs=1e-9)
    rotated = footprint_corners([3.5, 0.0], np.pi / 4, 4.0, 2.0)  # corner into a's front
    assert footprint_penetration(a, rotated)[0] > 0
    assert footprint_penetration(a, footprint_corners([10.0, 0.0], 0.3, 4.0, 2.0)) == (0.0, pytest.approx([0, 0]))


def test_footprint_push_along_one_direction():
    a = footprint_corners([0.0, 0.0], 0.0, 4.0, 2.0)
    b = footprint_corners([3.0, 0.0], 0.0, 4.0, 2.0)  # 1 m into a's front
    assert footprint_push_along(a, b, np.array([1.0, 0.0])) == pytest.approx(1.0)
    assert footprint_push_along(a, b, np.array([-1.0, 0.0])) == pytest.approx(7.0)  # through to the far side
    assert footprint_push_along(a, b, np.array([0.0, 1.0])) == pytest.approx(2.0)
    assert footprint_push_along(a, footprint_corners([6.0, 0.0], 0.0, 4.0, 2.0), np.array([0.0, 1.0])) == 0.0


def test_a_plausible_track_passes_unchanged():
    t = _straight(1)
    out, rep = make_plausible([t], CFG)
    assert len(out) == 1 and rep.within_bounds_before == 1.0 and rep.split == rep.dropped == 0
    np.testing.assert_allclose(out[0].translations, t.translations)


def test_an_implausible_track_is_split_at_the_offending_step():
    # 20 frames along one road, then a jump of 60 m in one frame (an identity switch), 20 more.
    a = _straight(1, n=40).translations[:, :2].copy()
    a[20:, 0] += 60.0
    out, rep = make_plausible([_track(1, a, 0.0)], CFG)
    assert rep.within_bounds_before == 0.0 and rep.split == 1 and rep.dropped == 0
    assert [len(t.frame_indices) for t in out] == [20, 20]
    assert [t.track_id for t in out] == [1, 2]
    assert all(kinematic_figures(t, CFG).within(CFG) for t in out) and rep.within_bounds_after == 1.0


def test_an_implausible_short_track_is_dropped():
    xy = _straight(1, n=8).translations[:, :2].copy()
    xy[4:, 0] += 30.0  # parts of 4 states: too short to keep
    out, rep = make_plausible([_track(1, xy, 0.0), _straight(2, y=20.0)], CFG)
    assert [t.track_id for t in out] == [2] and rep.dropped == 1 and rep.tracks_out == 1
    assert any("dropped" in w for w in rep.warnings)


def test_a_depth_spike_is_absorbed_by_the_smoother():
    xy = _straight(1).translations[:, :2].copy()
    xy[15, 0] += 4.0  # one frame's monocular depth 4 m off: 40 m/s and 800 m/s^2 as tracked
    out, rep = make_plausible([_track(1, xy, 0.0)], CFG)
    assert rep.within_bounds_before == 0.0 and rep.smoothed == 1 and len(out) == 1
    assert abs(out[0].translations[15, 0] - 15.0) < 0.5
    assert kinematic_figures(out[0], CFG).within(CFG)


def test_static_vehicles_get_one_pose_and_the_majority_heading():
    rng = np.random.default_rng(0)
    xy = np.array([12.0, 4.0]) + rng.normal(0, 0.3, (30, 2))
    yaw = np.where(rng.random(30) < 0.2, np.pi, 0.0) + rng.normal(0, 0.05, 30)  # some 180-degree flips
    out, rep = make_plausible([_track(1, xy, yaw, motion="static")], CFG)
    t = out[0]
    assert t.motion == "static" and rep.static_tracks == 1 and rep.static_detected == 0
    assert np.ptp(t.translations, axis=0).max() == 0.0
    assert np.allclose(track_yaws(t), track_yaws(t)[0]) and abs(track_yaws(t)[0]) < 0.1
    assert 0.2 < rep.static_spread_median_m < 0.6


def test_a_standing_track_left_moving_is_made_static():
    rng = np.random.default_rng(1)
    out, rep = make_plausible([_track(1, np.array([20.0, -3.0]) + rng.normal(0, 0.2, (25, 2)), 0.5)], CFG)
    assert out[0].motion == "static" and rep.static_detected == 1


def test_moving_vehicles_face_their_direction_of_travel():
    t = _straight(1, speed=8.0)
    yaw = np.where(np.arange(30) % 7 == 3, np.pi, 0.0)  # flipped in some frames
    yaw[20:] = np.pi  # and backwards for the last third
    out, rep = make_plausible([_track(1, t.translations[:, :2], yaw)], CFG)
    assert np.abs(np.angle(np.exp(1j * track_yaws(out[0])))).max() < np.radians(CFG.max_slip_deg)
    assert rep.headings_turned >= 10 and kinematic_figures(out[0], CFG).within(CFG)


def test_a_turning_car_stays_within_the_bounds():
    t = np.arange(40) / 10.0
    r, w = 20.0, 0.5  # 10 m/s on a 20 m radius: 5 m/s^2 lateral
    a = w * t
    xy = np.c_[r * np.sin(a), r * (1 - np.cos(a))]
    tr = _track(1, xy, a)
    figs = kinematic_figures(tr, CFG)
    assert figs.max_speed_mps == pytest.approx(10.0, rel=0.01) and figs.within(CFG)
    out, rep = make_plausible([tr], CFG)
    np.testing.assert_allclose(out[0].translations, tr.translations)
    assert rep.within_bounds_after == 1.0


def test_overlapping_vehicles_are_pushed_apart():
    strong = _straight(1, y=0.0, confidence=0.9)
    weak = _straight(2, y=1.2, confidence=0.5)  # driving alongside, 0.6 m into it
    out, rep = make_plausible([weak, strong], CFG)
    assert rep.overlaps_pushed >= 1 and rep.overlaps_left == 0 and rep.overlap_states_dropped == 0
    by_id = {t.track_id: t for t in out}
    # Both were detected: two vehicles, each moves its share (no camera: half each), apart just enough.
    assert by_id[1].translations[:, 1].max() < -0.2 and by_id[2].translations[:, 1].min() > 1.4
    gap = by_id[2].translations[:, 1] - by_id[1].translations[:, 1]
    assert gap.min() >= 1.8 - CFG.overlap_tolerance_m and gap.max() < 2.0
    np.testing.assert_allclose(by_id[1].translations[:, 0], strong.translations[:, 0])
    assert not pair_overlaps(by_id[1], by_id[2], CFG.overlap_tolerance_m)


def test_a_deep_overlap_of_two_detected_vehicles_costs_the_weaker_its_states_there():
    # 1.6 m into each other: more than either may be pushed, the less confident loses those states.
    strong = _straight(1, y=0.0, confidence=0.9)
    weak = _straight(2, n=10, y=0.2, x0=10.0, start=10, confidence=0.5)
    out, rep = make_plausible([weak, strong], CFG)
    assert [t.track_id for t in out] == [1] and rep.overlap_states_dropped == 10
    np.testing.assert_allclose(out[0].translations, strong.translations)


def test_a_jump_near_the_end_costs_the_states_beyond_it_only():
    xy = _straight(1, n=30).translations[:, :2].copy()
    xy[26:, 1] += 25.0  # the last 4 states on another car: more than the smoother may absorb
    out, rep = make_plausible([_track(1, xy, 0.0)], CFG)
    assert [len(t.frame_indices) for t in out] == [26] and rep.dropped == 1 and rep.split == 0
    np.testing.assert_allclose(out[0].translations[:, :2], xy[:26], atol=1e-6)


def test_overlapping_vehicles_ahead_are_pushed_along_the_line_of_sight():
    # Two cars in one lane 20 m ahead of a camera at the origin, 0.6 m into each other (a monocular
    # depth error): both move along the ray, the further one more, so they stay where the image has them.
    strong = _straight(1, x0=20.0, speed=5.0, confidence=0.9)
    weak = _straight(2, x0=23.8, speed=5.0, confidence=0.5)
    cam_t, cam_xy = np.arange(30) / 10.0, np.zeros((30, 2))
    out, rep = make_plausible([strong, weak], CFG, fps=10.0, camera_xy=cam_xy, camera_t=cam_t)
    by_id = {t.track_id: t for t in out}
    assert rep.overlaps_pushed >= 1 and rep.overlaps_left == 0 and rep.overlap_states_dropped == 0
    for t in out:
        np.testing.assert_allclose(t.translations[:, 1], 0.0, atol=1e-6)  # no sideways push
    nearer = strong.translations[:, 0] - by_id[1].translations[:, 0]
    further = by_id[2].translations[:, 0] - weak.translations[:, 0]
    assert nearer.min() > 0.2 and further.min() > nearer.max()
    gap = by_id[2].translations[:, 0] - by_id[1].translations[:, 0]
    assert gap.min() >= 4.4 - CFG.overlap_tolerance_m and gap.max() < 4.6  # pushed just apart
    assert not pair_overlaps(by_id[1], by_id[2], CFG.overlap_tolerance_m)


def test_a_coasting_vehicle_gives_way_to_a_detected_one():
    # The more confident track is only predicted where the two meet; the detected one stays put.
    obs = np.ones(30, bool)
    obs[10:20] = False
    coasting = _straight(1, y=0.0, confidence=0.9, observed=obs)
    seen = _straight(2, n=10, start=10, x0=10.0, y=1.5, confidence=0.5)  # 0.3 m into it, frames 10-19
    out, rep = make_plausible([coasting, seen], CFG)
    by_id = {t.track_id: t for t in out}
    assert rep.overlaps_left == 0 and rep.overlaps_pushed >= 1
    np.testing.assert_allclose(by_id[2].translations, seen.translations)


def test_a_duplicate_track_loses_its_overlapping_states():
    strong = _straight(1, confidence=0.9)
    dup = _straight(2, n=10, x0=5.3, start=5, confidence=0.4)  # the same car, a second track
    out, rep = make_plausible([strong, dup], CFG)
    assert [t.track_id for t in out] == [1] and rep.overlap_states_dropped == 10 and rep.overlaps_left == 0


def test_a_wrong_frame_rate_is_suggested():
    # Vehicles at 15 m/s filmed at 2 Hz, read as 20 frames/s: they seem to drive at 150 m/s.
    fast = [_straight(i, speed=75.0, y=5.0 * i, fps=20.0) for i in range(1, 5)]  # 7.5 m per frame
    assert suggest_frame_rate(np.array([150.0] * 4), 20.0, CFG) == 5.0
    assert suggest_frame_rate(np.array([12.0, 8.0]), 20.0, CFG) is None
    _, rep = make_plausible(fast, CFG, fps=20.0)
    assert rep.suggested_fps == 5.0 and any("--fps" in w for w in rep.warnings)


def test_disabled_check_measures_but_keeps_the_tracks():
    xy = _straight(1, n=40).translations[:, :2].copy()
    xy[20:, 0] += 60.0
    tracks = [_track(1, xy, 0.0)]
    out, rep = make_plausible(tracks, PlausibilityConfig(enabled=False))
    assert out[0] is tracks[0] and rep.within_bounds_before == 0.0 and rep.split == 0


def test_the_robust_solver_is_scipys_soft_l1_and_stays_fast_when_ill_conditioned():
    import time

    import scipy.sparse as sp
    from scipy.optimize import least_squares

    from tracking.plausibility import soft_l1_solve

    rng = np.random.default_rng(3)
    A = sp.csr_matrix(np.vstack([np.eye(12), np.diff(np.eye(12), 2, axis=0) * 3.0]))
    b = np.r_[np.linspace(0, 5, 12) + rng.normal(0, 0.3, 12), np.zeros(10)]
    b[6] += 8.0  # an outlier
    ref = least_squares(lambda x: A @ x - b, np.zeros(12), jac=lambda x: A, loss="soft_l1").x
    np.testing.assert_allclose(soft_l1_solve(A, b, np.zeros(12)), ref, atol=1e-4)
    # 4 ms between frames (a clip read at ten times its rate): the trust-region solver stalled for minutes.
    xy = _straight(1, n=40, speed=300.0).translations[:, :2] + rng.normal(0, 2.0, (40, 2))
    t0 = time.perf_counter()
    make_plausible([_track(1, xy, 0.0, fps=250.0)], CFG, fps=250.0)
    assert time.perf_counter() - t0 < 20.0


def test_a_plausible_but_noisy_far_track_is_repaired_not_dropped():
    # A car 50-60 m ahead at 8 m/s whose monocular depth is off by 6% of its range in each frame
    # (along the line of sight): as tracked it breaks every bound, yet it is one vehicle, smoothly driven.
    rng = np.random.default_rng(4)
    truth = _straight(1, n=30, x0=50.0, speed=8.0, y=3.0)
    xy = truth.translations[:, :2].copy()
    ray = xy / np.linalg.norm(xy, axis=1, keepdims=True)
    xy += ray * (0.06 * np.linalg.norm(xy, axis=1) * rng.standard_normal(30))[:, None]
    cam_t, cam_xy = np.arange(30) / 10.0, np.zeros((30, 2))
    out, rep = make_plausible([_track(1, xy, 0.0)], CFG, fps=10.0, camera_xy=cam_xy, camera_t=cam_t)
    assert rep.within_bounds_before == 0.0 and rep.within_bounds_after == 1.0
    assert len(out) == 1 and len(out[0].frame_indices) == 30 and rep.smoothed == 1
    assert rep.split == 0 and rep.dropped == 0
    err = np.linalg.norm(out[0].translations[:, :2] - truth.translations[:, :2], axis=1)
    noisy = np.linalg.norm(xy - truth.translations[:, :2], axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.5 * np.sqrt(np.mean(noisy ** 2))
