"""The quick-start demo gives the figures docs/results.md states for it (frames, tracks, estimated camera
height and pitch), within the spread stated there; the row is read from the demo block and the figures
from a fresh `permo-capture --demo` report, both by tools/readme_results.py, which generates that block."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _results_module():
    spec = importlib.util.spec_from_file_location("readme_results", ROOT / "tools" / "readme_results.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("readme_results", mod)  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_results_demo_row_is_readable():
    row = _results_module().readme_demo_row((ROOT / "docs" / "results.md").read_text())
    assert row["frames"] > 0 and row["tracks"] > 0 and 0.3 < row["height_m"] < 6.0


@pytest.mark.slow
def test_demo_report_matches_results(demo_capture):
    rr = _results_module()
    want = rr.readme_demo_row((ROOT / "docs" / "results.md").read_text())
    got = rr.demo_row(json.loads((demo_capture / "report.json").read_text()))
    msg = f"docs/results.md demo row {want} but a fresh run gives {got}: rerun tools/readme_results.py --write --only demo"
    assert got["frames"] == want["frames"], msg
    assert got["tracks"] == want["tracks"], msg
    # The row rounds to 0.01 m / 0.1 deg and states a spread; a fresh run must fall within it.
    assert abs(got["height_m"] - want["height_m"]) <= max(want["height_std_m"], 0.01) + 0.005, msg
    assert abs(got["pitch_deg"] - want["pitch_deg"]) <= max(want["pitch_std_deg"], 0.1) + 0.05, msg
