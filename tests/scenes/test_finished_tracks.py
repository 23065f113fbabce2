"""Finished tracks leave the capture's memory, and the tracks are those of finalizing at the end."""

from __future__ import annotations

import numpy as np

from benchmarks.tracking.scenario import box_mesh
from scenes.finished_tracks import FinishedTracks
from tracking.config import DEFAULT
from tracking.finalize import finalize
from tracking.tracker import Tracker
from tracking.types import T_from_xyz_yaw, TrackObservation

FRAMES = 600
CONFIG = DEFAULT.with_(reid_max_gap_s=1.5)  # long enough to join a vehicle missed for 12 frames


def _stream(frames: int = FRAMES):
    """Per frame the observations of periodic traffic: on each of three lanes a vehicle every 30
    frames drives 0 -> 40 m at 8 m/s (50 frames in view), every third one missed for 12 frames
    mid-way (its track ends and is re-identified)."""
    for f in range(frames):
        obs = []
        for lane in range(3):
            for start in range(-50 + 10 * lane, f + 1, 30):
                k = f - start
                if not 0 <= k < 50 or ((start // 30) % 3 == 0 and 20 <= k < 32):
                    continue
                pose = T_from_xyz_yaw([0.8 * k, 4.0 * lane, 0.0], 0.0)
                obs.append(TrackObservation(T_world_from_vehicle=pose, confidence=0.9,
                                            dimensions_lwh=np.array([4.0 + 0.1 * lane, 1.8, 1.5], np.float32)))
        yield f, f / 10.0, obs


def _same(a, b) -> None:
    assert a.track_id == b.track_id and a.vehicle_type == b.vehicle_type and a.confidence == b.confidence
    for name in ("frame_indices", "times_s", "translations", "quaternions_xyzw", "observed", "dimensions_lwh"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_finished_tracks_leave_the_tracker_and_the_tracks_are_unchanged():
    kept, freed = Tracker(CONFIG), Tracker(CONFIG)
    evidence: dict[int, list] = {}
    finished = FinishedTracks(freed, box_mesh, None, evidence=evidence)
    held, evidence_held = [], []
    for f, t, obs in _stream():
        kept.update(obs, f, t)
        freed.update(obs, f, t)
        evidence[f] = []
        finished.collect(t)
        held.append(len(freed.records))
        evidence_held.append(len(evidence))
    expected, got = finalize(kept, box_mesh), finished.close()
    assert len(kept.records) > 50 and finished.released > 50
    # at most the vehicles in view and those ended in the last re-identification gap
    assert max(held[100:]) <= 12 and max(evidence_held[100:]) <= 80
    assert len(got) == len(expected) < len(kept.records)  # some tracks were joined by re-identification
    for a, b in zip(got, expected):
        _same(a, b)


def test_without_re_identification_a_track_leaves_when_it_ends():
    tracker = Tracker(CONFIG.with_(reid_max_gap_s=0.0))
    finished = FinishedTracks(tracker, box_mesh, None)
    for f, t, obs in _stream(200):
        tracker.update(obs, f, t)
        finished.collect(t)
        assert all(r.alive for r in tracker.records)
    assert finished.released == len(finished.tracks) > 5
