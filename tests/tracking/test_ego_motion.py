"""Visual odometry on rendered clips with known camera poses."""

from __future__ import annotations

import glob

import cv2
import numpy as np
import pytest

from core.geometry import invert_T
from core.road import camera_pose
from tracking.ego_motion import EgoMotion


def run_clip(tmp_path, ego_motion: bool, frames: int):
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip

    rig = camera_rig("kitti")
    make_clip(tmp_path, VideoConfig(rig, seed=5, frames=frames, fps=5.0, ego_motion=ego_motion), workers=1)
    P = np.loadtxt(tmp_path / "poses.txt").reshape(-1, 3, 4)
    gt = np.tile(np.eye(4), (len(P), 1, 1))
    gt[:, :3] = P
    ego = EgoMotion(rig.intrinsics, rig.height_m)
    est = []
    for k, f in enumerate(sorted(glob.glob(str(tmp_path / "image_2" / "*.png")))):
        img = cv2.cvtColor(cv2.imread(f), cv2.COLOR_BGR2RGB)
        inst = cv2.imread(f.replace("image_2", "instance"), cv2.IMREAD_UNCHANGED)
        est.append(ego.update(img, inst > 0, time_s=k / 5.0))
    return gt, np.stack(est)


@pytest.mark.slow
def test_moving_camera_trajectory(tmp_path):
    gt, est = run_clip(tmp_path, True, 12)
    gt_rel = invert_T(gt[0]) @ gt[-1]
    est_rel = invert_T(est[0]) @ est[-1]
    travelled = np.linalg.norm(gt_rel[:3, 3])
    assert travelled > 5.0
    assert np.linalg.norm(est_rel[:3, 3] - gt_rel[:3, 3]) < 0.1 * travelled
    # The first pose is the static-camera world frame (ground below the camera, Z up).
    np.testing.assert_allclose(est[0], camera_pose(1.65))
    # `permo eval ego` reports the same drift on the same clip.
    from benchmarks.tracking.eval_ego import EvalEgoJob, run

    rep = run(EvalEgoJob(clip=str(tmp_path)))
    assert rep["frames"] == 12 and rep["final_error_pct"] < 10.0
    assert rep["final_error_m"] == pytest.approx(np.linalg.norm(est_rel[:3, 3] - gt_rel[:3, 3]), rel=1e-6)


@pytest.mark.slow
def test_static_camera_stays_put(tmp_path):
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip

    rig = camera_rig("kitti")
    make_clip(tmp_path, VideoConfig(rig, seed=5, frames=1, fps=5.0, ego_motion=False), workers=1)
    img = cv2.cvtColor(cv2.imread(str(tmp_path / "image_2" / "000000.png")), cv2.COLOR_BGR2RGB)
    inst = cv2.imread(str(tmp_path / "instance" / "000000.png"), cv2.IMREAD_UNCHANGED)
    ego = EgoMotion(rig.intrinsics, rig.height_m)
    rng = np.random.default_rng(0)
    # The same view with fresh sensor noise every frame: the camera must not drift.
    poses = [ego.update(np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8), inst > 0)
             for _ in range(6)]
    drift = np.linalg.norm(np.stack(poses)[:, :3, 3] - poses[0][:3, 3], axis=1)
    assert drift.max() < 0.05


def test_vehicle_box_mask_grows_boxes_and_clips_to_the_image():
    from tracking.ego_motion import vehicle_box_mask

    m = vehicle_box_mask((100, 200), [np.array([50.0, 40.0, 70.0, 60.0]), np.array([-30.0, 90.0, 10.0, 130.0])],
                         dilate=0.25, pad_px=0.0)
    assert m.shape == (100, 200) and m.dtype == bool
    assert m[35, 45] and m[65, 75] and not m[30, 50] and not m[50, 80]  # 20 px box grown by 5 px a side
    assert m[99, 0] and not m[80, 30]
    assert not vehicle_box_mask((10, 10), []).any()


def _with_bonnet(img: np.ndarray, rows: int, rng_seed: int = 1) -> np.ndarray:
    """``img`` with the same textured band over its bottom ``rows`` in every frame (a dashcam's bonnet
    with reflections: many corners that never move)."""
    rng = np.random.default_rng(rng_seed)
    band = (rng.random((rows // 4 + 1, img.shape[1] // 4 + 1)) * 200 + 30).astype(np.uint8)
    band = cv2.resize(band, (img.shape[1], rows), interpolation=cv2.INTER_NEAREST)
    out = img.copy()
    out[-rows:] = band[:, :, None]
    return out


@pytest.mark.slow
def test_a_static_bonnet_does_not_park_a_driving_camera(tmp_path):
    """A driving camera whose bottom 12 % is a bonnet: its corners stand still, and the road above flows.
    Without the band check the median road corner does not move, so the camera stood still
    (``static_band=False``: under 10 % of the distance driven)."""
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip
    from tracking.config import EgoMotionConfig

    rig = camera_rig("kitti")
    make_clip(tmp_path, VideoConfig(rig, seed=5, frames=8, fps=5.0, ego_motion=True), workers=1)
    P = np.loadtxt(tmp_path / "poses.txt").reshape(-1, 3, 4)
    rows = int(0.12 * rig.intrinsics.height)
    files = sorted(glob.glob(str(tmp_path / "image_2" / "*.png")))
    imgs = [_with_bonnet(cv2.cvtColor(cv2.imread(f), cv2.COLOR_BGR2RGB), rows) for f in files]
    masks = [cv2.imread(f.replace("image_2", "instance"), cv2.IMREAD_UNCHANGED) > 0 for f in files]
    travelled = float(np.linalg.norm(P[-1][:3, 3] - P[0][:3, 3]))
    assert travelled > 5.0

    def driven(cfg):
        ego = EgoMotion(rig.intrinsics, rig.height_m, cfg=cfg)
        est = [ego.update(im, m) for im, m in zip(imgs, masks)]
        return float(np.linalg.norm(est[-1][:3, 3] - est[0][:3, 3])), ego

    d_on, ego = driven(EgoMotionConfig())
    assert abs(d_on - travelled) < 0.15 * travelled
    assert ego.band_row is not None and abs(ego.band_row - (rig.intrinsics.height - rows)) < 6
    d_off, _ = driven(EgoMotionConfig(static_band=False))
    assert d_off < 0.5 * travelled


@pytest.mark.slow
def test_a_parked_camera_with_a_bonnet_stays_put(tmp_path):
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip

    rig = camera_rig("kitti")
    make_clip(tmp_path, VideoConfig(rig, seed=5, frames=1, fps=5.0, ego_motion=False), workers=1)
    img = cv2.cvtColor(cv2.imread(str(tmp_path / "image_2" / "000000.png")), cv2.COLOR_BGR2RGB)
    inst = cv2.imread(str(tmp_path / "instance" / "000000.png"), cv2.IMREAD_UNCHANGED)
    img = _with_bonnet(img, int(0.12 * rig.intrinsics.height))
    ego = EgoMotion(rig.intrinsics, rig.height_m)
    rng = np.random.default_rng(0)
    poses = [ego.update(np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8), inst > 0)
             for _ in range(6)]
    drift = np.linalg.norm(np.stack(poses)[:, :3, 3] - poses[0][:3, 3], axis=1)
    assert drift.max() < 0.05 and ego.band_row is None


@pytest.mark.slow
def test_a_parked_camera_stays_put_among_undetected_moving_cars(tmp_path):
    """No vehicle mask at all (every car missed by the detector): the cars fill the road band with
    flowing corners, the background stands still. Measured on this clip: 0.00 m over 8 frames; by the
    road corners alone (``still_median_px=0``) and accepting backward motion 2.9 m."""
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip
    from tracking.config import EgoMotionConfig

    rig = camera_rig("kitti")
    make_clip(tmp_path, VideoConfig(rig, seed=1, frames=8, fps=10.0, ego_motion=False), workers=1)
    imgs = [cv2.cvtColor(cv2.imread(f), cv2.COLOR_BGR2RGB) for f in sorted(glob.glob(str(tmp_path / "image_2" / "*.png")))]

    def drift(cfg):
        ego = EgoMotion(rig.intrinsics, rig.height_m, cfg=cfg)
        poses = np.stack([ego.update(im, None) for im in imgs])
        return float(np.linalg.norm(poses[:, :3, 3] - poses[0][:3, 3], axis=1).max())

    assert drift(EgoMotionConfig()) < 0.1
    # Each of two checks alone holds it: the background's median flow, and (these cars drive towards
    # the camera) the direction of travel, backwards, which no forward-driving camera takes.
    assert drift(EgoMotionConfig(still_median_px=0.0)) < 0.1
    assert drift(EgoMotionConfig(still_median_px=0.0, reverse=True)) > 0.5


@pytest.mark.external
@pytest.mark.slow
def test_the_dashcam_drives_from_its_first_frame(testdata):
    """The real dashcam clip (about 30 m/s at 25 fps, its bonnet across the bottom 7 % of the view):
    the camera moves forward from the second frame pair on, about 1.1-1.3 m a frame. Before the static
    band and the 3/4 quantile it stood still for 15 frames. The two cars ahead are masked as the
    capture masks them (their detector boxes in these frames, grown)."""
    from core.camera import load_intrinsics_file
    from core.frames import FrameReader
    from scenes.capture import iter_frames
    from tracking.ego_motion import vehicle_box_mask

    d = testdata / "dashcam_udacity"
    cam = load_intrinsics_file(d / "camera_intrinsics.json")
    reader = FrameReader(d / "test_video.mp4", max_frames=11)
    frames = list(iter_frames(reader, cam))
    # the capture's estimate on this clip: 1.16 m, pitched 1.57 degrees up (lane vanishing point)
    ego = EgoMotion(frames[0].camera, 1.16, np.radians(-1.57))
    cars = vehicle_box_mask((720, 1280), [np.array([800.0, 405, 955, 500]), np.array([1000.0, 390, 1240, 505])])
    poses = np.stack([ego.update(np.asarray(f.image), cars, time_s=f.time_s) for f in frames])
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    # measured: 0 (no scale yet in the first pair), 1.25, 1.30, 0.83, 0.37, then 1.13-1.20 m
    assert (steps > 0.5).sum() >= 8 and 0.9 < float(np.median(steps)) < 1.5, steps
    assert ego.band_row is not None and 640 < ego.band_row < 700  # the bonnet's top edge, about 665


@pytest.mark.slow
def test_bundle_adjustment_drifts_less_than_the_odometry(tmp_path):
    """``EgoMotionConfig.bundle``: the sliding-window bundle over the same frames stays closer to the
    true camera path than the frame-to-frame odometry (20 frames, about 20 m driven; the RMS over the
    path, as ``permo eval ego`` reports it, not one frame's error)."""
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip
    from tracking.config import EgoMotionConfig

    rig = camera_rig("kitti")
    make_clip(tmp_path, VideoConfig(rig, seed=3, frames=20, fps=5.0, ego_motion=True), workers=1)
    P = np.loadtxt(tmp_path / "poses.txt").reshape(-1, 3, 4)
    files = sorted(glob.glob(str(tmp_path / "image_2" / "*.png")))
    imgs = [cv2.cvtColor(cv2.imread(f), cv2.COLOR_BGR2RGB) for f in files]
    masks = [cv2.imread(f.replace("image_2", "instance"), cv2.IMREAD_UNCHANGED) > 0 for f in files]
    G = [np.vstack([p, [0, 0, 0, 1]]) for p in P]
    truth = np.stack([(invert_T(G[0]) @ T)[:3, 3] for T in G])
    travelled = float(np.linalg.norm(truth[-1]))

    def errors(bundle: bool) -> np.ndarray:
        ego = EgoMotion(rig.intrinsics, rig.height_m, cfg=EgoMotionConfig(bundle=bundle))
        est = [ego.update(im, m) for im, m in zip(imgs, masks)]
        return np.linalg.norm(np.stack([(invert_T(est[0]) @ T)[:3, 3] for T in est]) - truth, axis=1)

    e_bundle, e_odometry = errors(True), errors(False)
    assert travelled > 15.0
    assert e_bundle[-1] < 0.03 * travelled
    assert np.sqrt(np.mean(e_bundle ** 2)) < np.sqrt(np.mean(e_odometry ** 2))


def scripted(motions, dt: float = 0.1, **cfg):
    """Camera centres of an odometry whose frame-pair estimates are ``motions`` (T_cur_from_prev each):
    what the speed and turn bounds let through."""
    from core.types import CameraIntrinsics
    from tracking.config import EgoMotionConfig

    cam = CameraIntrinsics(fx=500.0, fy=500.0, cx=160.0, cy=60.0, width=320, height=120)
    ego = EgoMotion(cam, 1.65, cfg=EgoMotionConfig(**cfg))
    queue = list(motions)
    ego._relative = lambda *a, **k: queue.pop(0)
    img = np.zeros((120, 320, 3), np.uint8)
    return np.stack([ego.update(img, time_s=k * dt)[:3, 3] for k in range(len(motions) + 1)])


def forward(step_m: float, yaw_deg: float = 0.0) -> np.ndarray:
    """T_cur_from_prev of a camera driving ``step_m`` along its optical axis while turning ``yaw_deg``
    about its down axis."""
    from core.geometry import make_T

    R = cv2.Rodrigues(np.array([0.0, np.radians(yaw_deg), 0.0]))[0]
    return make_T(R, np.array([0.0, 0.0, -step_m]))


def test_a_frame_pair_four_times_too_long_is_held_to_the_acceleration_bound():
    # 5 m/s (0.5 m per frame at 10 Hz), then one pair measured at 2 m: at most 12 m/s^2 * 0.1 s faster.
    c = scripted([forward(0.5)] * 4 + [forward(2.0)] + [forward(0.5)] * 3)
    steps = np.linalg.norm(np.diff(c, axis=0), axis=1)
    np.testing.assert_allclose(steps[:4], 0.5, atol=1e-9)
    assert steps[4] == pytest.approx(0.5 + 12.0 * 0.1 * 0.1)
    # Without frame times nothing is bounded.
    from core.types import CameraIntrinsics

    ego = EgoMotion(CameraIntrinsics(fx=500.0, fy=500.0, cx=160.0, cy=60.0, width=320, height=120), 1.65)
    queue = [forward(0.5), forward(2.0)]
    ego._relative = lambda *a, **k: queue.pop(0)
    img = np.zeros((120, 320, 3), np.uint8)
    p = [ego.update(img)[:3, 3] for _ in range(3)]
    assert np.linalg.norm(p[2] - p[1]) == pytest.approx(2.0)


def test_a_turn_no_car_can_make_keeps_the_previous_motion():
    # 19 degrees in 0.1 s at 5 m/s is 3.3 rad/s; the bound at 5 m/s is 1 rad/s (5 m turning radius).
    from tracking.config import EgoMotionConfig

    assert EgoMotionConfig().bounds.max_yaw_rate(np.array([5.0]))[0] == pytest.approx(1.0)
    c = scripted([forward(0.5, 1.0)] * 3 + [forward(0.5, 19.0)] + [forward(0.5, 1.0)])
    d = np.diff(c, axis=0)
    heading = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    turns = np.abs(np.diff(heading))
    assert turns.max() < 1.5  # every step turned by the 1 degree of its neighbours, none by 19


def test_a_stopping_car_does_not_drive_backwards():
    # Slowing to a few centimetres per frame, the pair's direction comes out backwards: standing still,
    # then (the bound) slowing at most 1.2 m/s per frame from the last speed.
    c = scripted([forward(0.1)] * 3 + [forward(-0.5)] * 3, max_heading_dev_deg=180.0)
    d = np.diff(c, axis=0)
    along = d @ (d[0] / np.linalg.norm(d[0]))
    assert np.all(along >= -1e-9)
    np.testing.assert_allclose(along[3:], 0.0, atol=1e-9)  # 1 m/s brakes to a stop within a frame pair
    assert scripted([forward(0.1)] * 3 + [forward(-0.5)], reverse=True)[-1] @ d[0] < c[3] @ d[0]
