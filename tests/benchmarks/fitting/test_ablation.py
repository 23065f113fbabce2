"""The issue-14 fitting ablation: the ladder and toggles of benchmarks.fitting.ablation, and the
``permo eval pose --ablation`` / ``permo eval fit --ablation`` drivers on tiny generated frames."""

from __future__ import annotations

import dataclasses
import json

import pytest

from benchmarks.fitting.ablation import SWITCHES, variants
from core.errors import InputError
from perceive.fitting.config import PRESETS, FitConfig


def _changed(a: dict, b: dict) -> set[str]:
    return {k for k in a if a[k] != b[k]}


def test_kitti_ladder_climbs_one_switch_at_a_time_to_the_default():
    rows = variants("kitti")
    ladder = [r for r in rows if r.kind == "ladder"]
    toggles = [r for r in rows if r.kind == "toggle"]
    assert len(ladder) == len(SWITCHES) + 1 and len(toggles) == len(SWITCHES)
    base = ladder[0]
    # The baseline is the fitting before issue 14: every step off.
    cfg = base.fit_config(FitConfig())
    assert (not cfg.tight_boxes and cfg.lambda_box == 0 and not cfg.yaw_hypotheses and cfg.size_source is None
            and cfg.score_mode == "legacy" and cfg.ground_pitch_sigma_rad == 0 and not base.sanity)
    for prev, cur, sw in zip(ladder, ladder[1:], SWITCHES):
        assert set(sw.off) == _changed(prev.settings, cur.settings), cur.name
    # The last rung is what permo perceive runs on a KITTI frame: the default FitConfig with the KITTI prior.
    default = FitConfig(size_source="kitti")
    assert ladder[-1].fit_config(FitConfig()) == default and ladder[-1].sanity
    assert ladder[-1].name.endswith("= default")
    for t, sw in zip(toggles, SWITCHES):
        assert _changed(ladder[-1].settings, t.settings) == set(sw.off) and "without" in t.name


def test_synthetic_ladder_leaves_the_size_prior_to_a_toggle():
    keys = ["tight_boxes", "size_prior", "ground_contact", "box_term", "yaw_hypotheses", "score"]
    rows = variants("model", keys, default_off=("size_prior",))
    ladder = [r for r in rows if r.kind == "ladder"]
    assert len(ladder) == len(keys) and all("sanity" not in r.settings for r in rows)
    assert ladder[-1].fit_config(PRESETS["lm"]) == PRESETS["lm"]  # eval fit's default: no size prior
    with_prior = [r for r in rows if r.name == "default with metric size prior"]
    assert len(with_prior) == 1 and with_prior[0].fit_config(PRESETS["lm"]) == dataclasses.replace(
        PRESETS["lm"], size_source="model")
    with pytest.raises(ValueError):
        variants("kitti", ["no_such_step"])


def test_kitti_plane_file_in_the_camera_2_frame(tmp_path):
    import numpy as np

    from benchmarks.fitting.ablation import read_kitti_plane
    from core.road import ground_plane

    f = tmp_path / "p.txt"
    # The level road 1.65 m below the camera, as KITTI writes it (normal up: -y).
    f.write_text("# Matrix\nWIDTH 4\nHEIGHT 1\n0.0 -1.0 0.0 1.65\n")
    n, d = read_kitti_plane(f, np.zeros(3))
    n0, d0 = ground_plane(1.65)
    assert np.allclose(n, n0) and d == pytest.approx(d0)
    # A tilted plane with the normal written pointing down, and camera 2 offset from camera 0:
    # a point on the plane in the rectified frame stays on it after the offset.
    a = np.array([0.03, 0.999, -0.02])
    f.write_text(" ".join(str(v) for v in (*a, -1.7)) + "\n")
    off = np.array([0.06, -0.001, 0.003])
    n, d = read_kitti_plane(f, off)
    X = np.array([2.0, 0.0, 20.0])
    X[1] = (1.7 - a[0] * X[0] - a[2] * X[2]) / a[1]
    assert n[1] < 0 and n @ (X + off) + d == pytest.approx(0.0, abs=1e-9)
    f.write_text("0 0 0\n")
    with pytest.raises(InputError):
        read_kitti_plane(f, off)


@pytest.fixture(scope="module")
def tiny_kitti(tmp_path_factory):
    """Two rendered frames in KITTI layout (image_2, calib, label_2) at a quarter of KITTI's size."""
    from permo_cli.main import permo_main

    d = tmp_path_factory.mktemp("abl")
    cam = d / "small.json"
    cam.write_text(json.dumps({"fx": 180.4, "fy": 180.4, "cx": 152.4, "cy": 43.2, "width": 310, "height": 94}))
    out = d / "ds"
    assert permo_main(["synth", "images", "--out", str(out), "--count", "2", "--seed", "4", "--camera", str(cam),
                       "--workers", "1", "-q"]) == 0
    return out


@pytest.mark.slow
def test_kitti_ablation_default_row_is_what_perceive_and_eval_pose_give(permo_eval, tiny_kitti, tmp_path, capsys):
    from permo_cli.main import permo_main

    rc = permo_eval(["pose", "--ablation", str(tiny_kitti), "--detector", "gt", "--kitti-sampling", "interp",
                     "--json", "-q"])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    rows = {r["step"]: r for r in rep["rows"]}
    assert rep["frames"] == 2 and len(rows) == 2 * len(SWITCHES) + 1
    default = next(r for r in rep["rows"] if r["step"].endswith("= default"))
    # The same frames through the user's commands: permo perceive, then eval pose.
    pred = tmp_path / "pred"
    for s in ("000000", "000001"):
        assert permo_main(["perceive", str(tiny_kitti / "image_2" / f"{s}.png"), "--intrinsics",
                           str(tiny_kitti / "calib" / f"{s}.txt"), "--detector", "gt", "--labels",
                           str(tiny_kitti / "label_2"), "--out", str(tmp_path / f"{s}.json"), "--kitti",
                           str(pred / f"{s}.txt"), "-q"]) == 0
    capsys.readouterr()
    assert permo_eval(["pose", "--pred", str(pred), "--gt", str(tiny_kitti / "label_2"), "--kitti",
                       "--kitti-sampling", "interp", "--json"]) == 0
    ref = json.loads(capsys.readouterr().out)
    e = {(x["iou"], x["difficulty"]): x for x in ref["entries"] if x["class_name"] == "Car"}
    for iou in (0.5, 0.7):
        assert default[f"ap3d_{iou}"] == pytest.approx(e[(iou, "moderate")]["ap3d_r40"])
        assert default[f"aos_{iou}"] == pytest.approx(e[(iou, "moderate")]["aos_r40"])
    assert default["recall_2d_all"] == pytest.approx(ref["diagnostics_car"]["all"]["recall_2d"])
    assert default["median_depth_error_pct"] == pytest.approx(ref["diagnostics_car"]["moderate"]["median_depth_error_pct"])
    # The steps change the fit: the baseline's boxes are the detector's, not the tight ones.
    base = rep["rows"][0]
    assert base["settings"]["tight_boxes"] is False and default["settings"]["tight_boxes"] is True
    assert any(base[k] != default[k] for k in ("median_depth_error_pct", "median_height_error_pct", "aos_0.5"))


@pytest.mark.slow
def test_fit_ablation_default_row_is_the_plain_preset(permo_eval, tiny_kitti, capsys):
    common = ["fit", "--data", str(tiny_kitti), "--dense", "gt", "--max-images", "1", "--min-visible-px", "100",
              "--views", "4", "--json"]
    assert permo_eval([*common, "--ablation"]) == 0
    rep = json.loads(capsys.readouterr().out)
    steps = [r["step"] for r in rep["ablation"]]
    assert len(steps) == 12 and steps[0].startswith("baseline") and rep["ablation_preset"] == "lm"
    default = next(r for r in rep["ablation"] if r["step"].endswith("= default"))
    assert permo_eval([*common, "--presets", "lm"]) == 0
    plain = json.loads(capsys.readouterr().out)["presets"]["lm"]
    assert default["a3dp_abs"] == pytest.approx(plain["a3dp_abs"])
    assert default["whl_error_pct"] == pytest.approx(plain["whl_error_pct"])
    prior = next(r for r in rep["ablation"] if r["step"] == "default with metric size prior")
    assert prior["whl_error_pct"] != pytest.approx(default["whl_error_pct"])


@pytest.mark.parametrize("case", ["with_pred", "no_dir", "no_calib", "no_planes", "no_pred_no_ablation",
                                  "two_presets"])
def test_ablation_bad_input_is_one_line_exit_2(permo_eval, tmp_path, capsys, case):
    root = tmp_path / "k"
    for sub in ("image_2", "calib", "label_2"):
        (root / sub).mkdir(parents=True)
    (root / "label_2" / "000000.txt").write_text("Car 0 0 0 1 1 20 20 1.5 1.6 3.9 0 1.6 20 0\n")
    (root / "image_2" / "000000.png").write_bytes(b"")
    (root / "calib" / "000000.txt").write_text("")
    argv = ["pose", "--ablation", str(root)]
    if case == "with_pred":
        argv += ["--pred", str(root), "--gt", str(root / "label_2")]
    if case == "no_dir":
        argv = ["pose", "--ablation", str(tmp_path / "nowhere")]
    if case == "no_calib":
        (root / "calib" / "000000.txt").unlink()
    if case == "no_planes":
        argv += ["--ground", "planes"]
    if case == "no_pred_no_ablation":
        argv = ["pose", "--gt", str(root / "label_2")]
    if case == "two_presets":
        argv = ["fit", "--data", str(root), "--ablation", "--presets", "lm,joint"]
    rc = permo_eval(argv)
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("permo eval: error: ") and err.count("\n") == 1
