"""Traffic clips: kinematically plausible trajectories, tracking GT consistent with frame labels."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from synth.dataset import camera_rig
from synth.video import A_MAX, A_MIN, MAX_STEER, VideoConfig, make_clip
from tests.synth.standin import StandinModel

FRAMES, FPS = 8, 10.0


@pytest.fixture(scope="module")
def clip(tmp_path_factory, small_camera):
    d = tmp_path_factory.mktemp("clip")
    make_clip(d, VideoConfig(camera_rig(small_camera), 5, FRAMES, FPS, True), model_factory=StandinModel)
    return d


def test_outputs(clip):
    for f in ("video.mp4", "poses.txt", "trajectories.json", "tracking/label_02/0000.txt", "tracking/calib/0000.txt"):
        assert (clip / f).is_file(), f
    cap = cv2.VideoCapture(str(clip / "video.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == FRAMES
    poses = np.loadtxt(clip / "poses.txt").reshape(-1, 3, 4)
    assert len(poses) == FRAMES and poses[-1, 0, 3] > poses[0, 0, 3]  # the ego camera moved forward


def test_trajectories_kinematically_plausible(clip):
    traj = json.loads((clip / "trajectories.json").read_text())
    dt = 1.0 / FPS
    for tr in traj["tracks"]:
        s = np.array(tr["states_xyyawv"])
        x, y, yaw, v = s.T
        if tr["parked"]:
            assert np.ptp(x) == 0 and np.ptp(y) == 0
            continue
        acc = np.diff(v) / dt
        assert np.all(acc >= A_MIN - 1e-6) and np.all(acc <= A_MAX + 1e-6)
        step = np.hypot(np.diff(x), np.diff(y))
        assert np.all(step <= np.maximum(v[:-1], v[1:]) * dt + 1e-6)
        dyaw = np.abs((np.diff(yaw) + np.pi) % (2 * np.pi) - np.pi)
        # curvature bound of the bicycle model: |yaw'| <= v tan(max steer) / wheelbase (wheelbase >= 2 m)
        assert np.all(dyaw <= np.maximum(v[:-1], v[1:]) * np.tan(MAX_STEER) / 2.0 * dt + 1e-6)


def test_tracking_gt_matches_frame_labels(clip):
    lines = (clip / "tracking" / "label_02" / "0000.txt").read_text().splitlines()
    rows = [ln.split() for ln in lines]
    for f in range(FRAMES):
        lab = json.loads((clip / "labels" / f"{f:06d}.json").read_text())
        mine = [r for r in rows if int(r[0]) == f]
        assert [int(r[1]) for r in mine] == lab["track_ids"]
        for r, v in zip(mine, lab["vehicles"]):
            assert r[2] == v["kitti_type"]
            assert np.allclose([float(c) for c in r[6:10]], v["kitti"]["bbox"], atol=0.006)
            assert np.allclose([float(c) for c in r[13:16]], v["kitti"]["location"], atol=1e-5)


def test_clip_deterministic_and_resumable(clip, tmp_path, small_camera):
    """One worker, after an interruption (two frames lost), gives the same label files as two workers."""
    import shutil

    d = tmp_path / "again"
    shutil.copytree(clip, d)
    for f in (2, 5):
        (d / "labels" / f"{f:06d}.json").unlink()
    (d / "video.mp4").unlink()
    st = make_clip(d, VideoConfig(camera_rig(small_camera), 5, FRAMES, FPS, True), model_factory=StandinModel,
                   workers=1)
    assert st["rendered"] == 2
    for sub in ("labels", "instance", "part", "dense", "label_2", "tracking/label_02"):
        for p in sorted((clip / sub).iterdir()):
            assert (d / sub / p.name).read_bytes() == p.read_bytes(), p
    assert (d / "poses.txt").read_bytes() == (clip / "poses.txt").read_bytes()


def test_static_camera_keeps_blur_gain_and_vignetting(tmp_path, small_camera):
    """A parked camera has one focus, exposure and vignetting for the whole clip (no flicker for
    visual odometry); only the sensor noise is drawn per frame."""
    d = tmp_path / "static"
    make_clip(d, VideoConfig(camera_rig(small_camera), 11, 4, FPS, False), model_factory=StandinModel,
              write_mp4=False, workers=1)
    sens = [json.loads((d / "labels" / f"{f:06d}.json").read_text())["sensor"] for f in range(4)]
    for key in ("blur", "exposure_gain", "vignetting"):
        assert all(s[key] == sens[0][key] for s in sens), key
    assert sens[0]["blur"]["kind"] == "gaussian"
    assert len({s["read_noise"] for s in sens}) > 1


def test_motion_blur_follows_camera_rotation(small_camera):
    from synth.video import ClipWorld

    w = ClipWorld(StandinModel(), VideoConfig(camera_rig(small_camera), 11, 6, FPS, True))
    cam = w.cfg.rig.intrinsics
    w.ego_states = w.ego_states.copy()
    w.ego_states[:, :2] = 0.0  # standing still ...
    assert np.allclose(w.image_motion_px(2), 0) and w.sensor_setup(2).blur["kind"] == "gaussian"
    w.ego_states[:, 2] = np.arange(6) * 0.05  # ... then panning left at 0.5 rad/s
    dx, dy = w.image_motion_px(2)
    # rotation flow is fx * dyaw on the axis and up to (1 + x^2) times that towards the image sides
    assert cam.fx * 0.05 <= dx <= 1.5 * cam.fx * 0.05 and abs(dy) < 0.2 * dx
    w.shutter_s = 0.03
    b = w.sensor_setup(2).blur
    expect = dx * 0.03 * FPS
    assert b["kind"] == "motion" and abs(b["length_px"] - expect) <= 1.5 and abs(np.cos(b["angle_rad"])) > 0.95


@pytest.mark.parametrize("seed,ego_motion", [(0, False), (0, True), (2, False), (4, False), (5, True)])
def test_no_two_vehicles_overlap(seed, ego_motion):
    """The generated traffic gives way: no two footprints (nor a footprint and the ego car, parked or
    driving) overlap in any frame, so the ground truth is something a capture may export."""
    import cv2

    from synth import layout as lay
    from synth.sample import ShapeSource, sample_rng
    from synth.video import simulate

    _, _, agents, states, ego_states, _ = simulate(sample_rng(seed, 10**9), ShapeSource(StandinModel()), 60, FPS,
                                                   ego_motion)
    moved = sum(float(np.hypot(*np.diff(states[:, k, :2], axis=0).T).sum()) for k in range(len(agents)))
    assert moved > 50.0  # the traffic still drives
    worst = 0.0
    for f in range(len(states)):
        polys = [lay.Placement(*states[f, k, :3], float(a.spec.dims[0]), float(a.spec.dims[1]), "agent").corners()
                 for k, a in enumerate(agents)]
        ego = ego_states[f]
        back = lay.EGO_CENTRE_BEHIND_CAMERA_M
        polys.append(lay.Placement(ego[0] - back * np.cos(ego[2]), ego[1] - back * np.sin(ego[2]), ego[2], 4.6, 1.9,
                                   "ego").corners())
        for i in range(len(polys)):
            for j in range(i + 1, len(polys)):
                worst = max(worst, cv2.intersectConvexConvex(polys[i].astype(np.float32), polys[j].astype(np.float32))[0])
    assert worst < 1e-3, f"vehicles overlap by {worst:.2f} m^2"
