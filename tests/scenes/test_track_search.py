"""A car the detector misses for three frames is kept by the track-guided search (synthetic clip,
shipped dense head; the detector gives the label boxes except in three frames, where it sees nothing)."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.slow

MISSED = (3, 4, 5)


class MissingFrames:
    """The label boxes of a clip, except in the frames of ``MISSED`` (nothing there) and in any crop
    (no frame id: nothing), like a detector that loses every car for three frames."""

    name = "scripted"

    def __init__(self, labels):
        from perceive.detect.gt import GtDetector

        self.gt = GtDetector(labels)

    def detect(self, image_rgb, frame_id=None):
        if frame_id is None or int(frame_id) in MISSED:
            return []
        return [d for d in self.gt.detect(image_rgb, frame_id) if d.box_xyxy[3] - d.box_xyxy[1] >= 25]


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip

    out = tmp_path_factory.mktemp("clip")
    make_clip(out, VideoConfig(camera_rig("kitti"), seed=4, frames=8, fps=10.0, ego_motion=False), workers=1)
    return out


def _capture(clip, track_search: bool):
    from core.frames import FrameReader, resolve_intrinsics
    from perceive.config import CameraConfig, PerceiveConfig
    from perceive.pipeline import Perceiver
    from scenes.capture import CaptureConfig, capture

    reader = FrameReader(clip / "video.mp4", 0, 1, None)
    cam, _ = resolve_intrinsics(reader.info.width, reader.info.height, clip / "tracking" / "calib" / "0000.txt", None)
    pcfg = PerceiveConfig(texture=False)
    cfg = CaptureConfig(perceive=pcfg, camera=CameraConfig(height_m=1.65, pitch_rad=0.0), camera_motion="static",
                        track_search=track_search, refit=False)
    perceiver = Perceiver(pcfg, detector=MissingFrames(clip / "label_2"))
    return capture(reader, cam, cfg, perceiver=perceiver)


def _observed_in_missed(scene) -> int:
    """Observations of tracks that began before the missed frames, in the missed frames."""
    n = 0
    for t in scene.tracks:
        if t.frame_indices[0] < MISSED[0]:
            sel = np.isin(t.frame_indices, MISSED)
            n += int(t.observed[sel].sum())
    return n


def test_car_missed_for_three_frames_is_kept_by_the_search(clip):
    without = _capture(clip, track_search=False)
    assert _observed_in_missed(without.scene) == 0  # the tracker alone only coasts through the gap
    found = _capture(clip, track_search=True)
    assert found.stats["found_by_track_search"] >= len(MISSED)
    tracks = [t for t in found.scene.tracks if t.frame_indices[0] < MISSED[0]]
    assert tracks and any(np.all(t.observed[np.isin(t.frame_indices, MISSED)]) and
                          np.isin(MISSED, t.frame_indices).all() for t in tracks)
