"""The capture's export check on a whole scene: an implausible track is split or dropped before it is
written, with its counts (report.json's quality.plausibility) and warnings."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from scenes.capture_file import read_capture_file, write_capture_file
from scenes.plausible import plausible_scene
from tracking.config import PlausibilityConfig
from tracking.plausibility import kinematic_figures

CFG = PlausibilityConfig()


def _jumped(track, at: int, dx: float):
    """``track`` with every state from ``at`` on moved ``dx`` metres along world x (an identity switch)."""
    xyz = np.asarray(track.translations).copy()
    xyz[at:, 0] += dx
    return dataclasses.replace(track, translations=xyz)


def test_an_implausible_track_is_split_or_dropped_before_it_is_written(moving_scene, tmp_path, caplog):
    straight, arc, van = moving_scene.tracks
    short = dataclasses.replace(_jumped(van, 4, 25.0), frame_indices=van.frame_indices[:7],
                                times_s=van.times_s[:7], translations=_jumped(van, 4, 25.0).translations[:7],
                                quaternions_xyzw=van.quaternions_xyzw[:7], observed=van.observed[:7])
    scene = dataclasses.replace(moving_scene, tracks=(_jumped(straight, 15, 40.0), arc, short))
    with caplog.at_level(logging.WARNING):
        out, rep = plausible_scene(scene, CFG)
    assert rep["tracks_in"] == 3 and rep["split"] == 1 and rep["dropped"] == 1 and rep["tracks_out"] == 3
    assert rep["within_bounds_before"] == pytest.approx(1 / 3) and rep["within_bounds_after"] == 1.0
    assert any("split" in r.getMessage() and "dropped" in r.getMessage() for r in caplog.records)
    # The straight track is two tracks of 15 states; the short van is gone; the arc is kept.
    assert sorted(len(t.frame_indices) for t in out.tracks if t.track_id != arc.track_id) == [15, 15]
    # The second part gets a new id past every given one: the dropped van's does not come back.
    assert sorted(t.track_id for t in out.tracks) == [straight.track_id, arc.track_id, van.track_id + 1]
    assert all(kinematic_figures(t, CFG).within(CFG) for t in out.tracks)
    path = tmp_path / "scene.permo.json"
    write_capture_file(path, out, tmp_path / "scene_assets", write_assets=True)
    assert all(kinematic_figures(t, CFG).within(CFG) for t in read_capture_file(path).tracks)


def test_a_plausible_scene_is_exported_as_it_is(moving_scene):
    out, rep = plausible_scene(moving_scene, CFG)
    assert rep["split"] == rep["dropped"] == 0 and rep["within_bounds_before"] == 1.0 and rep["suggested_fps"] is None
    for a, b in zip(moving_scene.tracks, out.tracks):
        np.testing.assert_allclose(a.translations, b.translations, atol=1e-9)


def test_a_scene_timed_at_the_wrong_rate_is_reported(moving_scene):
    # The scene's vehicles (5-8 m/s at 10 frames/s) read as if the clip were 100 frames/s: 50-80 m/s.
    fast = dataclasses.replace(moving_scene, fps=100.0, tracks=tuple(
        dataclasses.replace(t, times_s=np.asarray(t.frame_indices) / 100.0) for t in moving_scene.tracks))
    _, rep = plausible_scene(fast, CFG)
    assert rep["suggested_fps"] is not None and rep["suggested_fps"] < 100.0
    assert any("--fps" in w for w in rep["warnings"])
