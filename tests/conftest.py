"""Shared fixtures: the location of ../shared/testdata and a skip when it is absent."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

# A test run started in the background by a non-interactive shell inherits SIGINT ignored, and every
# process the interrupt tests start would inherit that too; those tests send SIGINT as Ctrl-C would.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# The tiny `clip` / `image` input fixtures of the bad-input and bad-output tests (a test module's own
# fixture of the same name takes precedence).
pytest_plugins = ["tests.cli_probe"]

REPO = Path(__file__).resolve().parents[1]
TESTDATA = Path(os.environ.get("PERMO_TESTDATA", REPO.parent / "shared" / "testdata"))


@pytest.fixture(scope="session")
def testdata() -> Path:
    """Path of the shared real test data; tests using it skip with a reason where it is absent."""
    if not TESTDATA.is_dir():
        pytest.skip(f"external test data not found at {TESTDATA} (set PERMO_TESTDATA or check out ../shared)")
    return TESTDATA


@pytest.fixture(scope="session")
def demo_capture(tmp_path_factory) -> Path:
    """A folder holding one `permo-capture --demo` run (scene.usd, scene.permo.json, scene_assets/,
    report.json), made once per test session for the slow tests that need a real capture."""
    import subprocess

    from tests.cli_probe import BIN

    out = tmp_path_factory.mktemp("demo_capture")
    r = subprocess.run([str(BIN / "permo-capture"), "--demo", "--out", str(out / "scene.usd"),
                        "--report", str(out / "report.json"), "-q"], capture_output=True, text=True, timeout=1800, check=False)
    assert r.returncode == 0, r.stderr[-3000:]
    return out
