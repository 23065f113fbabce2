"""permo-capture estimates the camera's height and pitch from the vehicles when they are not given."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest


@pytest.fixture(scope="module")
def pitched_clip(tmp_path_factory):
    from synth.dataset import KITTI_CAM
    from synth.sample import CameraRig
    from synth.video import VideoConfig, make_clip

    out = tmp_path_factory.mktemp("pitched")
    make_clip(out, VideoConfig(CameraRig("test", KITTI_CAM, 1.35, 3.0), seed=4, frames=10, fps=10.0,
                               ego_motion=False), workers=1)
    return out


@pytest.mark.slow
def test_capture_estimates_camera_height_and_pitch(pitched_clip, tmp_path):
    """Camera 1.35 m high, pitched 3 degrees down; gt boxes, the shipped dense network. Measured:
    1.42 +- 0.04 m and 2.93 +- 0.11 degrees with dense_v2 (1.14 m and 2.5 degrees with dense_v1),
    against 1.65 m and 0 degrees assumed before; the bounds hold for both weights."""
    from core.frames import FrameReader, resolve_intrinsics
    from perceive.config import CameraConfig, PerceiveConfig
    from perceive.detect import GtBoxes
    from scenes.capture import CaptureConfig, capture, report_json

    clip = pitched_clip
    reader = FrameReader(clip / "video.mp4", 0, 1, None)
    cam, _ = resolve_intrinsics(reader.info.width, reader.info.height, clip / "tracking" / "calib" / "0000.txt", None)
    # The vehicles' own estimate (the road's vanishing point is tested below).
    cfg = CaptureConfig(perceive=PerceiveConfig(detect=GtBoxes(), texture=False),
                        camera=CameraConfig(height_m=None, pitch_rad=None), camera_motion="static",
                        calibration_frames=8, horizon_from_lanes=False)
    res = capture(reader, cam, cfg, labels=str(clip / "label_2"))
    g = res.camera_ground
    assert g["height_source"] == "estimated" and g["pitch_source"] == "estimated"
    est = g["estimate"]
    assert 8 <= est["frames"] <= 10 and est["vehicles"] >= 20
    assert abs(g["height_m"] - 1.35) < 0.30, g
    assert abs(math.degrees(g["pitch_rad"]) - 3.0) < 1.0, g
    assert 0 < est["height_std_m"] < 0.3 and 0 < est["pitch_std_deg"] < 1.5
    # The scene's camera pose is the estimated one, and the report says so.
    T0 = res.scene.T_world_from_cam[0]
    assert abs(T0[2, 3] - g["height_m"]) < 1e-9
    assert res.frames == 10 and res.scene.tracks
    rep = json.loads(report_json(res, cfg, {}, None))
    assert rep["camera_ground"]["estimate"]["pitch_deg"] == pytest.approx(math.degrees(g["pitch_rad"]))


@pytest.mark.slow
def test_pitch_from_the_roads_vanishing_point(pitched_clip):
    """The same clip with the pitch taken from the lane lines' vanishing point and the height then
    from the vehicles: the horizon lands where the video's is."""
    from core.frames import FrameReader, resolve_intrinsics
    from perceive.config import CameraConfig, PerceiveConfig
    from perceive.detect import GtBoxes
    from scenes.capture import CaptureConfig, capture

    clip = pitched_clip
    reader = FrameReader(clip / "video.mp4", 0, 1, None)
    cam, _ = resolve_intrinsics(reader.info.width, reader.info.height, clip / "tracking" / "calib" / "0000.txt", None)
    cfg = CaptureConfig(perceive=PerceiveConfig(detect=GtBoxes(), texture=False),
                        camera=CameraConfig(height_m=None, pitch_rad=None), camera_motion="static",
                        calibration_frames=8)
    res = capture(reader, cam, cfg, labels=str(clip / "label_2"))
    g = res.camera_ground
    assert g["pitch_source"] == "lane vanishing point" and g["vanishing_point"]["frames"] >= 3, g
    assert abs(math.degrees(g["pitch_rad"]) - 3.0) < 0.3, g
    assert abs(g["height_m"] - 1.35) < 0.30, g
    hz = res.quality["horizon"]
    assert hz is not None and abs(hz["error_px"]) < 2.0, hz


@pytest.mark.slow
def test_given_height_and_pitch_are_used_as_they_are(pitched_clip):
    from core.frames import FrameReader, resolve_intrinsics
    from perceive.config import CameraConfig, PerceiveConfig
    from perceive.detect import GtBoxes
    from scenes.capture import CaptureConfig, capture

    clip = pitched_clip
    reader = FrameReader(clip / "video.mp4", 0, 1, 3)
    cam, _ = resolve_intrinsics(reader.info.width, reader.info.height, clip / "tracking" / "calib" / "0000.txt", None)
    cfg = CaptureConfig(perceive=PerceiveConfig(detect=GtBoxes(), texture=False),
                        camera=CameraConfig(height_m=1.35, pitch_rad=math.radians(3.0)), camera_motion="static")
    res = capture(reader, cam, cfg, labels=str(clip / "label_2"))
    assert res.camera_ground["height_source"] == "given" and "estimate" not in res.camera_ground
    from core.road import camera_pose

    np.testing.assert_allclose(res.scene.T_world_from_cam[0], camera_pose(1.35, math.radians(3.0)))
