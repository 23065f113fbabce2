"""tools/make_pictures.py: bad arguments end with a usage error before any capture runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("argv", [["--before", "scene.usd"], ["--dashcam", "--before", "no_such_scene.usd"]])
def test_before_needs_dashcam_and_a_scene(argv, tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "make_pictures.py"), *argv, "--work", str(tmp_path)],
                       capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 2
    assert "--before needs --dashcam and an existing scene file" in r.stderr
    assert list(tmp_path.iterdir()) == []  # nothing captured or written


def test_dashcam_without_the_evaluation_data_says_where_it_looked(tmp_path):
    import os

    env = {**os.environ, "PERMO_TESTDATA": str(tmp_path / "none")}
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "make_pictures.py"), "--dashcam", "--work",
                        str(tmp_path / "w")], capture_output=True, text=True, cwd=tmp_path, timeout=120, env=env)
    assert r.returncode != 0
    assert "dashcam clip is not found" in r.stderr or "bpy is not installed" in r.stderr
