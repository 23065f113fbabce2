"""``permo eval track``: KITTI tracking files and the scripted synthetic clip."""

from __future__ import annotations

import json

import numpy as np
import pytest

from perceive.formats.kitti_tracking import KittiTrackingRow, write_kitti_tracking
from permo_cli.common import run_command
from permo_cli.evaluation import track as eval_cli
from permo_cli.main import build_permo_parser


def _main(argv):
    args = build_permo_parser("eval").parse_args(argv)
    return run_command("permo", args.func, args)


def _rows(ids):
    return [KittiTrackingRow(frame=f, track_id=i, type="Car", truncated=0, occluded=0, alpha=0,
                             bbox_xyxy=np.array([10.0, 10, 50, 40]), dims_hwl=np.array([1.5, 1.8, 4.4]),
                             location=np.array([0.0, 1.6, 15.0]), rotation_y=0.0) for f, i in enumerate(ids)]


def test_eval_track_on_files(tmp_path, capsys):
    write_kitti_tracking(tmp_path / "gt.txt", _rows([1, 1, 1, 1]))
    write_kitti_tracking(tmp_path / "pred.txt", _rows([7, 7, 8, 8]))
    rc = _main(["eval", "track", "--gt", str(tmp_path / "gt.txt"), "--pred", str(tmp_path / "pred.txt"), "--json",
                "--out", str(tmp_path / "r.json")])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["mota"] == pytest.approx(0.75) and rep["idf1"] == pytest.approx(0.5)
    assert rep["hota"] == pytest.approx(np.sqrt(0.5)) and rep["num_switches"] == 1
    assert json.loads((tmp_path / "r.json").read_text()) == rep
    rc = _main(["eval", "track", "--gt", str(tmp_path / "gt.txt"), "--pred", str(tmp_path / "pred.txt"),
                "--similarity", "iou"])
    assert rc == 0 and "MOTA 0.7500" in capsys.readouterr().out


def test_eval_track_bad_input_is_one_line_and_status_2(tmp_path, capsys):
    assert _main(["eval", "track", "--gt", str(tmp_path / "nope.txt"), "--pred", str(tmp_path / "nope.txt")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert _main(["eval", "track"]) == 2
    (tmp_path / "bad.txt").write_text("0 1 Car\n")
    assert _main(["eval", "track", "--gt", str(tmp_path / "bad.txt"), "--pred", str(tmp_path / "bad.txt")]) == 2
    assert "bad.txt:1" in capsys.readouterr().err


def test_synthetic_clip(tmp_path, capsys):
    rc = _main(["eval", "track", "--synthetic", "--frames", "60", "--json", "--dump", str(tmp_path)])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["synthetic"]["frames"] == 60 and rep["mota"] > 0.9
    assert {p.name for p in tmp_path.iterdir()} == {"gt.txt", "pred.txt", "poses.txt"}
    rc = _main(["eval", "track", "--gt", str(tmp_path / "gt.txt"), "--pred", str(tmp_path / "pred.txt"), "--json"])
    assert rc == 0 and json.loads(capsys.readouterr().out)["mota"] == pytest.approx(rep["mota"])


def test_registered_in_permo():
    args = build_permo_parser().parse_args(["eval", "track", "--synthetic"])
    assert args.func is eval_cli.run
