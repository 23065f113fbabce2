"""``permo eval ground``: the camera heights the vehicles give against known road planes."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from benchmarks.fitting.eval_ground import format_report, score
from core.road import ground_plane
from perceive.fitting.ground import GroundObservation
from tests.cli_probe import BIN


def _frames(heights, scale=1.0, per_frame=4, seed=0):
    """Road points of ``per_frame`` vehicles per frame on each frame's level road (camera ``heights``),
    moved along their rays by ``scale`` (a common size error)."""
    rng = np.random.default_rng(seed)
    obs, truth = [], {}
    for k, h in enumerate(heights):
        n, d = ground_plane(h)
        truth[k] = (np.asarray(n), float(d))
        for _ in range(per_frame):
            p = np.array([rng.uniform(-6, 6), h, rng.uniform(8, 35)]) * scale
            obs.append(GroundObservation(p, -np.asarray(n), k))
    return obs, truth


def test_exact_points_score_zero_and_a_size_error_shows_in_every_figure():
    obs, truth = _frames([1.5, 1.6, 1.7, 1.65])
    rep = score(obs, truth)
    assert rep["vehicles"] == 16 and rep["truth_mean_m"] == pytest.approx(1.6125)
    assert rep["per_vehicle_median_factor"] == pytest.approx(1.0) and rep["per_vehicle_mad_factor"] == pytest.approx(0.0)
    assert rep["per_frame_median_abs_error_pct"] == pytest.approx(0.0, abs=1e-9)
    # One rig: the pooled plane is a compromise between the frames' roads, within their spread.
    assert abs(rep["pooled"]["error_pct"]) < 5.0
    big = score(*_frames([1.5, 1.6, 1.7, 1.65], scale=0.95))
    assert big["per_vehicle_median_factor"] == pytest.approx(0.95)
    assert big["per_frame_median_abs_error_pct"] == pytest.approx(5.0)
    assert [r["error_pct"] for r in big["per_frame"]] == pytest.approx([-5.0] * 4)
    text = format_report({"data": "x", "frames": 4, "detector": "gt", "size_prior": "kitti", "contact": "anchored",
                          **big})
    assert "height factor median 0.950" in text and "frame 3: 4 vehicles" in text, text


def test_a_frame_without_vehicles_has_no_estimate():
    obs, truth = _frames([1.5, 1.6, 1.7])
    rep = score([o for o in obs if o.frame_index != 1], truth)
    assert rep["per_frame"][1]["estimate_m"] is None and rep["per_frame"][1]["vehicles"] == 0
    assert "n/a" in format_report({"data": "x", "frames": 3, "detector": "gt", "size_prior": "kitti",
                                   "contact": "centre", **rep})


def test_eval_ground_bad_input_is_one_line_and_status_2(tmp_path):
    r = subprocess.run([str(BIN / "permo"), "eval", "ground", "--kitti", str(tmp_path)], check=False,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "image_2" in r.stderr and len(r.stderr.splitlines()) == 1, r.stderr
