"""Matching and AP on hand-worked cases; the eval CLI with the gt backend."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from benchmarks.detect.eval_detect import average_precision_r40, match_image, summarize
from core.types import Detection
from perceive.detect.gt import KittiObject


def obj(t, box, trunc=0.0, occ=0):
    return KittiObject(type=t, truncation=trunc, occlusion=occ, box_xyxy=np.array(box, float))


def det(box, score, label="car"):
    return Detection(box_xyxy=np.array(box, np.float32), score=score, label=label, detector="test")


GT = [obj("Car", [100, 100, 200, 160]),                   # 60 px, easy
      obj("Car", [300, 100, 330, 130], occ=1),            # 30 px: moderate, not easy
      obj("Car", [500, 100, 520, 115]),                   # 15 px: only 'all'
      obj("Van", [600, 100, 700, 180]),
      obj("DontCare", [800, 100, 900, 150])]


def test_match_by_difficulty():
    dets = [det([102, 101, 201, 161], 0.9),   # hits car 0
            det([301, 100, 331, 130], 0.8),   # hits car 1
            det([602, 100, 700, 178], 0.7),   # on the Van: ignored
            det([820, 110, 860, 140], 0.6),   # inside DontCare: ignored
            det([100, 250, 160, 300], 0.5),   # 50 px high, nothing there: FP
            det([101, 100, 199, 160], 0.4),   # duplicate of car 0: FP
            det([500, 100, 520, 115], 0.3, "truck")]  # hits car 2 (all vehicle labels count)
    easy = match_image(dets, GT, "easy")
    assert easy.n_gt == 1
    # car 1 and car 2 are ignored GT in 'easy'; det on car 1 matches an ignored box, det 6 is < 40 px.
    assert easy.tp.tolist() == [True, False, False]
    mod = match_image(dets, GT, "moderate")
    assert mod.n_gt == 2 and mod.tp.tolist() == [True, True, False, False]
    al = match_image(dets, GT, "all")
    assert al.n_gt == 3 and al.tp.tolist() == [True, True, False, False, True] and al.missed == ()
    strict = match_image(dets, GT, "all", det_labels=("car",))
    assert strict.missed == (2,)


def test_ap_r40_hand_worked():
    assert average_precision_r40(np.array([0.9, 0.8]), np.array([True, True]), 2) == pytest.approx(1.0)
    # one of two found, at precision 1: recall points 1/40..20/40 -> 20/40
    assert average_precision_r40(np.array([0.9]), np.array([True]), 2) == pytest.approx(0.5)
    # FP first, then TP: precision 0.5 at recall 1
    assert average_precision_r40(np.array([0.9, 0.8]), np.array([False, True]), 1) == pytest.approx(0.5)
    assert average_precision_r40(np.zeros(0), np.zeros(0, bool), 3) == 0.0
    assert np.isnan(average_precision_r40(np.zeros(0), np.zeros(0, bool), 0))


def test_summarize_pools_images():
    a = match_image([det([102, 101, 201, 161], 0.9)], GT, "moderate")
    b = match_image([], GT, "moderate")
    s = summarize([a, b])
    assert s["n_gt"] == 4 and s["tp"] == 1 and s["fp"] == 0 and s["recall"] == 0.25 and s["precision"] == 1.0


def _run_eval(argv):
    from permo_cli.common import run_command
    from permo_cli.evaluation import detect as eval_detect_cli

    parser = argparse.ArgumentParser(prog="permo eval")
    sub = parser.add_subparsers(dest="cmd")
    eval_detect_cli.add_parser(sub)
    args = parser.parse_args(["detect", *argv])
    return run_command("permo eval detect", args.func, args)


def test_eval_cli_gt_backend(tmp_path, capsys):
    import cv2

    imgs, labs = tmp_path / "image_2", tmp_path / "label_2"
    imgs.mkdir()
    labs.mkdir()
    cv2.imwrite(str(imgs / "000000.png"), np.zeros((375, 1242, 3), np.uint8))
    (labs / "000000.txt").write_text("Car 0.00 0 0 100 100 200 160 1.5 1.6 3.9 0 1.6 20 0\n"
                                     "DontCare -1 -1 -10 800 100 900 150 -1 -1 -1 -1000 -1000 -1000 -10\n")
    assert _run_eval(["--images", str(imgs), "--labels", str(labs), "--detector", "gt", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["metrics"]["easy"]["recall"] == 1.0 and r["metrics"]["all"]["ap50_r40"] == 1.0
    assert _run_eval(["--images", str(tmp_path / "nope"), "--labels", str(labs), "--detector", "gt"]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_registered():
    from permo_cli.evaluation import EVAL_COMMANDS
    from permo_cli.main import COMMANDS

    assert COMMANDS["detect"] == "permo_cli.detect"
    assert EVAL_COMMANDS["detect"] == "permo_cli.evaluation.detect"
