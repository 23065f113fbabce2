"""Two-stage association, confidence-ranked output (track score) and the causal (online) output."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.tracking.scenario import box_mesh
from tracking.config import DEFAULT
from tracking.finalize import finalize
from tracking.tracker import Tracker
from tracking.types import T_from_xyz_yaw, TrackObservation

FPS = 10.0


def obs(x, y, yaw, payload, conf=1.0):
    return TrackObservation(T_world_from_vehicle=T_from_xyz_yaw([x, y, 0.0], yaw), confidence=conf, payload=payload)


def run(frames, config):
    tr = Tracker(config)
    for f, o in enumerate(frames):
        tr.update(o, f, f / FPS)
    return tr, finalize(tr, box_mesh)


def payloads(tracker):
    return {r.track_id: [s.observation.payload for s in r.history if s.observation is not None]
            for r in tracker.confirmed}


def test_strong_detection_is_associated_before_a_closer_weak_one():
    # a parked car; at frame 6 a weak detection (a ghost) lies nearer its prediction than its own,
    # strong one, which is 0.8 m off
    frames = [[obs(10.0, 0.0, 0.0, ("car", f))] for f in range(10)]
    frames[6] = [obs(10.8, 0.0, 0.0, ("car", 6)), obs(10.1, 0.3, 0.0, ("ghost", 6), conf=0.3)]
    one_stage, _ = run(frames, DEFAULT)
    two_stage, _ = run(frames, DEFAULT.with_(high_confidence=0.5))
    assert ("ghost", 6) in payloads(one_stage)[1]  # the cheaper pair wins in a single assignment
    assert payloads(two_stage)[1] == [("car", f) for f in range(10)]


def test_weak_detection_alone_near_a_track_still_continues_it():
    frames = [[obs(10.0 + 0.5 * f, 0.0, 0.0, f, conf=1.0 if f % 3 else 0.3)] for f in range(12)]
    tr, tracks = run(frames, DEFAULT.with_(high_confidence=0.5))
    assert len(tracks) == 1 and payloads(tr)[1] == list(range(12))


def test_tracks_are_ranked_by_their_score_not_by_their_first_detection():
    # car A starts with weak detections and turns strong; ghost G is weak throughout
    frames = [[obs(10.0 + 0.5 * f, 0.0, 0.0, ("A", f), conf=0.4 if f < 4 else 0.95),
               obs(30.0, 8.0, 0.0, ("G", f), conf=0.4)] for f in range(20)]
    births_capped = DEFAULT.with_(birth_min_confidence=0.8)
    ranked = DEFAULT.with_(min_track_score=0.8)
    _, capped = run(frames, births_capped)
    tr, kept = run(frames, ranked)
    assert len(capped) == 1 and capped[0].frame_indices[0] == 4  # its first 4 frames are lost
    assert len(kept) == 1 and list(kept[0].frame_indices) == list(range(20))
    assert kept[0].confidence == pytest.approx((4 * 0.4 + 16 * 0.95) / 20)
    assert len(tr.confirmed) == 2  # the ghost was tracked, and left out by its score
    _, online = run(frames, ranked.with_(online=True))
    # causal: A is reported once its score so far reaches 0.8 (frame 8: (4 * 0.4 + 5 * 0.95) / 9 = 0.71,
    # frame 10: (1.6 + 7 * 0.95) / 11 = 0.75, frame 13: (1.6 + 10 * 0.95) / 14 = 0.79, frame 14: 0.80)
    assert len(online) == 1 and online[0].frame_indices[0] == 14
    with pytest.raises(ValueError):
        DEFAULT.with_(min_track_score=1.5)


def _noisy_clip(n=60, seed=3):
    """Three cars (one turning, one crossing, one parked) with noise, misses, 180-degree flips and
    a few false positives."""
    rng = np.random.default_rng(seed)
    frames = []
    for f in range(n):
        t = f / FPS
        cars = [(5.0 + 8.0 * t, 0.0 + 0.3 * t * t, 0.08 * t), (30.0 - 6.0 * t, 3.5, np.pi), (18.0, -4.0, 0.5)]
        o = []
        for k, (x, y, yaw) in enumerate(cars):
            if rng.random() < 0.12:
                continue
            yaw_m = yaw + (np.pi if rng.random() < 0.08 else 0.0) + rng.normal(0, 0.05)
            o.append(obs(x + rng.normal(0, 0.25), y + rng.normal(0, 0.25), yaw_m, (k, f), conf=rng.uniform(0.5, 1.0)))
        if rng.random() < 0.1:
            o.append(obs(rng.uniform(0, 40), rng.uniform(-10, 10), 0.0, ("fp", f), conf=0.3))
        frames.append(o)
    return frames


def _by_frame(tracks, last):
    """{(track id, frame): (translation, quaternion)} of the output up to frame ``last``."""
    return {(t.track_id, int(f)): (t.translations[k], t.quaternions_xyzw[k])
            for t in tracks for k, f in enumerate(t.frame_indices) if f <= last}


@pytest.mark.parametrize("cut", [12, 25, 41])
def test_online_output_never_uses_later_frames(cut):
    frames = _noisy_clip()
    online = DEFAULT.with_(online=True, min_track_score=0.6)
    _, full = run(frames, online)
    _, prefix = run(frames[:cut + 1], online)
    a, b = _by_frame(full, cut), _by_frame(prefix, cut)
    assert a.keys() == b.keys() and len(a) > 2 * cut
    for key in a:
        assert np.array_equal(a[key][0], b[key][0]) and np.array_equal(a[key][1], b[key][1])
    # the batch output does use them: smoothing moves the earlier states
    _, full_b = run(frames, DEFAULT)
    _, prefix_b = run(frames[:cut + 1], DEFAULT)
    a, b = _by_frame(full_b, cut), _by_frame(prefix_b, cut)
    assert any(not np.allclose(a[k][0], b[k][0]) for k in a.keys() & b.keys())


def test_online_tracks_start_at_their_confirmation_and_coast_one_frame():
    seen = [f for f in range(20) if f not in (8, 9, 10)]
    frames = [[obs(10.0 + 0.5 * f, 0.0, 0.0, f)] if f in seen else [] for f in range(20)]
    _, batch = run(frames, DEFAULT)
    _, online = run(frames, DEFAULT.with_(online=True))
    assert list(batch[0].frame_indices) == list(range(20))  # back-filled from frame 0, gap filled
    # from the confirming (3rd) observation on; the first missed frame at its prediction, then nothing
    # until the car is seen again
    assert list(online[0].frame_indices) == [f for f in range(2, 20) if f not in (9, 10)]
    assert list(online[0].frame_indices[~online[0].observed]) == [8]
    assert online[0].translations[list(online[0].frame_indices).index(8), 0] == pytest.approx(14.0, abs=0.1)
    _, none = run(frames, DEFAULT.with_(online=True, online_coast_frames=0))
    assert none[0].observed.all()
