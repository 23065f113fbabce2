"""MOTA / IDF1 (motmetrics) and HOTA on hand-worked cases, the KITTI tracking IO, and the scripted
200-frame scenario with realistic noise."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.tracking.metrics import ALPHAS, evaluate, hota
from benchmarks.tracking.scenario import CAMERA, box_mesh, camera_pose, measure_scenario
from core.errors import InputError
from core.types import Track
from perceive.formats.kitti_tracking import (
    KittiTrackingRow,
    pose_row,
    read_kitti_tracking,
    read_poses,
    tracks_to_rows,
    write_kitti_tracking,
    write_poses,
)
from tracking.types import T_from_xyz_yaw


def row(frame, tid, x, z, box=None, typ="Car"):
    return KittiTrackingRow(frame=frame, track_id=tid, type=typ, truncated=0.0, occluded=0, alpha=0.0,
                            bbox_xyxy=np.array(box if box is not None else [-1, -1, -1, -1], dtype=float),
                            dims_hwl=np.array([1.5, 1.8, 4.4]), location=np.array([x, 1.6, z]), rotation_y=0.0)


def one(v):
    return np.array([v], dtype=int)


# ---------------------------------------------------------------------------------------------- HOTA


def test_hota_perfect_is_one():
    r = hota([one(1)] * 3, [one(7)] * 3, [np.ones((1, 1))] * 3)
    assert r.hota == pytest.approx(1.0) and r.deta == pytest.approx(1.0) and r.assa == pytest.approx(1.0)


def test_hota_hand_worked_id_switch():
    # GT A in 4 frames; prediction 1 in frames 0-1, prediction 2 in frames 2-3, exact positions.
    # Every alpha: TP = 4, FN = FP = 0 -> DetA = 1. Ass-IoU(A, 1) = 2 / (4 + 2 - 2) = 0.5, same for
    # (A, 2): AssA = (2 * 0.5 + 2 * 0.5) / 4 = 0.5. HOTA = sqrt(1 * 0.5).
    r = hota([one(1)] * 4, [one(1), one(1), one(2), one(2)], [np.ones((1, 1))] * 4)
    assert r.deta == pytest.approx(1.0)
    assert r.assa == pytest.approx(0.5)
    assert r.hota == pytest.approx(np.sqrt(0.5))


def test_hota_hand_worked_localisation():
    # One GT and one prediction over 2 frames, similarity 1.0 then 0.52.
    # alpha <= 0.50 (10 of the 19): both frames match: DetA = 1, AssA = 2 / (2 + 2 - 2) = 1 -> 1.
    # alpha >= 0.55 (9): frame 1 is a miss and a false positive: TP 1, FN 1, FP 1 -> DetA = 1/3;
    # Ass-IoU = 1 / (2 + 2 - 1) = 1/3 -> AssA = 1/3 -> HOTA_alpha = 1/3.
    # HOTA = (10 * 1 + 9 * 1/3) / 19 = 13 / 19.
    r = hota([one(1)] * 2, [one(5)] * 2, [np.ones((1, 1)), np.full((1, 1), 0.52)])
    assert len(ALPHAS) == 19
    assert r.hota == pytest.approx(13 / 19)
    assert r.deta == pytest.approx((10 + 9 / 3) / 19)
    assert r.loca == pytest.approx((10 * 0.76 + 9 * 1.0) / 19)


def test_hota_empty_frames_count_as_misses_and_false_positives():
    # frame 0: GT only (FN), frame 1: prediction only (FP), frame 2: matched.
    r = hota([one(1), one(1)[:0], one(1)], [one(2)[:0], one(2), one(2)],
             [np.zeros((1, 0)), np.zeros((0, 1)), np.ones((1, 1))])
    # DetA = 1 / 3; Ass-IoU(1, 2) = 1 / (2 + 2 - 1) = 1/3 -> HOTA = 1/3
    assert r.hota == pytest.approx(1 / 3)


def test_hota_matches_trackeval_where_installed():
    import contextlib
    import io
    with contextlib.redirect_stdout(io.StringIO()):
        pytest.importorskip("trackeval.metrics.hota")
    rng = np.random.default_rng(0)
    for _ in range(10):
        gi, pi, ss = [], [], []
        for _ in range(rng.integers(3, 12)):
            g = rng.choice(np.arange(1, 6), rng.integers(0, 4), replace=False)
            p = rng.choice(np.arange(10, 16), rng.integers(0, 4), replace=False)
            gi.append(g), pi.append(p), ss.append(rng.random((len(g), len(p))) * (rng.random((len(g), len(p))) < 0.6))
        a, b = hota(gi, pi, ss), hota(gi, pi, ss, backend="trackeval")
        assert a.hota == pytest.approx(b.hota, abs=1e-12) and a.assa == pytest.approx(b.assa, abs=1e-12)


# ------------------------------------------------------------------------------------- MOTA / IDF1


def test_perfect_prediction_scores_one():
    gt = [row(f, i, 3.0 * i, 10.0 + f) for f in range(5) for i in (1, 2)]
    pred = [row(r.frame, r.track_id + 100, r.location[0] + 0.1, r.location[2]) for r in gt]
    m = evaluate(gt, pred)
    assert m.mota == pytest.approx(1.0) and m.idf1 == pytest.approx(1.0) and m.num_switches == 0
    assert m.traj_rms_m == pytest.approx(0.1) and m.traj_count == 10
    assert m.hota == pytest.approx(np.mean(np.sqrt(np.where(ALPHAS <= 1 - 0.1 / 4 + 1e-12, 1.0, 0.0))))


def test_hand_computed_id_switch():
    # GT 1 in 4 frames, predicted as track 7 (frames 0-1) then track 8 (frames 2-3).
    # MOTA = 1 - (FN 0 + FP 0 + IDSW 1) / 4 = 0.75. IDF1: best mapping 1 <-> 7 gives IDTP 2,
    # IDFN 2, IDFP 2 -> 2 * 2 / (2 * 2 + 2 + 2) = 0.5.
    gt = [row(f, 1, 0.0, 10.0) for f in range(4)]
    pred = [row(f, 7 if f < 2 else 8, 0.0, 10.0) for f in range(4)]
    m = evaluate(gt, pred)
    assert m.num_switches == 1
    assert m.mota == pytest.approx(0.75)
    assert m.idf1 == pytest.approx(0.5)
    assert m.hota == pytest.approx(np.sqrt(0.5))


def test_distance_threshold_misses_and_false_positives():
    # 2.5 m away: beyond the 2 m threshold -> 1 miss + 1 false positive per frame: MOTA = 1 - 2 = -1
    gt = [row(f, 1, 0.0, 10.0) for f in range(3)]
    pred = [row(f, 2, 2.5, 10.0) for f in range(3)]
    m = evaluate(gt, pred)
    assert m.mota == pytest.approx(-1.0) and m.num_misses == 3 and m.num_false_positives == 3
    assert np.isnan(m.traj_rms_m)
    assert evaluate(gt, pred, threshold=3.0).mota == pytest.approx(1.0)


def test_iou_similarity_and_range_and_classes():
    gt = [row(0, 1, 0.0, 10.0, [0, 0, 10, 10]), row(0, 2, 0.0, 40.0, [20, 0, 30, 10], typ="Van"),
          row(0, 3, 5.0, 9.0, [50, 0, 60, 10], typ="DontCare")]
    pred = [row(0, 5, 0.3, 10.0, [0, 0, 10, 8]), row(0, 6, 0.0, 40.4, [20, 0, 30, 10], typ="Van")]
    m = evaluate(gt, pred, similarity="iou")
    assert m.mota == pytest.approx(1.0) and m.num_gt == 2  # DontCare ignored; IoU 0.8 >= 0.5
    assert m.traj_count == 1 and m.traj_rms_m == pytest.approx(0.3)  # the van is 40 m away
    assert evaluate(gt, pred, similarity="iou", classes=["Car"]).num_gt == 1
    with pytest.raises(ValueError, match="no 2D boxes"):
        evaluate([row(0, 1, 0.0, 10.0)], [row(0, 2, 0.0, 10.0)], similarity="iou")
    # a predicted row without a box cannot match: a miss and a false positive
    m = evaluate(gt[:1], [row(0, 5, 0.0, 10.0)] + [row(1, 5, 0.0, 10.0, [0, 0, 10, 10])], similarity="iou")
    assert m.num_misses == 1 and m.num_false_positives == 2


# -------------------------------------------------------------------------------------------- IO


def test_kitti_tracking_round_trip(tmp_path):
    rows = [row(3, 2, 1.5, 20.0, [10.5, 20.25, 100.0, 80.0]), row(1, 5, -3.0, 12.0)]
    rows.append(KittiTrackingRow(frame=1, track_id=-1, type="DontCare", truncated=-1, occluded=-1, alpha=-10,
                                 bbox_xyxy=np.array([1.0, 2.0, 3.0, 4.0]), dims_hwl=np.full(3, -1000.0),
                                 location=np.full(3, -1000.0), rotation_y=-10, score=0.5))
    p = write_kitti_tracking(tmp_path / "a.txt", rows)
    back = read_kitti_tracking(p)
    assert [(r.frame, r.track_id) for r in back] == [(1, -1), (1, 5), (3, 2)]
    for a, b in zip(sorted(rows, key=lambda r: (r.frame, r.track_id)), back):
        assert a.type == b.type and a.score == b.score and a.occluded == b.occluded
        assert np.allclose(a.bbox_xyxy, b.bbox_xyxy, atol=0.01) and np.allclose(a.location, b.location, atol=1e-4)
        assert np.allclose(a.dims_hwl, b.dims_hwl, atol=1e-4) and a.rotation_y == pytest.approx(b.rotation_y, abs=1e-6)


def test_kitti_reader_rejects_bad_lines(tmp_path):
    (tmp_path / "bad.txt").write_text("0 1 Car 0 0 0 1 2 3\n")
    with pytest.raises(InputError, match="bad.txt:1"):
        read_kitti_tracking(tmp_path / "bad.txt")
    (tmp_path / "nan.txt").write_text("0 1 Car 0 0 0 1 2 3 4 1 1 1 x 0 5 0\n")
    with pytest.raises(InputError, match="nan.txt:1: non-numeric field"):
        read_kitti_tracking(tmp_path / "nan.txt")
    (tmp_path / "inf.txt").write_text("0 1 Car 0 0 0 1 2 3 4 1 1 1 inf 0 5 0\n")
    with pytest.raises(InputError, match="non-finite"):
        read_kitti_tracking(tmp_path / "inf.txt")
    (tmp_path / "id.txt").write_text("0 a Car 0 0 0 1 2 3 4 1 1 1 1 0 5 0\n")
    with pytest.raises(InputError, match="track id must be integers"):
        read_kitti_tracking(tmp_path / "id.txt")
    with pytest.raises(InputError, match="no such file"):
        read_kitti_tracking(tmp_path / "missing.txt")


def test_poses_round_trip_and_tracks_to_rows(tmp_path):
    T = np.stack([camera_pose(t, 8.0) for t in (0.0, 0.1, 0.2)])
    assert np.allclose(read_poses(write_poses(tmp_path / "p.txt", T)), T)
    # a vehicle 20 m ahead of the camera, 2 m to its right, driving along +X at the camera's speed:
    # its heading in the camera frame is +z, so KITTI ry = atan2(-1, 0) = -pi/2
    trans = np.array([[20.0 + 0.8 * k, -2.0, 0.0] for k in range(3)])
    q = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    track = Track(track_id=4, frame_indices=np.arange(3), times_s=np.arange(3) / 10, translations=trans,
                  quaternions_xyzw=q, observed=np.ones(3, bool), vehicle_type="suv", shape_coeffs=np.zeros(2),
                  dimensions_lwh=np.array([4.4, 1.8, 1.5]), mesh=box_mesh(np.zeros(2)), texture=None, confidence=0.9)
    rows = tracks_to_rows([track], T, CAMERA)
    assert len(rows) == 3
    for k, r in enumerate(rows):
        assert np.allclose(r.location, [2.0, 1.6, 20.0])  # the camera keeps pace
        assert r.rotation_y == pytest.approx(-np.pi / 2) and r.has_box and r.type == "Car"
        assert np.allclose(r.dims_hwl, [1.5, 1.8, 4.4])
    r0 = pose_row(0, 1, np.linalg.inv(T[0]) @ T_from_xyz_yaw([20.0, -2.0, 0.0], 0.0), [4.4, 1.8, 1.5], "Car", CAMERA)
    assert np.allclose(r0.bbox_xyxy, rows[0].bbox_xyxy)


# --------------------------------------------------------------------------------- the scenario


@pytest.mark.parametrize("ego_speed", [0.0, 8.0], ids=["static", "ego-motion"])
def test_scripted_200_frame_scenario_meets_the_targets(ego_speed):
    # 10 vehicles (parked, straight, oncoming, turning, crossing), 0.3 m / 5 deg noise, 10 % missed,
    # 5 % flipped, 5 % of frames with a one-frame false positive.
    m = measure_scenario(n_frames=200, ego_speed=ego_speed, seed=0)
    assert m.num_gt_tracks == 10
    assert m.mota >= 0.95 and m.idf1 >= 0.95 and m.hota >= 0.9
    assert m.num_switches <= 1 and m.num_pred_tracks <= 11
    assert m.traj_rms_m <= 0.25 and m.traj_count > 300


def test_presets_on_harder_noise():
    from benchmarks.tracking.scenario import NoiseModel
    from tracking.config import NOISY, PRESETS, STATIC_CAMERA

    assert set(PRESETS) == {"default", "noisy", "static-camera", "kitti"}
    hard = NoiseModel(pos_std_m=0.6, yaw_std_deg=10, miss_rate=0.2, flip_rate=0.1, false_positive_rate=0.2)
    m = measure_scenario(n_frames=200, ego_speed=8.0, seed=1, noise=hard, config=NOISY)
    assert m.mota >= 0.9 and m.idf1 >= 0.9 and m.traj_rms_m <= 0.4
    s = measure_scenario(n_frames=100, ego_speed=0.0, seed=1, config=STATIC_CAMERA)
    assert s.mota >= 0.9
