"""What the README's quick-start and results commands write inside the checkout is git-ignored."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

OUTPUTS = ("out/demo/scene.usd", "out/demo/report.json", "scene.usd", "scene_assets/track_1.glb", "report.json",
           "scene.rrd", "result.json", "result.txt", "overlay.png", "dash.usd", "dash.json", "dash_assets/track_1.usd",
           "pred/000008.json", "pred/label_2/000008.txt", "basis_all.npz", "build_report.json", "aligned.npz")


def test_quick_start_outputs_are_ignored():
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    r = subprocess.run(["git", "check-ignore", "--no-index", *OUTPUTS], cwd=ROOT, capture_output=True, text=True,
                       check=False)
    ignored = set(r.stdout.split())
    assert ignored == set(OUTPUTS), sorted(set(OUTPUTS) - ignored)
    # ... and the project's own files are not.
    r = subprocess.run(["git", "check-ignore", "--no-index", "README.md", "perceive/data/dense_v3.pt", "Makefile"],
                       cwd=ROOT, capture_output=True, text=True, check=False)
    assert r.stdout.strip() == ""
