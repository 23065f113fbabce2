"""Per-object KITTI diagnostics: each ground-truth car matched (or not) with its errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.metrics.kitti3d import difficulty_of, per_object_diagnostics, summarize_diagnostics
from perceive.formats.kitti import KittiObject, format_line


def car(box, loc, ry=0.0, dims=(1.5, 1.6, 3.9), score=None, occ=0, trunc=0.0):
    return KittiObject("Car", trunc, occ, -10.0, box, dims, loc, ry, score)


def test_errors_of_a_matched_car_and_a_missed_one():
    gts = [[car((100, 150, 200, 230), (0.0, 1.6, 20.0)), car((700, 170, 720, 185), (8.0, 1.6, 60.0), occ=2)]]
    # Placed 2 m too far, turned by 30 degrees, 0.3 m too low; the far occluded car is not found.
    dets = [[car((102, 150, 200, 232), (0.0, 1.6, 22.0), ry=np.radians(30), dims=(1.2, 1.6, 3.9), score=0.8)]]
    recs = per_object_diagnostics(["000000"], gts, dets)
    assert [r["matched"] for r in recs] == [True, False]
    r = recs[0]
    assert r["difficulty"] == "easy" and recs[1]["difficulty"] is None
    assert r["depth_error_m"] == pytest.approx(2.0) and r["depth_error_pct"] == pytest.approx(10.0)
    assert r["yaw_error_deg"] == pytest.approx(30.0) and r["height_error_m"] == pytest.approx(-0.3)
    assert r["height_error_pct"] == pytest.approx(20.0) and r["iou_3d"] < r["iou_bev"] < 1.0
    # Centre error: 2 m in depth, 0.15 m up (the box centre moves with the height).
    assert r["centre_error_m"] == pytest.approx(np.hypot(2.0, 0.15))
    # A heading off by 180 degrees is a 180 degree error, not 0.
    flipped = per_object_diagnostics(["a"], [gts[0][:1]], [[car((100, 150, 200, 230), (0.0, 1.6, 20.0), ry=np.pi, score=1)]])
    assert flipped[0]["yaw_error_deg"] == pytest.approx(180.0)
    s = summarize_diagnostics(recs)
    assert s["easy"]["n_gt"] == 1 and s["easy"]["recall_2d"] == 1.0 and s["all"]["recall_2d"] == 0.5
    assert s["moderate"]["median_depth_error_pct"] == pytest.approx(10.0)
    assert difficulty_of(car((0, 0, 10, 30), (0, 0, 5), occ=1)) == "moderate"


def test_eval_pose_kitti_json_lists_every_ground_truth_car(tmp_path, capsys):
    from permo_cli.main import permo_main

    gt, pred = tmp_path / "gt", tmp_path / "pred"
    gt.mkdir()
    pred.mkdir()
    (gt / "000000.txt").write_text(format_line(car((100, 150, 200, 230), (0.0, 1.6, 20.0))) + "\n"
                                   + format_line(car((700, 170, 760, 215), (8.0, 1.6, 30.0))) + "\n")
    (pred / "000000.txt").write_text(format_line(car((101, 151, 199, 229), (0.1, 1.6, 21.0), score=0.9)) + "\n")
    assert permo_main(["eval", "pose", "--pred", str(pred), "--gt", str(gt), "--kitti", "--json",
                       "--kitti-sampling", "interp"]) == 0
    out = json.loads(capsys.readouterr().out)
    recs = out["per_object_car"]
    assert len(recs) == 2 and [r["matched"] for r in recs] == [True, False]
    assert recs[0]["depth_error_m"] == pytest.approx(1.0) and out["diagnostics_car"]["all"]["recall_2d"] == 0.5
    assert permo_main(["eval", "pose", "--pred", str(pred), "--gt", str(gt), "--kitti", "--per-object"]) == 0
    text = capsys.readouterr().out
    assert "MISSED" in text and "depth +1.00 m" in text
