"""``permo template`` subcommands."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from core.types import PART_NAMES, VEHICLE_TYPES
from permo_cli.main import COMMANDS, permo_main


def test_registered():
    assert COMMANDS["template"] == "permo_cli.template"


def test_info_json_in_a_fresh_process():
    out = subprocess.run([sys.executable, "-m", "permo_cli.main", "template", "info", "--json"],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    d = json.loads(out)
    assert [p["name"] for p in d["parts"]] == list(PART_NAMES)
    assert sum(p["faces"] for p in d["parts"]) == d["faces"]
    assert all(p["vertices"] > 0 and p["faces"] > 0 for p in d["parts"])
    assert d["vertices"] == 2336 and d["faces"] == 4652
    assert d["components"][0]["name"] == "body" and len(d["components"]) == 5
    ev = d["explained_variance"]
    assert ev["r"] == len(ev["ratio"]) and ev["cumulative"] >= 0.98
    assert [t["name"] for t in d["types"]] == list(VEHICLE_TYPES)
    assert d["keypoints"]["count"] >= 40


def test_info_text(capsys):
    assert permo_main(["template", "info"]) == 0
    out = capsys.readouterr().out
    assert "left_doors" in out and "held-out reconstruction error" in out


def test_bad_basis_file_is_an_input_error(tmp_path, capsys):
    bad = tmp_path / "b.npz"
    bad.write_text("x")
    assert permo_main(["template", "info", "--basis", str(bad)]) == 2
    assert "not a readable" in capsys.readouterr().err
    assert permo_main(["template", "info", "--basis", str(tmp_path / "nope.npz")]) == 2


def test_render_writes_the_pca_figure_and_atlas(tmp_path):
    import cv2

    out = tmp_path / "r"
    assert permo_main(["template", "render", "--out", str(out), "--size", "160x120", "-q"]) == 0
    names = {p.name for p in out.iterdir()}
    expect = {"mean.png", "pca_grid.png", "uv_atlas_parts.png", "uv_atlas_prior.png", "part_legend.png"}
    expect |= {f"pc{k}_{s}.png" for k in (1, 2, 3) for s in ("minus2sd", "plus2sd")}
    assert expect <= names
    img = cv2.imread(str(out / "mean.png"))
    assert img.shape == (120, 320, 3)
    assert (img < 250).any()  # something was drawn
    grid = cv2.imread(str(out / "pca_grid.png"))
    assert grid.shape == (360, 960, 3)
    # +2 sd and -2 sd of PC1 differ.
    a = cv2.imread(str(out / "pc1_plus2sd.png")).astype(int)
    b = cv2.imread(str(out / "pc1_minus2sd.png")).astype(int)
    assert np.abs(a - b).mean() > 1


def test_build_basis_command(tmp_path):
    out = tmp_path / "small.npz"
    assert permo_main(["template", "build-basis", "--out", str(out), "--per-type", "6", "--variance", "0.98",
                       "-q"]) == 0
    from perceive.vehicle_model.basis import load_basis

    b = load_basis(out)
    assert b.info["num_library"] == 42 and b.explained_variance_ratio.sum() >= 0.98
    assert permo_main(["template", "build-basis", "--out", str(out), "--per-type", "1"]) == 2
