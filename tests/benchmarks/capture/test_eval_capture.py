"""``permo eval capture``: scoring a captured scene against a synthetic clip's ground truth.

The scoring tests build scenes from the clip's own ground truth (so the right answer is known) and
then break them in one way at a time; the slow test runs the real capture on the clip.
"""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from benchmarks.capture.eval_capture import load_clip_truth, score_capture
from benchmarks.tracking.scenario import box_mesh
from core.geometry import invert_T, make_T, rot_z
from core.types import Track, TrafficScene
from tests.cli_probe import BIN


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip

    out = tmp_path_factory.mktemp("clip")
    make_clip(out, VideoConfig(camera_rig("kitti"), seed=4, frames=8, fps=10.0, ego_motion=True), workers=1)
    return out


@pytest.fixture(scope="module")
def truth(clip):
    return load_clip_truth(clip)


def scene_from_truth(truth, B, drift=None, shift=(0.0, 0.0, 0.0), swap_after=None, swap_ids=None) -> TrafficScene:
    """A scene whose tracks are the true vehicles, expressed in the world ``B @ gt_world`` (any rigid
    frame: a capture's world is not the simulator's). ``drift(f)`` (3,) moves the camera and every
    vehicle of frame f alike (what a wrong ego-motion does); ``shift`` moves every vehicle (a wrong
    fit); ``swap_after`` swaps the IDs of two tracks (``swap_ids``, default the first two) from that
    frame on (an ID switch)."""
    frames = sorted(truth.vehicles)
    off = {f: np.zeros(3) if drift is None else np.asarray(drift(f), float) for f in frames}
    per: dict[int, list] = {}
    for f in frames:
        for v in truth.vehicles[f]:
            per.setdefault(v.row.track_id, []).append((f, v.world_xyz + off[f] + shift))
    ids = sorted(per)
    if swap_after is not None:
        a, b = swap_ids or (ids[0], ids[1])
        pa = {f: p for f, p in per[a]}
        pb = {f: p for f, p in per[b]}
        per[a] = [(f, pa[f] if f < swap_after else pb[f]) for f in sorted(pa) if f < swap_after or f in pb]
        per[b] = [(f, pb[f] if f < swap_after else pa[f]) for f in sorted(pb) if f < swap_after or f in pa]
    tracks = []
    for tid in ids:
        fr = np.array([f for f, _ in per[tid]])
        xyz = np.array([B[:3, :3] @ p + B[:3, 3] for _, p in per[tid]])
        q = np.tile([0.0, 0.0, 0.0, 1.0], (len(fr), 1))
        tracks.append(Track(track_id=tid + 1, frame_indices=fr, times_s=fr / 10.0, translations=xyz,
                            quaternions_xyzw=q, observed=np.ones(len(fr), bool), vehicle_type="suv",
                            shape_coeffs=np.zeros(0), dimensions_lwh=np.array([4.4, 1.8, 1.5]),
                            mesh=box_mesh(None), texture=None, confidence=1.0))
    poses = []
    for f in frames:
        T = truth.T_world_from_cam[f].copy()
        T[:3, 3] += off[f]
        poses.append(B @ T)
    return TrafficScene(fps=10.0, frame_indices=np.array(frames), camera=truth.camera,
                        T_world_from_cam=np.stack(poses), tracks=tracks)


# A capture's world: ground below its first camera centre, X forward (any rigid transform will do).
B_CAPTURE = make_T(rot_z(0.7), [-3.0, 12.0, -1.65])


def test_clip_truth_has_evaluated_and_ignored_vehicles(truth):
    care = [v for vs in truth.vehicles.values() for v in vs if v.care]
    ignored = [v for vs in truth.vehicles.values() for v in vs if not v.care]
    assert care and ignored  # the clip has vehicles farther than 30 m, which are ignore regions
    assert all(np.hypot(v.row.location[0], v.row.location[2]) <= 30.0 for v in care)
    # the world positions agree with the camera-frame rows through the true camera poses
    f, vs = next(iter(truth.vehicles.items()))
    T_cw = invert_T(truth.T_world_from_cam[f])
    for v in vs:
        loc = T_cw[:3, :3] @ v.world_xyz + T_cw[:3, 3]
        np.testing.assert_allclose(loc, v.row.location, atol=1e-3)


def test_the_truth_itself_scores_perfectly_in_any_world_frame(truth):
    rep = score_capture(truth, scene_from_truth(truth, B_CAPTURE))
    assert rep["mota"] == pytest.approx(1.0) and rep["idf1"] == pytest.approx(1.0)
    assert rep["hota"] > 0.99 and rep["num_false_positives"] == 0 and rep["num_switches"] == 0
    assert rep["traj_rms_world_m"] < 1e-3 and rep["traj_rms_cam_m"] < 1e-3 and rep["camera_rms_m"] < 1e-6
    assert rep["pred_rows_ignored"] > 0  # the far vehicles were predicted too, and dropped, not counted
    assert rep["traj_count"] == rep["num_gt"]


def test_a_position_error_costs_matches_and_shows_in_the_trajectory_error(truth):
    small = score_capture(truth, scene_from_truth(truth, B_CAPTURE, shift=(0.0, 0.8, 0.0)))
    assert small["mota"] == pytest.approx(1.0)  # 0.8 m is inside the 2 m match distance
    assert small["traj_rms_world_m"] == pytest.approx(0.8, abs=1e-3)
    far = score_capture(truth, scene_from_truth(truth, B_CAPTURE, shift=(0.0, 3.0, 0.0)))
    # 3 m off is beyond the match distance; a shifted vehicle may still land within 2 m of the one in
    # the next lane, so almost every vehicle-frame, not every one, is missed.
    assert far["mota"] < 0.0 and far["num_misses"] >= 0.9 * far["num_gt"]
    assert far["traj_count"] == far["num_gt"] - far["num_misses"]


def test_an_id_switch_lowers_idf1(truth):
    # Two evaluated vehicles seen together both before a frame and from it on: their ids swap there.
    seen = {}
    for f, vs in truth.vehicles.items():
        for v in vs:
            if v.care:
                seen.setdefault(v.row.track_id, set()).add(f)
    cases = [(s, a, b) for s in sorted(truth.vehicles)[1:] for a in sorted(seen) for b in sorted(seen)
             if a < b and any(f < s for f in seen[a] & seen[b]) and any(f >= s for f in seen[a] & seen[b])]
    assert cases
    at, a, b = cases[0]
    rep = score_capture(truth, scene_from_truth(truth, B_CAPTURE, swap_after=at, swap_ids=(a, b)))
    ok = score_capture(truth, scene_from_truth(truth, B_CAPTURE))
    assert rep["num_switches"] >= 1 or rep["idf1"] < ok["idf1"]
    assert rep["idf1"] < ok["idf1"] and rep["hota"] < ok["hota"]


def test_ego_motion_drift_shows_in_the_world_error_only(truth):
    # The camera and everything it sees drift together, 0.2 m per frame sideways after frame 0:
    # each frame's camera-frame rows are right, the world trajectory is not.
    def drift(f):
        return (0.0, 0.2 * f, 0.0)

    rep = score_capture(truth, scene_from_truth(truth, B_CAPTURE, drift=drift))
    assert rep["mota"] == pytest.approx(1.0) and rep["traj_rms_cam_m"] < 1e-3
    frames = sorted(truth.vehicles)
    want_cam = np.sqrt(np.mean([(0.2 * f) ** 2 for f in frames]))
    assert rep["camera_rms_m"] == pytest.approx(want_cam, rel=1e-3)
    assert rep["camera_final_m"] == pytest.approx(0.2 * frames[-1], rel=1e-3)
    assert 0.1 < rep["traj_rms_world_m"] <= 0.2 * frames[-1] + 1e-6


def test_eval_capture_bad_input_is_one_line_and_status_2(tmp_path):
    r = subprocess.run([str(BIN / "permo"), "eval", "capture", "--clip", str(tmp_path)], check=False,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "not a `permo synth video` clip" in r.stderr and len(r.stderr.splitlines()) == 1
    r = subprocess.run([str(BIN / "permo"), "eval", "capture"], check=False, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "--clip" in r.stderr


@pytest.mark.slow
def test_eval_capture_runs_the_whole_capture(clip, tmp_path):
    """gt boxes on the 8-frame moving-camera clip, the whole pipeline. Measured: MOTA 0.47, IDF1 0.78
    at 30f58c9 and MOTA 0.73, IDF1 0.88 at e35daf4 (fitting work in progress between them). With the
    fitting of 8016899 and the KITTI size prior of permo-capture, the world RMS rose to 1.30 m (dense_v3)
    and 1.56 m (dense_v4): that prior pulls the CAD library's wider vehicles (up to 2.2 m) to real cars'
    widths, so the fits came 1.5-2 m too close at 17 m while the initial positions were within 0.5 m.
    Without it (the evaluation's default now, as `permo eval fit` on synthetic data): dense_v4 MOTA
    0.73, IDF1 0.88, world RMS 0.37 m, camera-frame fits 0.30 m, fit recall 0.93, camera drift RMS 0.15 m
    (dense_v3: 0.20 m world). The bounds stay far above a broken capture: one 3 m off scores MOTA below
    0 (tests above), and the KITTI prior's 1.56 m fails the trajectory bound."""
    out = tmp_path / "r.json"
    r = subprocess.run([str(BIN / "permo"), "eval", "capture", "--clip", str(clip), "--detector", "gt",
                        "--camera-motion", "estimate", "--json", "--out", str(out), "-q"],
                       check=False, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    rep = json.loads(r.stdout)
    assert rep == json.loads(out.read_text())
    assert rep["frames"] == 8 and rep["num_gt"] > 0
    assert rep["mota"] >= 0.6 and rep["idf1"] >= 0.75, rep
    assert rep["size_prior"] == "none"
    assert rep["traj_rms_world_m"] is not None and rep["traj_rms_world_m"] < 0.8, rep
    assert rep["fit_rms_cam_m"] < 0.8 and rep["fit_recall"] >= 0.8 and rep["camera_rms_m"] < 0.5, rep
    plaus = rep["label_free"]["plausibility"]
    assert plaus["within_bounds_after"] == 1.0 and plaus["overlaps_left"] == 0, plaus
    assert rep["label_free"]["tracks_per_vehicle"] is not None


def test_the_label_free_figures_are_printed_beside_the_supervised_ones():
    from benchmarks.capture.eval_capture import format_label_free

    q = {"plausibility": {"within_bounds_before": 0.5, "within_bounds_after": 1.0, "split": 2, "dropped": 1,
                          "static_spread_median_m": 0.123, "static_tracks": 3},
         "tracks_per_vehicle": 1.25, "reprojection_iou": 0.612, "coverage": 0.9}
    line = format_label_free(q)
    for text in ("within the motion bounds 0.50 as tracked, 1.00 exported (2 split, 1 dropped)",
                 "median world spread 0.12 m (3 static)", "1.25 tracks per vehicle seen", "re-projection IoU 0.612"):
        assert text in line, line
    assert "n/a tracks per vehicle" in format_label_free({"coverage": None})


def _row(frame, tid, x, z):
    from perceive.formats.kitti_tracking import KittiTrackingRow

    return KittiTrackingRow(frame=frame, track_id=tid, type="Car", truncated=0.0, occluded=0, alpha=0.0,
                            bbox_xyxy=np.array([0.0, 0.0, 50.0, 50.0]), dims_hwl=np.array([1.5, 1.8, 4.4]),
                            location=np.array([x, 1.65, z]), rotation_y=0.0)


def test_a_prediction_at_an_ignored_vehicle_is_dropped_even_when_a_far_pairing_costs_less(truth):
    """An ignored vehicle (0) 1.84 m from prediction A, an evaluated one (1) 2.77 m from A and 5.49 m
    from prediction B (3.66 m from 0). The plain minimum-cost assignment pairs A with 1 and B with 0
    (6.43 m in all against 7.33 m), both beyond the 2 m match, so A was kept and counted as a false
    positive; gated, A goes to the ignored vehicle and is dropped."""
    import dataclasses

    from benchmarks.capture.eval_capture import GtVehicle, split_predictions

    ignored = GtVehicle(_row(0, 0, 1.6, 13.2), np.zeros(3), care=False)
    care = GtVehicle(_row(0, 1, 2.7, 15.6), np.zeros(3), care=True)
    t = dataclasses.replace(truth, vehicles={0: [ignored, care]})
    a, b = _row(0, 7, 0.2, 14.4), _row(0, 8, 3.7, 10.2)
    gt_rows, kept, dropped = split_predictions(t, [a, b], threshold_m=2.0, max_range_m=30.0)
    assert [r.track_id for r in gt_rows] == [1]
    assert dropped == 1 and [r.track_id for r in kept] == [8]


def test_gated_matches_prefers_more_matches_within_the_gate():
    from scenes.scene_math import gated_matches

    d = np.array([[1.84, 3.66], [2.77, 5.49]])
    assert gated_matches(d, d <= 2.0) == [(0, 0)]
    d = np.array([[1.9, 0.1], [1.9, 2.5]])  # the lowest total (0.1 + 1.9) keeps both pairs inside
    assert sorted(gated_matches(d, d <= 2.0)) == [(0, 1), (1, 0)]
    d = np.array([[0.1, 1.9], [1.9, 9.0], [9.0, 9.0]])  # two inside beat the single 0.1
    assert sorted(gated_matches(d, d <= 2.0)) == [(0, 1), (1, 0)]
    assert gated_matches(np.zeros((0, 3)), np.zeros((0, 3), bool)) == []
    assert gated_matches(d, d < 0) == []


def test_the_camera_height_is_scored_against_the_rig_and_printed(truth):
    from benchmarks.capture.eval_capture import format_camera_height, score_camera_height

    c = score_camera_height(truth, {"height_m": truth.height_m * 1.1, "pitch_rad": np.radians(0.5),
                                    "height_source": "estimated", "pitch_source": "estimated",
                                    "estimate": {"height_std_m": 0.04}})
    assert c["error_pct"] == pytest.approx(10.0) and c["error_m"] == pytest.approx(0.1 * truth.height_m)
    assert c["pitch_deg"] == pytest.approx(0.5) and c["source"] == "estimated"
    line = format_camera_height(c)
    assert "error +10.0 %" in line and "+- 0.040 m" in line and "(estimated; truth 1.650 m" in line, line
    given = score_camera_height(truth, {"height_m": truth.height_m, "pitch_rad": 0.0, "height_source": "given"})
    assert given["error_m"] == 0.0 and given["std_m"] is None
    assert "+- n/a" in format_camera_height(given)


def test_eval_capture_camera_height_takes_truth_or_estimate(tmp_path):
    r = subprocess.run([str(BIN / "permo"), "eval", "capture", "--clip", str(tmp_path), "--camera-height", "guess"],
                       check=False, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--camera-height" in r.stderr
