"""``permo eval pose`` / ``permo eval masks``: JSON reports, and bad input -> one line, exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.metrics.masks import encode_mask
from permo_cli import evaluation as eval_cli


def test_registered_in_permo():
    from permo_cli.main import COMMANDS

    assert COMMANDS["eval"] == "permo_cli.evaluation"
    assert {"pose": "permo_cli.evaluation.pose", "masks": "permo_cli.evaluation.masks"}.items() <= \
        eval_cli.EVAL_COMMANDS.items()


def write_apollo(folder, cars_per_image):
    folder.mkdir()
    for name, cars in cars_per_image.items():
        (folder / f"{name}.json").write_text(json.dumps(cars))


def test_pose_apollo_json_report(permo_eval, tmp_path, capsys):
    gt = {"im0": [{"car_id": 3, "pose": [0.0, 0.2, 0.0, 1.0, 1.5, 12.0], "area": 5000},
                  {"car_id": 5, "pose": [0.0, -1.0, 0.0, -4.0, 1.6, 30.0], "area": 900}],
          "im1": []}
    pred = {"im0": [{**c, "score": 0.9 - 0.1 * i} for i, c in enumerate(gt["im0"])], "im1": []}
    pred["im0"][1]["pose"] = [0.0, -1.0, 0.0, -2.85, 1.6, 30.0]  # 1.15 m off: c0..c5 only
    write_apollo(tmp_path / "gt", gt)
    write_apollo(tmp_path / "pred", pred)
    out = tmp_path / "report.json"
    rc = permo_eval(["pose", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"), "--json",
                     "--out", str(out)])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep == json.loads(out.read_text())
    assert rep["format"] == "apollo" and rep["levels"] == "paper" and "30..3" in rep["rotation_thresholds"]
    # Abs: car 2 passes c0..c5 -> 100 there, 1 of 2 found with precision 1 at c6..c9 -> 51/101
    half = 51 / 101 * 100
    assert rep["a3dp_abs"]["ap"] == pytest.approx([100.0] * 6 + [half] * 4)
    assert rep["a3dp_abs"]["c-l"] == pytest.approx(100.0) and rep["a3dp_abs"]["c-s"] == pytest.approx(100.0)
    # Rel: 1.15 / 30 = 0.038 passes 0.10 .. 0.04 (c0..c6)
    assert rep["a3dp_rel"]["ap"] == pytest.approx([100.0] * 7 + [half] * 3)
    rc = permo_eval(["pose", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"), "--levels", "official"])
    text = capsys.readouterr().out
    assert rc == 0 and "A3DP-Abs: mean" in text and "50..5" in text


def test_pose_apollo_meshes_and_shape_errors(permo_eval, tmp_path, capsys):
    import trimesh

    box = trimesh.creation.box(extents=(1.8, 1.5, 4.5))  # ApolloCar3D axes: x right, y down, z forward
    models = tmp_path / "models"
    models.mkdir()
    (models / "4.json").write_text(json.dumps({"vertices": box.vertices.tolist(),
                                               "faces": (box.faces + 1).tolist()}))  # 1-based like ApolloCar3D
    bigger = box.vertices * [1.1, 1.0, 1.0]
    write_apollo(tmp_path / "gt", {"a": [{"car_id": 4, "pose": [0, 0, 0, 0, 1.5, 10.0]}]})
    write_apollo(tmp_path / "pred", {"a": [{"mesh": {"vertices": bigger.tolist(), "faces": box.faces.tolist()},
                                            "pose": [0, 0, 0, 0, 1.5, 10.0], "score": 0.8}]})
    rc = permo_eval(["pose", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"),
                     "--car-models", str(models), "--size", "64", "--json"])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["a3dp_abs"]["c-l"] == pytest.approx(100.0)
    assert rep["shape_whl_c0_matches"]["mean_abs_m"]["width"] == pytest.approx(0.18)
    assert rep["shape_whl_c0_matches"]["mean_abs_m"]["length"] == pytest.approx(0.0)


def test_pose_kitti_report(permo_eval, tmp_path, capsys):
    (tmp_path / "gt").mkdir()
    (tmp_path / "pred").mkdir()
    line = "Car 0.00 0 0.20 100.00 100.00 200.00 160.00 1.50 1.80 4.00 0.00 1.60 20.00 0.20"
    (tmp_path / "gt" / "000000.txt").write_text(line + "\n")
    (tmp_path / "pred" / "000000.txt").write_text(line + " 0.9\n")
    rc = permo_eval(["pose", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"), "--json",
                     "--kitti-sampling", "interp"])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["format"] == "kitti" and rep["sampling"] == "interp"
    assert {e["ap3d_r40"] for e in rep["entries"]} == {100.0}
    assert rep["shape_whl_car_iou3d_0.5"]["count"] == 1


@pytest.mark.parametrize("case", ["missing_pred_file", "bad_json", "bad_pose", "no_gt_dir", "kitti_no_score"])
def test_bad_input_is_one_line_exit_2(permo_eval, tmp_path, capsys, case):
    gt, pred = tmp_path / "gt", tmp_path / "pred"
    write_apollo(gt, {"a": [{"car_id": 1, "pose": [0, 0, 0, 0, 0, 10]}], "b": []})
    pred.mkdir()
    (pred / "a.json").write_text(json.dumps([{"car_id": 1, "pose": [0, 0, 0, 0, 0, 10], "score": 1}]))
    if case != "missing_pred_file":
        (pred / "b.json").write_text("[]")
    if case == "bad_json":
        (pred / "a.json").write_text("[{")
    if case == "bad_pose":
        (pred / "a.json").write_text(json.dumps([{"car_id": 1, "pose": [0, 0, 10], "score": 1}]))
    if case == "no_gt_dir":
        gt = tmp_path / "nowhere"
    if case == "kitti_no_score":
        gt, pred = tmp_path / "kgt", tmp_path / "kpred"
        gt.mkdir()
        pred.mkdir()
        line = "Car 0.00 0 0.20 100.00 100.00 200.00 160.00 1.50 1.80 4.00 0.00 1.60 20.00 0.20\n"
        (gt / "000000.txt").write_text(line)
        (pred / "000000.txt").write_text(line)
    rc = permo_eval(["pose", "--pred", str(pred), "--gt", str(gt)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("permo eval: error: ") and err.count("\n") == 1


def test_masks_command(permo_eval, tmp_path, capsys):
    m = np.zeros((16, 16), bool)
    m[2:10, 3:12] = True
    gt = {"images": [{"id": 1, "height": 16, "width": 16}], "categories": [{"id": 1, "name": "car"}],
          "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "segmentation": encode_mask(m),
                           "area": float(m.sum()), "bbox": [3, 2, 9, 8], "iscrowd": 0}]}
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "dt.json").write_text(json.dumps([{"image_id": 1, "category_id": 1,
                                                   "segmentation": encode_mask(m), "score": 0.5}]))
    assert permo_eval(["masks", "--gt", str(tmp_path / "gt.json"), "--pred", str(tmp_path / "dt.json"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["mAP"] == pytest.approx(100.0)
    assert permo_eval(["masks", "--gt", str(tmp_path / "gt.json"), "--pred", str(tmp_path / "none.json")]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_texture_fusion_options_are_parsed_into_the_fusion_config():
    from permo_cli.evaluation.texture import fusion_config

    assert fusion_config([]) is None
    cfg = fusion_config(["deshade=true", "specular-ratio=1.5", "sharpness_power=1", "joint_exposure=0"])
    assert cfg.deshade and cfg.specular_ratio == 1.5 and cfg.sharpness_power == 1.0 and not cfg.joint_exposure
    assert fusion_config(["highlight_ratio=none"]).highlight_ratio is None


@pytest.mark.parametrize("opt", ["nonsense=1", "deshade=maybe", "sharpness_power=nan", "blur_ratio=-1", "deshade"])
def test_bad_texture_fusion_option_is_one_line_exit_2(permo_eval, tmp_path, capsys, opt):
    clip = tmp_path / "clip"
    clip.mkdir()
    rc = permo_eval(["texture", "--video", str(clip), "--holdout-views", "--fusion", opt])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("permo eval: error: ") and err.count("\n") == 1 and "--fusion" in err


def test_relit_needs_holdout_views(permo_eval, tmp_path, capsys):
    clip = tmp_path / "clip"
    clip.mkdir()
    assert permo_eval(["texture", "--video", str(clip), "--relit"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--relit need --holdout-views" in err
