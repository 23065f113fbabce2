"""Shared pieces of the bad-input and bad-output tests: run a console script as a user would, and
check the project's promise (one line on stderr, exit 2, no traceback); tiny input fixtures."""

from __future__ import annotations

import atexit
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _console_scripts() -> Path:
    """The console scripts of pyproject.toml's [project.scripts] for the checkout under test, as pip
    writes them (this interpreter, the entry function), with the checkout first on the path: an
    installed copy's scripts may predate a moved entry point."""
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    folder = Path(tempfile.mkdtemp(prefix="permo-bin-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    for name, target in scripts.items():
        module, func = target.split(":")
        path = folder / name
        path.write_text(f"#!{sys.executable}\nimport sys\nsys.path.insert(0, {str(REPO)!r})\n"
                        f"from {module} import {func}\n"
                        # The guard matters: spawned workers (the demo render) import this file as
                        # __mp_main__, and without it each would run the command again.
                        f"if __name__ == '__main__':\n    sys.exit({func}())\n")
        path.chmod(0o755)
    return folder


BIN = _console_scripts()
"""Where ``permo`` and ``permo-capture`` of this checkout are."""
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


@pytest.fixture
def permo_eval():
    """Run ``permo eval ...`` in-process through permo's own parser (only the eval tree is built) and
    error boundary; returns the exit status."""
    from permo_cli.common import run_command
    from permo_cli.main import build_permo_parser

    def run_eval(argv: list[str]) -> int:
        args = build_permo_parser("eval").parse_args(["eval", *argv])
        return run_command("permo eval", args.func, args)

    return run_eval
