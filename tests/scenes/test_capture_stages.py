"""The capture as stages: observers see every frame and the finished scene, the refine stage gets the
tracks with the capture's context and its tracks are the scene's, the camera-motion stage keeps the
calibrated pose of a static camera (a tiny synthetic clip, ground-truth boxes, no texture)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

FRAMES = 5
HEIGHT_M, PITCH_DEG = 1.65, 0.0


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip

    out = tmp_path_factory.mktemp("clip")
    make_clip(out, VideoConfig(camera_rig("kitti"), seed=4, frames=FRAMES, fps=10.0, ego_motion=False), workers=1)
    return out


class Recorder:
    """An observer that keeps what it was given."""

    def __init__(self) -> None:
        self.frames: list[int] = []
        self.poses: list[np.ndarray] = []
        self.timings: list[dict] = []
        self.scenes: list = []

    def on_frame(self, outcome) -> None:
        self.frames.append(outcome.frame.index)
        self.poses.append(outcome.T_world_from_cam)
        self.timings.append(dict(outcome.timings_ms))

    def on_finish(self, scene) -> None:
        self.scenes.append(scene)


@pytest.fixture(scope="module")
def run(clip):
    from core.frames import FrameReader, resolve_intrinsics
    from perceive.config import CameraConfig, PerceiveConfig
    from perceive.detect import GtBoxes
    from scenes.capture import CaptureConfig, capture
    from tracking.config import PlausibilityConfig

    reader = FrameReader(clip / "video.mp4", 0, 1, None)
    cam, _ = resolve_intrinsics(reader.info.width, reader.info.height, clip / "tracking" / "calib" / "0000.txt", None)
    cfg = CaptureConfig(perceive=PerceiveConfig(detect=GtBoxes(), texture=False),
                        camera=CameraConfig(height_m=HEIGHT_M, pitch_rad=math.radians(PITCH_DEG)),
                        camera_motion="static", refit=False,  # the refine slot alone
                        plausibility=PlausibilityConfig(enabled=False))
    seen = {}

    def keep_first_track(tracks, context):
        seen["tracks"], seen["context"] = tracks, context
        return tracks[:1]

    rec = Recorder()
    result = capture(reader, cam, cfg, labels=str(clip / "label_2"), observers=(rec,), refine=keep_first_track)
    return result, rec, seen


def test_observers_see_every_frame_in_order_and_the_finished_scene(run):
    result, rec, _ = run
    assert rec.frames == list(range(FRAMES)) == [int(i) for i in result.scene.frame_indices]
    assert rec.scenes == [result.scene]
    assert all({"detect", "fit", "track", "frame"} <= set(t) for t in rec.timings)
    # The session's own timing observer gives the report its medians of the same per-frame figures
    # (plus the track-level refit's time per frame, which runs once at the end).
    assert result.timings_ms["frame"] - result.timings_ms.get("refit", 0.0) == pytest.approx(float(np.median([t["frame"] for t in rec.timings])))


def test_the_refine_stage_gets_the_tracks_and_the_capture_and_its_tracks_are_the_scene(run):
    from core.road import camera_pose

    result, _, seen = run
    assert len(seen["tracks"]) >= 2, "the clip should give several tracks"
    assert result.scene.tracks == seen["tracks"][:1]
    ctx = seen["context"]
    assert ctx.T_world_from_cam.shape == (FRAMES, 4, 4)
    assert list(ctx.frame_indices) == list(range(FRAMES)) and ctx.fps == pytest.approx(10.0)
    assert ctx.camera_ground["height_source"] == "given" and ctx.camera_ground["height_m"] == HEIGHT_M
    # A static camera keeps the calibrated pose in every frame.
    np.testing.assert_allclose(ctx.T_world_from_cam, np.broadcast_to(camera_pose(HEIGHT_M, 0.0), (FRAMES, 4, 4)))
    np.testing.assert_allclose(result.scene.T_world_from_cam, ctx.T_world_from_cam)


def test_identity_refine_keeps_the_tracks():
    from scenes.capture_stages import identity_refine

    tracks = (object(), object())
    assert identity_refine(tracks, None) is tracks


def test_timing_observer_medians_per_stage():
    from scenes.capture_stages import FrameOutcome, TimingObserver

    obs = TimingObserver()
    for ms in (1.0, 5.0, 3.0):
        obs.on_frame(FrameOutcome(frame=None, dense=(), result=None, states=(), T_world_from_cam=np.eye(4),
                                  timings_ms={"fit": ms, "frame": 2 * ms}))
    assert obs.medians() == {"fit": 3.0, "frame": 6.0}


def test_frame_outcome_is_frozen():
    from scenes.capture_stages import FrameOutcome

    o = FrameOutcome(frame=None, dense=(), result=None, states=(), T_world_from_cam=np.eye(4), timings_ms={})
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.states = (1,)


def test_the_scene_carries_the_lanes_seen_in_the_clip(run, clip):
    import json

    result, _, _ = run
    road = json.loads((clip / "labels" / "000000.json").read_text())["road"]
    lanes = result.scene.lanes
    assert lanes is not None and lanes.frames == 3  # every second frame of five
    assert lanes.width_m == pytest.approx(road["lane_width"], abs=0.15)


def test_calibration_chains_a_vehicles_boxes_over_frames():
    """The calibration's vehicle numbers: a box overlapping one of the previous frame's keeps its
    number, a new or far-moved one gets a new number, two boxes never share one."""
    from core.types import Detection
    from scenes.capture_stages import _BoxChain

    class Fit:
        def __init__(self, box):
            self.detection = Detection(np.asarray(box, np.float32), 0.9, "car", "gt")

    chain = _BoxChain()
    assert chain.ids([Fit([0, 0, 100, 50]), Fit([200, 0, 260, 40])]) == [0, 1]
    # Both cars moved 5 px (listed the other way round) and a third appeared; no box: a new number.
    assert chain.ids([Fit([205, 0, 265, 40]), Fit([5, 0, 105, 50]), Fit([600, 0, 650, 30])]) == [1, 0, 2]
    no_box = Fit([0, 0, 1, 1])
    no_box.detection = None
    assert chain.ids([Fit([5, 0, 105, 50]), Fit([900, 0, 950, 30]), no_box]) == [0, 3, 4]
    assert chain.ids([]) == [] and chain.ids([Fit([5, 0, 105, 50])]) == [5]
