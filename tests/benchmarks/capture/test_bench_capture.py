"""``permo bench capture``: the fixed clips, the streamed long video, one measurement."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.capture.bench_capture import (
    FPS,
    TRAFFIC_SPEED_MPS,
    BenchWorld,
    PingPongReader,
    bench_clip,
    bench_slots,
    measure,
    traffic_states,
)


def test_slots_are_nearest_first_and_distinct():
    from synth import layout as lay

    road = lay.Road(lane_width=3.5, lanes_ego=2, lanes_oncoming=2, parking_right=2.4, parking_left=2.4,
                    sidewalk=2.0, building_setback=1.0)
    s = bench_slots(road)
    assert len(s) >= 36
    xs = [x for x, *_ in s]
    assert xs == sorted(xs) and xs[0] == 10.0
    assert len({(round(x, 3), round(y, 3)) for x, y, *_ in s}) == len(s)
    # every lane and parking strip of the road holds one of the 12 nearest slots
    assert len({round(y, 3) for _, y, *_ in s[:12]}) == 6


def test_ping_pong_stream_is_continuous(tmp_path):
    r = PingPongReader.__new__(PingPongReader)
    r.clip_len = 4
    assert [r.source_frame(k) for k in range(10)] == [0, 1, 2, 3, 2, 1, 0, 1, 2, 3]


def test_looped_stream_repeats_the_clip():
    r = PingPongReader.__new__(PingPongReader)
    r.clip_len, r.loop = 4, True
    assert [r.source_frame(k) for k in range(10)] == [0, 1, 2, 3, 0, 1, 2, 3, 0, 1]


def test_traffic_comes_round_to_its_first_frame():
    from synth import layout as lay

    road = lay.Road(lane_width=3.5, lanes_ego=2, lanes_oncoming=2, parking_right=2.4, parking_left=2.4,
                    sidewalk=2.0, building_setback=1.0)
    s = traffic_states(road, 5, 100)
    x = s[:, :, 0]
    step = np.diff(np.vstack([x, x[:1]]), axis=0)  # with the step from the last frame to the first
    v, period = TRAFFIC_SPEED_MPS / FPS, TRAFFIC_SPEED_MPS * 100 / FPS
    for k in range(5):
        d = np.cos(s[0, k, 2])
        jumps = np.flatnonzero(~np.isclose(step[:, k], d * v))
        # one pass a loop: the vehicle comes round once, everywhere else it drives on
        assert len(jumps) == 1 and step[jumps[0], k] == pytest.approx(d * (v - period))
    assert len({round(y, 3) for y in s[0, :, 1]}) == 4  # every driving lane


def test_bench_world_has_the_vehicles_asked_for():
    from synth.dataset import default_model_factory

    w = BenchWorld(default_model_factory(), 5, frames=3)
    s = w.render(0)
    assert len(w._world.agents) == 5
    assert len(s.vehicles) == 5  # all five slots are in view at frame 0
    assert s.rgb.shape == (375, 1242, 3)


@pytest.mark.slow
def test_one_measurement_streams_more_frames_than_the_clip(tmp_path, monkeypatch):
    monkeypatch.setenv("PERMO_CACHE", str(tmp_path))
    clip = bench_clip(2, frames=4, workers=1)
    assert json.loads((clip / "done.json").read_text())["vehicles"] == 2
    r = measure({"vehicles": 2, "frames": 9, "clip_frames": 4, "detector": "gt", "fit": "fast", "texture": False,
                 "camera_motion": "estimate", "threads": 1})
    assert r["frames"] == 9 and r["tracks"] >= 1 and r["fitted_per_frame"] > 0.5
    assert set(r["timings_ms"]) >= {"detect", "dense", "fit", "ego_motion", "track", "frame"}
    assert np.isfinite(r["rss_last_mb"]) and r["peak_rss_mb"] >= r["rss_last_mb"] * 0.9
