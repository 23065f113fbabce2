"""Shared pieces of the bad-input and bad-output tests: run a console script as a user would, and
check the project's promise (one line on stderr, exit 2, no traceback); tiny input fixtures."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

BIN = Path(sys.executable).parent
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}  # stderr exactly as a user sees it


def run(args, cwd):
    return subprocess.run([str(BIN / args[0]), *args[1:]], cwd=cwd, capture_output=True, text=True, timeout=300,
                          env=ENV, check=False)


def listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def assert_one_line_exit_2(r, expected: str) -> None:
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr and expected in lines[0], lines[0]


@pytest.fixture
def clip(tmp_path):
    """A 3-frame 64x48 mp4."""
    path = tmp_path / "clip.mp4"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (64, 48))
    for _ in range(3):
        vw.write(np.full((48, 64, 3), 90, np.uint8))
    vw.release()
    return path


@pytest.fixture
def image(tmp_path):
    """A 64x48 grey PNG."""
    path = tmp_path / "img.png"
    cv2.imwrite(str(path), np.full((48, 64, 3), 90, np.uint8))
    return path
