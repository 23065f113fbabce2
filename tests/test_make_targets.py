"""`make demo` / `make test` set up only what is missing: the venv and the pinned installs run once and
again only when pyproject.toml changes; `make test` fails when pytest collects nothing.

The Makefile runs against stand-ins for python3 and pip that record what they are asked, so the test
checks the real recipes and stamps without installing anything.
"""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# `python3 -m venv DIR` stand-in: makes DIR/bin/pip (logs its arguments) and DIR/bin/python (runs
# pytest as the log says: exit status from $PYTEST_RC).
FAKE_PYTHON = """#!/bin/sh
[ "$1" = "-m" ] && [ "$2" = "venv" ] || exit 9
mkdir -p "$3/bin"
printf '#!/bin/sh\\necho "pip $*" >> "$MAKE_LOG"\\n' > "$3/bin/pip"
printf '#!/bin/sh\\necho "python $*" >> "$MAKE_LOG"\\nexit ${PYTEST_RC:-0}\\n' > "$3/bin/python"
chmod +x "$3/bin/pip" "$3/bin/python"
echo "venv $3" >> "$MAKE_LOG"
"""


@pytest.fixture
def project(tmp_path):
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    shutil.copy(ROOT / "Makefile", tmp_path / "Makefile")
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    fake = tmp_path / "fake-python3"
    fake.write_text(FAKE_PYTHON)
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    log = tmp_path / "make.log"
    log.touch()

    def make(*targets, rc_env=None, dry=False):
        env = {**os.environ, "MAKE_LOG": str(log), **(rc_env or {})}
        args = ["make", "-s", *(["-n"] if dry else []), *targets, f"PYTHON={fake}", "VENV=venv", "APT_PACKAGES="]
        return subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)

    return tmp_path, make, log


def test_setup_installs_once_and_again_when_pyproject_changes(project):
    root, make, log = project
    r = make("setup")
    assert r.returncode == 0, r.stderr
    first = log.read_text().splitlines()
    # torch first and pinned (an unpinned torch pulled in by the project would be the CUDA build);
    # what follows (-e .[dev,batch], then --no-deps extras such as trackeval) is the README's order.
    assert first[:3] == ["venv venv", "pip install torch==2.13.0", "pip install -e .[dev,batch]"]
    assert all(line.startswith("pip install --no-deps ") for line in first[3:])
    # Done: a second run and a dry run do nothing heavy.
    assert make("setup").returncode == 0
    assert log.read_text().splitlines() == first
    dry = make("setup", dry=True).stdout
    assert "pip" not in dry and "venv" not in dry
    # A changed dependency list re-installs (into the same venv).
    (root / "pyproject.toml").write_text((root / "pyproject.toml").read_text() + "\n# changed\n")
    assert make("setup").returncode == 0
    assert log.read_text().splitlines()[len(first):] == first[1:]
    assert len(list((root / "venv").glob(".permo-installed-*"))) == 1


def test_make_test_installs_bpy_once_and_fails_on_no_tests(project):
    _, make, log = project
    r = make("test")
    assert r.returncode == 0, r.stderr
    lines = log.read_text().splitlines()
    assert "pip install --no-deps bpy==5.0.1" in lines and lines[-1].startswith("python -m pytest -q")
    n = len(lines)
    assert make("test").returncode == 0
    assert log.read_text().splitlines()[n:] == [lines[-1]]  # only pytest ran again
    # pytest's exit 5 (no tests collected) is a failure, other codes pass through.
    r = make("test", rc_env={"PYTEST_RC": "5"})
    assert r.returncode != 0 and "collected no tests" in r.stderr
    assert make("test", rc_env={"PYTEST_RC": "1"}).returncode != 0


def test_make_test_without_blender_skips_bpy(project):
    root, _, _ = project
    r = subprocess.run(["make", "-s", "-n", "test", "BLENDER=0", "VENV=venv", "APT_PACKAGES="], cwd=root,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "bpy" not in r.stdout and "pytest" in r.stdout


def test_ci_runs_make_test():
    commands = [line.split() for line in (ROOT / ".ci" / "run").read_text().splitlines()
                if line.strip() and not line.lstrip().startswith("#")]
    assert ["exec", "make", "test"] in commands or ["make", "test"] in commands
