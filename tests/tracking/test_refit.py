"""Track-level refit (tracking.refit) on generated tracks: a camera (moving or not) over flat ground
sees a vehicle; the single-frame fits carry 10 % depth noise, the boxes a pixel of noise."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from benchmarks.tracking.scenario import box_mesh
from core.camera import project
from core.geometry import invert_T, make_T, rot_z
from core.road import camera_pose, ground_plane_from_pose
from core.types import CameraIntrinsics, Track, VehicleEvidence
from tracking.finalize import yaw_to_quaternions
from tracking.refit import DEFAULT, evidence_by_track, refit_track, refit_tracks, solve_track
from tracking.refit.solve import select
from tracking.refit.terms import box_corners, outline_points, robustify

CAM = CameraIntrinsics(fx=720.0, fy=720.0, cx=620.0, cy=187.0, width=1242, height=375)
DIMS = np.array([4.5, 1.8, 1.5])
DT = 0.1
MESH = box_mesh(np.zeros(0))


def _evidence(T_wc, T_wv, rng, depth_frac=0.10, box_px=0.7, spike_m=0.0):
    """One frame's evidence of a vehicle at ``T_wv`` seen from ``T_wc``: the fit's position pushed
    along the line of sight by ``depth_frac`` noise (plus ``spike_m``), its yaw off by a few degrees."""
    T_cv = invert_T(T_wc) @ T_wv
    p = T_cv[:3, 3]
    ray = p / np.linalg.norm(p)
    T_fit = T_cv.copy()
    T_fit[:3, 3] = p + ray * (depth_frac * np.linalg.norm(p) * rng.standard_normal() + spike_m) \
        + 0.02 * rng.standard_normal(3)
    T_fit[:3, :3] = T_cv[:3, :3] @ rot_z(np.radians(3.0) * rng.standard_normal())
    corners = (T_cv[:3, :3] @ np.asarray(MESH.vertices, np.float64).T).T + T_cv[:3, 3]
    uv, _ = project(CAM, corners)
    box = np.r_[uv.min(0), uv.max(0)] + box_px * rng.standard_normal(4)
    plane = ground_plane_from_pose(T_wc)
    return T_fit, box, plane


def _track_and_evidence(positions, yaws, cam_positions, seed=0, spike_at=None, spike_m=8.0, track_id=1):
    """A Track whose poses are the raw per-frame fits (as a tracker would pass them on, unsmoothed)
    and its evidence."""
    rng = np.random.default_rng(seed)
    k = len(positions)
    ev, fit_pos, fit_yaw = [], [], []
    for i in range(k):
        T_wc = camera_pose(1.65)
        T_wc[:3, 3] += cam_positions[i]
        T_wv = make_T(rot_z(yaws[i]), positions[i])
        T_fit, box, plane = _evidence(T_wc, T_wv, rng, spike_m=spike_m if i == spike_at else 0.0)
        ev.append(VehicleEvidence(frame_index=i, time_s=i * DT, camera=CAM, T_world_from_cam=T_wc,
                                  T_cam_from_vehicle=T_fit, ground_normal_cam=plane.normal,
                                  ground_offset_m=plane.offset, box_xyxy=box, confidence=0.9))
        T_w = T_wc @ T_fit
        fit_pos.append(T_w[:3, 3])
        fit_yaw.append(np.arctan2(T_w[1, 0], T_w[0, 0]))
    track = Track(track_id=track_id, frame_indices=np.arange(k), times_s=np.arange(k) * DT,
                  translations=np.array(fit_pos), quaternions_xyzw=yaw_to_quaternions(np.array(fit_yaw)),
                  observed=np.ones(k, bool), vehicle_type="notchback", shape_coeffs=np.zeros(0, np.float32),
                  dimensions_lwh=DIMS.astype(np.float32), mesh=MESH, texture=None, confidence=0.9)
    return track, ev


def _parked(k=30, seed=0):
    """A car parked 35 m ahead and 4 m to the right of a camera driving at 10 m/s."""
    pos = np.tile([35.0, -4.0, 0.0], (k, 1))
    cam = np.column_stack([np.arange(k) * DT * 10.0, np.zeros(k), np.zeros(k)])
    return _track_and_evidence(pos, np.full(k, 0.1), cam, seed)


def _turning(k=40, speed=10.0, yaw_rate=0.4, seed=0, spike_at=None):
    """A car turning left at ``speed`` (m/s) and ``yaw_rate`` (rad/s) 20-35 m ahead of a parked camera."""
    t = np.arange(k) * DT
    yaw = np.pi / 2 + yaw_rate * t
    r = speed / yaw_rate if yaw_rate else None
    if r is None:
        pos = np.column_stack([np.full(k, 25.0), -6.0 + speed * t, np.zeros(k)])
    else:
        pos = np.column_stack([30.0 + r * np.cos(yaw - np.pi / 2) - r, -6.0 + r * np.sin(yaw - np.pi / 2),
                               np.zeros(k)])
    return _track_and_evidence(pos, yaw, np.zeros((k, 3)), seed, spike_at=spike_at), pos, yaw


def test_static_car_from_moving_camera_is_static_within_10cm():
    track, ev = _parked()
    raw_err = np.linalg.norm(track.translations - [35.0, -4.0, 0.0], axis=1).max()
    out = refit_track(track, ev)
    err = np.linalg.norm(out.translations - [35.0, -4.0, 0.0], axis=1)
    assert out.motion == "static"
    assert raw_err > 1.0  # the single-frame fits are metres off ...
    assert err.max() < 0.1  # ... the track-level solve is not


def test_turning_car_is_smooth_and_within_bounds():
    (track, ev), pos, _ = _turning()
    out = refit_track(track, ev)
    assert out.motion == "moving"
    p = out.translations[:, :2]
    v = np.diff(p, axis=0) / DT
    acc = np.linalg.norm(np.diff(v, axis=0) / DT, axis=1)
    q = out.quaternions_xyzw
    yaw = np.unwrap(2 * np.arctan2(q[:, 2], q[:, 3]))
    raw_acc = np.linalg.norm(np.diff(np.diff(track.translations[:, :2], axis=0), axis=0) / DT ** 2, axis=1)
    assert np.linalg.norm(v, axis=1).max() < DEFAULT.speed_max
    assert np.abs(np.diff(yaw) / DT).max() <= DEFAULT.yaw_rate_max + 1e-6
    assert acc.max() < DEFAULT.accel_max + DEFAULT.lateral_accel_max  # tangential + centripetal
    assert raw_acc.max() > 50.0  # the raw fits jump by metres between frames
    assert np.sqrt(np.mean(np.sum((out.translations - pos) ** 2, axis=1))) < 0.5
    # Velocity along the heading: the car faces its direction of travel.
    heading = np.stack([np.cos(yaw[:-1]), np.sin(yaw[:-1])], axis=1)
    assert np.all(np.sum(heading * v, axis=1) > 0.8 * np.linalg.norm(v, axis=1))


def test_depth_spike_in_one_frame_is_absorbed():
    (track, ev), pos, _ = _turning(spike_at=20)
    assert np.linalg.norm(track.translations[20] - pos[20]) > 6.0
    out = refit_track(track, ev)
    err = np.linalg.norm(out.translations - pos, axis=1)
    assert err[20] < 0.6
    assert err.max() < 1.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bic_picks_static_for_parked_cars(seed):
    track, ev = _parked(seed=seed)
    static, moving = solve_track(track, ev)
    assert static.bic < moving.bic


@pytest.mark.parametrize("speed", [2.0, 10.0])
def test_bic_picks_moving_for_moving_cars(speed):
    (track, ev), _, _ = _turning(speed=speed, yaw_rate=0.0, seed=3)
    static, moving = solve_track(track, ev)
    assert moving.bic < static.bic


def test_refit_tracks_keeps_tracks_without_evidence_and_honours_enabled():
    track, ev = _parked(k=15)
    other, _ = _parked(k=15, seed=5)
    other = Track(**{**other.__dict__, "track_id": 2})
    out = refit_tracks([track, other], {1: ev})
    assert out[0].motion == "static" and out[1] is other
    assert refit_tracks([track], {1: ev}, DEFAULT.with_(enabled=False))[0] is track


def test_short_tracks_stay_moving_even_where_static_fits_better():
    track, ev = _parked(k=8, seed=1)  # (seed 0's 8 frames make its moving solution drift at 3 m/s)
    static, moving = solve_track(track, ev)
    assert static.bic < moving.bic  # the evidence says parked ...
    assert refit_track(track, ev).motion == "moving"  # ... but 8 frames are too few to freeze a vehicle
    assert refit_track(track, ev, DEFAULT.with_(static_min_observations=5, static_min_span_s=0.5)).motion == "static"


def test_outline_is_the_extreme_mesh_points_or_the_box_corners():
    rng = np.random.default_rng(0)
    blob = rng.standard_normal((2000, 3)) * [2.0, 0.8, 0.6] + [0.0, 0.0, 0.8]
    pts = outline_points(blob, DIMS)
    assert 8 <= len(pts) <= 64
    # Seen from any side, the outline's extent is the blob's within 5 %.
    for d in rng.standard_normal((20, 3)):
        d /= np.linalg.norm(d)
        full, part = blob @ d, pts @ d
        assert part.max() <= full.max() + 1e-12 and part.max() > full.max() - 0.05 * np.ptp(full)
    np.testing.assert_array_equal(outline_points(None, DIMS), box_corners(DIMS))
    np.testing.assert_array_equal(outline_points(np.zeros((5, 3)), DIMS), box_corners(DIMS))  # flat: no hull


def test_a_track_whose_moving_solution_drives_is_not_static_whatever_bic_says():
    track, ev = _parked()
    static, moving = solve_track(track, ev)
    fast = dataclasses.replace(moving, speed=np.full(len(moving.speed), 12.0))
    n, span = int(track.observed.sum()), float(track.times_s[-1] - track.times_s[0])
    assert select(static, moving, DEFAULT, n, span).model == "static"
    assert select(static, fast, DEFAULT, n, span).model == "moving"


def test_robustify_matches_scipy_robust_cost():
    r = np.linspace(-6, 6, 25)
    f = 1.5
    z = (r / f) ** 2
    expected = {"soft_l1": 2 * (np.sqrt(1 + z) - 1), "huber": np.where(z <= 1, z, 2 * np.sqrt(z) - 1),
                "cauchy": np.log1p(z), "linear": z}
    for loss, rho in expected.items():
        assert np.allclose(robustify(r, loss, f) ** 2, f ** 2 * rho)


def test_evidence_by_track_follows_the_association():
    from tracking.config import DEFAULT as TRACKER
    from tracking.tracker import Tracker
    from tracking.types import T_from_xyz_yaw, TrackObservation

    tracker = Tracker(TRACKER)
    frames = {}
    for f in range(5):
        obs = [TrackObservation(T_world_from_vehicle=T_from_xyz_yaw([20.0 + 0.5 * f, y, 0.0], 0.0), payload=i)
               for i, y in enumerate((-5.0, 5.0))]
        tracker.update(obs, f, f * DT)
        T = camera_pose(1.65)
        frames[f] = [VehicleEvidence(frame_index=f, time_s=f * DT, camera=CAM, T_world_from_cam=T,
                                     T_cam_from_vehicle=invert_T(T) @ o.T_world_from_vehicle,
                                     ground_normal_cam=[0.0, -1.0, 0.0], ground_offset_m=1.65) for o in obs]
    got = evidence_by_track(tracker.confirmed, frames)
    assert sorted(len(v) for v in got.values()) == [5, 5]
    for ev in got.values():
        ys = {round(float((e.T_world_from_cam @ e.T_cam_from_vehicle)[1, 3])) for e in ev}
        assert len(ys) == 1
