"""The tracker on scripted detections in world coordinates: crossings, occlusion gaps, 180-degree
flips, false positives, parked and turning vehicles, fusion and smoothing."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.tracking.scenario import box_mesh
from tracking import kalman
from tracking.config import DEFAULT, TrackerConfig
from tracking.finalize import finalize, smoothed_states
from tracking.fusion import fuse_shape, fuse_texture, majority_type
from tracking.tracker import Tracker
from tracking.types import T_from_xyz_yaw, TrackObservation, yaw_of_T

FPS = 10.0


def obs(x, y, yaw, payload, conf=1.0, coeffs=None, vtype=None, box=None):
    return TrackObservation(T_world_from_vehicle=T_from_xyz_yaw([x, y, 0.0], yaw), confidence=conf,
                            shape_coeffs=coeffs, vehicle_type=vtype, payload=payload, box_xyxy=box)


def run(frames, config=DEFAULT):
    """frames: list (per frame) of lists of observations. Returns (tracker, tracks)."""
    tr = Tracker(config)
    for f, o in enumerate(frames):
        tr.update(o, f, f / FPS)
    return tr, finalize(tr, box_mesh)


def payload_ids(tracker):
    """{track_id: set of payloads associated with it}."""
    return {r.track_id: {s.observation.payload for s in r.history if s.observation is not None}
            for r in tracker.confirmed}


def track_yaws(track):
    q = track.quaternions_xyzw
    return 2.0 * np.arctan2(q[:, 2], q[:, 3])


def max_step_deg(track):
    y = track_yaws(track)
    return float(np.degrees(np.max(np.abs(kalman.wrap_angle(np.diff(y)))))) if len(y) > 1 else 0.0


# ------------------------------------------------------------------------------------------------


def test_correct_yaw_flips_only_beyond_90_degrees():
    y, f = kalman.correct_yaw(np.radians(80), 0.0)
    assert not f and y == pytest.approx(np.radians(80))
    y, f = kalman.correct_yaw(np.radians(170), 0.0)
    assert f and y == pytest.approx(np.radians(-10))
    y, f = kalman.correct_yaw(np.radians(-175), 4 * np.pi + 0.1)  # continuous reference far from 0
    assert f and y == pytest.approx(4 * np.pi + np.radians(5))


def test_crossing_vehicles_keep_their_ids():
    rng = np.random.default_rng(1)
    frames = []
    for f in range(60):
        t = f / FPS
        a = (-15 + 8 * t, 0.0, 0.0)               # along +X, at the origin at t = 1.875 s
        b = (0.5, -15 + 8 * (t - 0.25), np.pi / 2)  # along +Y, at the origin 0.25 s later (2 m behind)
        frames.append([obs(x + rng.normal(0, 0.2), y + rng.normal(0, 0.2), yaw, pid)
                       for (x, y, yaw), pid in ((a, "A"), (b, "B"))])
    tr, tracks = run(frames)
    ids = payload_ids(tr)
    assert len(tracks) == 2
    assert sorted(map(frozenset, ids.values()), key=sorted) == [frozenset({"A"}), frozenset({"B"})]


def test_oncoming_vehicles_in_adjacent_lanes_keep_their_ids():
    rng = np.random.default_rng(2)
    frames = []
    for f in range(50):
        t = f / FPS
        frames.append([obs(-20 + 10 * t + rng.normal(0, 0.3), -1.75 + rng.normal(0, 0.3), 0.0, "A"),
                       obs(20 - 10 * t + rng.normal(0, 0.3), 1.75 + rng.normal(0, 0.3), np.pi, "B")])
    tr, tracks = run(frames)
    assert len(tracks) == 2 and all(len(s) == 1 for s in payload_ids(tr).values())


def test_occlusion_gap_of_five_frames_keeps_the_id_and_fills_the_gap():
    rng = np.random.default_rng(3)
    frames = []
    for f in range(40):
        t = f / FPS
        seen = not (15 <= f < 20)
        frames.append([obs(10 * t + rng.normal(0, 0.2), 3.0 + rng.normal(0, 0.2), 0.0, "A")] if seen else [])
    _, tracks = run(frames)
    assert len(tracks) == 1
    t = tracks[0]
    assert list(t.frame_indices) == list(range(40))
    assert not t.observed[15:20].any() and t.observed[:15].all() and t.observed[20:].all()
    truth = np.stack([10 * t.times_s, np.full(40, 3.0)], axis=1)
    assert np.max(np.linalg.norm(t.translations[15:20, :2] - truth[15:20], axis=1)) < 0.5


def test_gap_longer_than_max_age_ends_the_track():
    frames = [[obs(0.0, 0.0, 0.0, "A")] if not (5 <= f < 5 + DEFAULT.max_age + 2) else [] for f in range(30)]
    _, tracks = run(frames)
    assert len(tracks) == 2
    assert tracks[0].frame_indices[-1] == 4  # the predicted tail is trimmed


def test_yaw_flips_are_corrected_and_the_output_stays_continuous():
    rng = np.random.default_rng(4)
    frames = []
    flips = {3, 9, 10, 17, 25, 26, 33}
    for f in range(40):
        t = f / FPS
        yaw = 0.3 + np.radians(rng.normal(0, 3.0)) + (np.pi if f in flips else 0.0)
        frames.append([obs(6 * t * np.cos(0.3) + rng.normal(0, 0.2), 6 * t * np.sin(0.3) + rng.normal(0, 0.2),
                           yaw, "A")])
    tr, tracks = run(frames)
    assert len(tracks) == 1
    y = track_yaws(tracks[0])
    assert np.max(np.abs(kalman.wrap_angle(y - 0.3))) < np.radians(8)
    assert max_step_deg(tracks[0]) < 5.0
    assert sum(s.flipped for s in tr.confirmed[0].history) == len(flips)


def test_track_born_backwards_is_turned_around():
    # the first (birth) detection is flipped: a parked car must still come out facing the right way
    rng = np.random.default_rng(5)
    frames = [[obs(5 + rng.normal(0, 0.2), 5 + rng.normal(0, 0.2), 1.0 + (np.pi if f == 0 else 0.0), "P")]
              for f in range(30)]
    _, tracks = run(frames)
    assert len(tracks) == 1
    assert np.max(np.abs(kalman.wrap_angle(track_yaws(tracks[0]) - 1.0))) < np.radians(6)


def test_moving_track_born_backwards_follows_its_motion():
    rng = np.random.default_rng(6)
    frames = [[obs(8 * f / FPS + rng.normal(0, 0.2), rng.normal(0, 0.2), np.pi if f < 2 else 0.0, "A")]
              for f in range(30)]
    _, tracks = run(frames)
    assert np.max(np.abs(kalman.wrap_angle(track_yaws(tracks[0])))) < np.radians(10)


def test_one_frame_false_positive_is_never_born():
    frames = [[obs(f / FPS * 5, 0.0, 0.0, "A")] for f in range(20)]
    frames[7].append(obs(15.0, 8.0, 1.0, "FP"))
    frames[12].append(obs(-9.0, -6.0, 2.0, "FP2"))
    tr, tracks = run(frames)
    assert len(tracks) == 1 and payload_ids(tr) == {1: {"A"}}
    assert tracks[0].track_id == 1  # IDs are handed out at confirmation only


def test_online_update_reports_only_confirmed_tracks():
    tr = Tracker(DEFAULT)
    out = [tr.update([obs(0.0, 0.0, 0.0, "A")], f, f / FPS) for f in range(5)]
    assert [len(o) for o in out] == [0, 0, 1, 1, 1]
    assert out[2][0].track_id == 1 and out[2][0].observed and out[2][0].observation_index == 0
    pred = tr.predict(5, 0.5)
    assert len(pred) == 1 and np.linalg.norm(pred[0].T_world_from_vehicle[:3, 3]) < 0.2
    with pytest.raises(ValueError):
        tr.update([], 3, 0.3)


def test_predict_extrapolates_the_motion_for_the_fitting_prior():
    tr = Tracker(DEFAULT)
    for f in range(20):
        tr.update([obs(10 * f / FPS, 2.0, 0.0, "A")], f, f / FPS)
    p = tr.predict(22, 2.2)[0]
    assert np.allclose(p.T_world_from_vehicle[:3, 3], [22.0, 2.0, 0.0], atol=0.2)
    assert np.allclose(p.velocity[:2], [10.0, 0.0], atol=0.3)


def test_parked_car_stays_put_with_its_orientation():
    rng = np.random.default_rng(7)
    frames = [[obs(12 + rng.normal(0, 0.3), -4 + rng.normal(0, 0.3),
                   2.0 + np.radians(rng.normal(0, 5)) + (np.pi if rng.random() < 0.1 else 0.0), "P")]
              for f in range(100)]
    _, tracks = run(frames)
    assert len(tracks) == 1
    t = tracks[0]
    assert np.sqrt(np.mean(np.sum((t.translations[:, :2] - [12, -4]) ** 2, axis=1))) < 0.15
    assert np.max(np.abs(kalman.wrap_angle(track_yaws(t) - 2.0))) < np.radians(5)


def test_turning_car_heading_follows_its_motion():
    # quarter circle of radius 15 m at 6 m/s; measured yaws are very noisy (20 degrees)
    rng = np.random.default_rng(8)
    r, v = 15.0, 6.0
    w = v / r
    frames, truth = [], []
    for f in range(int((np.pi / 2) / w * FPS)):
        th = w * f / FPS
        x, y, yaw = r * np.sin(th), r * (1 - np.cos(th)), th
        truth.append(yaw)
        frames.append([obs(x + rng.normal(0, 0.2), y + rng.normal(0, 0.2), yaw + np.radians(rng.normal(0, 20)), "T")])
    _, tracks = run(frames)
    t = tracks[0]
    err = np.abs(kalman.wrap_angle(track_yaws(t) - np.array(truth)))
    assert np.degrees(np.sqrt(np.mean(err ** 2))) < 6.0
    # without the motion heading the yaw error is larger
    _, plain = run(frames, DEFAULT.with_(heading_blend_max=0.0))
    err0 = np.abs(kalman.wrap_angle(track_yaws(plain[0]) - np.array(truth)))
    assert np.mean(err) < np.mean(err0)


def test_rts_smoother_reduces_the_error_of_the_filter():
    rng = np.random.default_rng(9)
    n = 80
    truth = np.stack([np.arange(n) / FPS * 7.0, np.full(n, -2.0)], axis=1)
    frames = [[obs(*(truth[f] + rng.normal(0, 0.5, 2)), 0.0, "A")] for f in range(n)]
    tr, _ = run(frames)
    rec = tr.confirmed[0]
    filt, _ = smoothed_states(rec, smooth=False)
    smooth, _ = smoothed_states(rec, smooth=True)
    rms_f = np.sqrt(np.mean(np.sum((filt[:, :2] - truth) ** 2, axis=1)))
    rms_s = np.sqrt(np.mean(np.sum((smooth[:, :2] - truth) ** 2, axis=1)))
    raw = np.sqrt(np.mean(np.sum((np.array([o[0].position[:2] for o in frames]) - truth) ** 2, axis=1)))
    assert rms_s < 0.7 * rms_f < 0.7 * raw


def test_fused_shape_is_the_confidence_weighted_mean():
    coeffs = [np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([2.0, 2.0])]
    conf = [0.5, 0.3, 0.2]
    frames = [[obs(0.0, 0.0, 0.0, "A", conf=conf[f % 3], coeffs=coeffs[f % 3], vtype=("van" if f % 3 == 1 else "suv"))]
              for f in range(9)]
    _, tracks = run(frames)
    t = tracks[0]
    assert np.allclose(t.shape_coeffs, [0.9, 0.7])  # (0.5 [1, 0] + 0.3 [0, 1] + 0.2 [2, 2]) / 1.0
    assert np.allclose(fuse_shape(coeffs, conf), [0.9, 0.7])
    assert t.vehicle_type == "suv"  # votes: suv 3 x (0.5 + 0.2) = 2.1, van 3 x 0.3 = 0.9
    assert majority_type(["van", "suv", "suv"], [0.6, 0.25, 0.25]) == "van"
    assert t.mesh.vertices.shape == (8, 3) and t.texture is None


def test_texture_fusion_uses_the_injected_callable():
    calls = []

    def fuser(textures, weights):
        calls.append((len(textures), np.asarray(weights).tolist()))
        return textures[0]

    assert fuse_texture([None, "t1", "t2"], [1.0, 0.3, 0.7], fuser) == "t1"
    assert calls == [(2, [0.3, 0.7])]
    assert fuse_texture(["t1", "t2"], [0.3, 0.7], None) == "t2"
    assert fuse_texture([None], [1.0], fuser) is None


def test_track_objects_are_well_formed():
    frames = [[obs(f * 0.5, 0.0, 0.2, "A")] for f in range(10)]
    _, tracks = run(frames)
    t = tracks[0]
    assert np.allclose(np.linalg.norm(t.quaternions_xyzw, axis=1), 1.0)
    assert np.all(np.sum(t.quaternions_xyzw[1:] * t.quaternions_xyzw[:-1], axis=1) > 0)
    assert np.allclose(t.quaternions_xyzw[:, :2], 0.0)
    assert np.allclose(t.times_s, t.frame_indices / FPS)
    assert yaw_of_T(T_from_xyz_yaw([0, 0, 0], 0.2)) == pytest.approx(0.2)


def test_config_validation():
    with pytest.raises(ValueError):
        TrackerConfig(min_hits=0)
    with pytest.raises(ValueError):
        TrackerConfig(gate_min_m=5.0, gate_max_m=2.0)
    assert DEFAULT.with_(max_age=3).max_age == 3


def test_gating_starts_a_new_track_instead_of_teleporting():
    frames = [[obs(0.0, 0.0, 0.0, "A")] for f in range(10)] + [[obs(12.0, 0.0, 0.0, "B")] for f in range(10)]
    tr, tracks = run(frames)
    assert len(tracks) == 2 and payload_ids(tr) == {1: {"A"}, 2: {"B"}}
    assert np.allclose(tracks[0].translations[:, :2], 0.0, atol=1e-6)


def test_association_cost_combines_distance_and_box_iou():
    from core.geometry import box_iou
    from tracking.association import INFEASIBLE, assign, association_cost

    assert box_iou([[0, 0, 10, 10]], [[5, 0, 15, 10], [20, 20, 30, 30]]) == pytest.approx(np.array([[1 / 3, 0.0]]))
    # two observations at the same BEV distance from the track: the box decides
    cost = association_cost(np.array([[0.0, 0.0]]), np.array([2.5]), np.array([[1.0, 0.0], [-1.0, 0.0]]),
                            [np.array([0, 0, 10, 10.0])], [np.array([50, 0, 60, 10.0]), np.array([1, 0, 11, 10.0])],
                            DEFAULT)
    assert cost[0, 1] < cost[0, 0]
    assert assign(cost).matches == ((0, 1),)
    far = association_cost(np.array([[0.0, 0.0]]), np.array([2.5]), np.array([[3.0, 0.0]]), None, None, DEFAULT)
    assert far[0, 0] == INFEASIBLE and assign(far).matches == () and assign(far).unmatched_observations == (0,)


def test_observations_from_perception_and_the_camera_frame_prior():
    from benchmarks.tracking.scenario import CAMERA, camera_pose
    from core.geometry import kitti_box_to_T_cam_from_vehicle
    from core.types import Detection, FramePerception, TexturedVehicle, VehicleFit
    from tracking.types import observations_from_perception

    T_wc = camera_pose(0.0, 0.0)  # 1.6 m up, looking along world +X
    T_cv = kitti_box_to_T_cam_from_vehicle(np.array([2.0, 1.6, 20.0]), -np.pi / 2)  # heading = camera +z
    fit = VehicleFit(T_cam_from_vehicle=T_cv, shape_coeffs=np.zeros(3), dimensions_lwh=np.array([4.4, 1.8, 1.5]),
                     vehicle_type="suv", mesh=box_mesh(None), confidence=0.8,
                     detection=Detection(np.array([1, 2, 3, 4.0]), 0.9, "car", "gt"))
    fp = FramePerception(frame_index=0, time_s=0.0, camera=CAMERA, vehicles=(TexturedVehicle(fit, None),))
    with pytest.raises(ValueError, match="camera pose"):
        observations_from_perception(fp)
    (o,) = observations_from_perception(fp, T_wc)
    assert np.allclose(o.position, [20.0, -2.0, 0.0]) and o.yaw == pytest.approx(0.0)
    assert o.payload == 0 and o.vehicle_type == "suv" and np.allclose(o.box_xyxy, [1, 2, 3, 4])
    tr = Tracker()
    for f in range(5):
        tr.update([o], f, f / FPS)
    (p,) = tr.predict(5, 0.5)
    assert np.allclose(p.T_cam_from_vehicle(T_wc), T_cv, atol=1e-6)


def test_track_perceptions_runs_the_whole_stage():
    from benchmarks.tracking.scenario import CAMERA, camera_pose
    from core.geometry import kitti_box_to_T_cam_from_vehicle
    from core.types import FramePerception, TexturedVehicle, VehicleFit
    from tracking.finalize import track_perceptions

    T_wc = camera_pose(0.0, 0.0)
    fps = []
    for f in range(8):
        T_cv = kitti_box_to_T_cam_from_vehicle(np.array([2.0, 1.6, 20.0 + 0.5 * f]), -np.pi / 2)
        fit = VehicleFit(T_cam_from_vehicle=T_cv, shape_coeffs=np.full(3, 0.1 * f), dimensions_lwh=np.ones(3),
                         vehicle_type="van", mesh=box_mesh(None), confidence=1.0)
        fps.append(FramePerception(frame_index=f, time_s=f / FPS, camera=CAMERA, vehicles=(TexturedVehicle(fit, None),),
                                   T_world_from_cam=T_wc))
    (t,) = track_perceptions(fps, box_mesh)
    assert t.vehicle_type == "van" and np.allclose(t.shape_coeffs, 0.35)
    assert np.allclose(t.translations[:, 0], 20.0 + 0.5 * np.arange(8), atol=0.05)


def test_range_dependent_noise_is_an_ellipse_along_the_line_of_sight():
    from tracking import kalman

    cfg = DEFAULT.with_(meas_range_frac=0.05, meas_lateral_frac=0.01)
    R = kalman.measurement_noise(cfg, np.array([0.0, 20.0, 0.0]), np.array([0.0, 0.0, 1.6]))
    # line of sight along world +Y, 20 m: std hypot(0.3, 1.0) along it, hypot(0.3, 0.2) across
    assert R[1, 1] == pytest.approx(0.3 ** 2 + 1.0 ** 2) and R[0, 0] == pytest.approx(0.3 ** 2 + 0.2 ** 2)
    assert R[0, 1] == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(kalman.measurement_noise(DEFAULT, np.array([0.0, 20.0, 0.0]), np.zeros(3)),
                       kalman.measurement_noise(DEFAULT))  # off by default: isotropic
    # the gate follows the ellipse: 3 m along the line of sight is inside it, 3 m across is not
    from tracking.association import gated_distance

    g = gated_distance(np.array([[0.0, 20.0]]), np.zeros((1, 2, 2)), np.array([[0.0, 23.0], [3.0, 20.0]]),
                       np.stack([R[:2, :2], R[:2, :2]]), cfg)
    assert g[0, 0] < 1.0 < g[0, 1]


# --------------------------------------------------------------------------- presets' behaviour switches


def test_weak_detections_continue_tracks_but_never_start_one():
    cfg = DEFAULT.with_(birth_min_confidence=0.8, max_gap_fill=0)
    frames = [[obs(10.0 + 0.5 * f, 0.0, 0.0, ("car", f), conf=0.95 if f < 5 else 0.3),
               obs(30.0, 8.0, 0.0, ("ghost", f), conf=0.3)] for f in range(10)]
    tr, tracks = run(frames, cfg)
    ids = payload_ids(tr)
    assert len(tracks) == 1  # the weak ghost, detected in every frame, never became a track
    assert {p for p, _ in next(iter(ids.values()))} == {"car"} and len(next(iter(ids.values()))) == 10
    _, without = run(frames, DEFAULT)
    assert len(without) == 2


def test_heading_from_motion_off_keeps_the_measured_yaw(monkeypatch):
    # a parked car seen from a moving camera's frame: it moves backwards (-x) while pointing +x
    from tracking.tracker import TrackRecord

    turns = []
    original = TrackRecord.turn_around
    monkeypatch.setattr(TrackRecord, "turn_around", lambda self: (turns.append(self.key), original(self)))
    frames = [[obs(40.0 - 1.0 * f, 3.0, 0.0, f)] for f in range(30)]
    _, on = run(frames, DEFAULT)
    # the motion turns it round once, the measurements' flip streak turns it back, and that is all
    assert len(turns) == 2
    assert np.all(np.abs(kalman.wrap_angle(track_yaws(on[0]))) < np.radians(1))
    turns.clear()
    _, off = run(frames, DEFAULT.with_(heading_from_motion=False))
    assert not turns
    assert np.all(np.abs(kalman.wrap_angle(track_yaws(off[0]))) < np.radians(1))


def test_long_gaps_are_not_back_filled_in_the_output():
    seen = [f for f in range(30) if not (5 <= f < 7 or 15 <= f < 20)]  # gaps of 2 and 5 frames
    frames = [[obs(10.0 + 0.3 * f, 0.0, 0.0, f)] if f in seen else [] for f in range(30)]
    _, filled = run(frames, DEFAULT)
    _, short = run(frames, DEFAULT.with_(max_gap_fill=2))
    assert len(filled) == len(short) == 1
    assert list(filled[0].frame_indices) == list(range(30))
    assert list(short[0].frame_indices) == [f for f in range(30) if not 15 <= f < 20]
    assert short[0].observed.sum() == len(seen)
    with pytest.raises(ValueError):
        DEFAULT.with_(max_gap_fill=-1)


def test_track_confidence_is_the_mean_detection_confidence():
    frames = [[obs(10.0 + 0.3 * f, 0.0, 0.0, f, conf=0.5 + 0.04 * f)] for f in range(10)]
    _, tracks = run(frames, DEFAULT)
    assert tracks[0].confidence == pytest.approx(np.mean(0.5 + 0.04 * np.arange(10)))


def _dims_obs(x, y, payload, dims):
    return TrackObservation(T_world_from_vehicle=T_from_xyz_yaw([x, y, 0.0], 0.0), payload=payload,
                            dimensions_lwh=np.array(dims))


def test_track_lost_longer_than_max_age_is_reidentified():
    # 8 m/s along x; missed for frames 12..23 (1.2 s, beyond max_age 10) then found again
    seen = [f for f in range(40) if not 12 <= f < 24]
    frames = [[_dims_obs(5.0 + 0.8 * f, 0.0, f, [4.4, 1.8, 1.5])] if f in seen else [] for f in range(40)]
    tr, off = run(frames, DEFAULT.with_(reid_max_gap_s=0.0))
    assert len(off) == 2
    _, on = run(frames, DEFAULT.with_(reid_max_gap_s=1.5))
    assert len(on) == 1 and on[0].track_id == 1
    t = on[0]
    assert list(t.frame_indices) == list(range(40)) and t.observed.sum() == len(seen)
    # the coasted gap lies on the straight line the vehicle drove
    assert np.allclose(t.translations[:, 0], 5.0 + 0.8 * np.arange(40), atol=0.3)
    assert len(tr.confirmed) == 2  # the tracker's own records are left as they were


def test_reidentification_needs_position_and_shape_to_agree():
    seen = [f for f in range(40) if not 12 <= f < 24]
    far = [[_dims_obs(5.0 + 0.8 * f + (15.0 if f >= 24 else 0.0), 0.0, f, [4.4, 1.8, 1.5])] if f in seen else []
           for f in range(40)]
    _, tracks = run(far, DEFAULT.with_(reid_max_gap_s=1.5))
    assert len(tracks) == 2  # 15 m beyond where it would have driven
    other = [[_dims_obs(5.0 + 0.8 * f, 0.0, f, [4.4, 1.8, 1.5] if f < 12 else [5.6, 2.0, 2.2])] if f in seen else []
             for f in range(40)]
    _, tracks = run(other, DEFAULT.with_(reid_max_gap_s=1.5))
    assert len(tracks) == 2  # a van where a car was lost is another vehicle


def test_prediction_bridges_about_a_second_at_any_frame_rate():
    # 30 fps, missed for 20 frames (0.67 s): more than max_age (10) frames, less than max_coast_s (1 s)
    fps = 30.0
    seen = [f for f in range(60) if not 20 <= f < 40]
    tracks = {}
    for coast in (1.0, 0.0):
        tr = Tracker(DEFAULT.with_(max_coast_s=coast, reid_max_gap_s=0.0))
        for f in range(60):
            tr.update([obs(5.0 + 8.0 * f / fps, 0.0, 0.0, f)] if f in seen else [], f, f / fps)
        tracks[coast] = finalize(tr, box_mesh)
    assert len(tracks[1.0]) == 1 and list(tracks[1.0][0].frame_indices) == list(range(60))
    assert len(tracks[0.0]) == 2


def test_a_far_car_whose_depth_jumps_is_one_track_by_its_box():
    """A parked car 60 m ahead whose per-frame depth jumps by up to 15 m (a monocular fit of an
    18 px tall car, as on the demo clip), with a steady box: one track. Without the box rescue of
    the gate (``gate_iou_rescue=0``) no two frames associate and no track is ever confirmed."""
    from tracking.association import INFEASIBLE, association_cost

    depth = 60.0 + np.array([0.0, 3.0, 20.0, 7.0, 6.0, -2.0, 8.0, 9.0, 1.0, 12.0])
    box = np.array([617.0, 176.0, 636.0, 193.0])
    frames = [[obs(d, 1.5, 0.0, f, box=box + 0.5 * (f % 2))] for f, d in enumerate(depth)]
    tr, tracks = run(frames)
    assert len(tracks) == 1 and payload_ids(tr) == {1: set(range(10))}
    _, none = run(frames, DEFAULT.with_(gate_iou_rescue=0.0))
    assert none == ()
    # near the camera overlapping boxes are no reason: a car 15 m ahead and one 7 m behind it
    near = [[TrackObservation(T_world_from_vehicle=T_from_xyz_yaw([15.0, 0.0, 0.0], 0.0), payload="A", box_xyxy=box,
                              camera_xyz=np.zeros(3))] for _ in range(5)]
    near += [[TrackObservation(T_world_from_vehicle=T_from_xyz_yaw([22.0, 0.0, 0.0], 0.0), payload="B",
                               box_xyxy=box + 2.0, camera_xyz=np.zeros(3))] for _ in range(5)]
    tr, tracks = run(near)
    assert payload_ids(tr) == {1: {"A"}, 2: {"B"}}
    # a rescued pair is feasible but dearer than any pair inside the gate; boxes apart stay infeasible
    c = association_cost(np.array([[0.0, 0.0]]), np.array([2.5]), np.array([[10.0, 0.0], [10.0, 0.0]]),
                         [box], [box + 1.0, box + 40.0], DEFAULT)
    assert 1.0 < c[0, 0] < 2.0 and c[0, 1] == INFEASIBLE
