"""``permo eval dense``: the held-out synthetic scores of the dense head, type breakdown included."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.network.eval_dense import type_scores
from core.types import VEHICLE_TYPES
from permo_cli.main import permo_main


def test_type_scores_confusion_and_visibility_bins():
    true = np.array([0, 0, 1, 3, 3, 6])
    pred = np.array([0, 2, 1, 3, 4, 6])
    vis = np.array([100, 600, 2500, 9000, 300, 50_000])
    s = type_scores(true, pred, vis, np.array([True, True, False, False, False, True]))
    assert s["clear_boxes"] == 3 and s["type_accuracy_clear"] == pytest.approx(100.0 * 2 / 3)
    assert s["type_accuracy"] == pytest.approx(100.0 * 4 / 6)
    m = np.array(s["type_confusion"]["rows_true_cols_pred"])
    assert s["type_confusion"]["types"] == list(VEHICLE_TYPES)
    assert m.sum() == 6 and np.trace(m) == 4 and m[0, 2] == 1 and m[3, 4] == 1
    bins = {b["visible_px"]: b for b in s["type_accuracy_by_visible_px"]}
    assert [b["boxes"] for b in s["type_accuracy_by_visible_px"]] == [2, 1, 1, 2]
    assert bins["0-500"]["type_accuracy"] == 50.0 and bins["500-2000"]["type_accuracy"] == 0.0
    assert bins["8000+"]["type_accuracy"] == 100.0


def test_eval_dense_on_a_tiny_render(tmp_path, capsys):
    data = tmp_path / "val"
    assert permo_main(["synth", "images", "--out", str(data), "--count", "2", "--seed", "200", "--max-vehicles", "4",
                       "--workers", "1", "-q"]) == 0
    capsys.readouterr()
    assert permo_main(["eval", "dense", "--data", str(data), "--max-images", "2", "--json", "-q"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["images"] == 2 and r["boxes"] >= 2
    conf = np.array(r["type_confusion"]["rows_true_cols_pred"])
    assert conf.sum() == r["boxes"] == sum(b["boxes"] for b in r["type_accuracy_by_visible_px"])
    assert 0 <= r["clear_boxes"] <= r["boxes"]
    assert abs(r["type_accuracy"] - 100.0 * np.trace(conf) / conf.sum()) < 1e-9
    # The shipped head finds the vehicles of exact boxes: a metric that fails for a broken head.
    assert r["mask_ap50"] > 50 and r["part_miou"] > 15
