"""``permo bench perceive-folder``: the start-up / per-frame split, its inputs checked up front, and a
real run on tiny images."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from benchmarks.pipeline.perceive_bench import Run, startup_and_per_frame
from tests.cli_probe import assert_one_line_exit_2, run


def test_split_needs_no_equal_frames():
    # S = 2.5 s start-up; the N frames cost 4 s together, however unevenly.
    one = Run(frames=10, cpu_s=6.5, wall_s=9.0, load_before=1.0)
    two = Run(frames=20, cpu_s=10.5, wall_s=15.0, load_before=1.0)
    s, f = startup_and_per_frame(one, two)
    assert s == pytest.approx(2.5) and f == pytest.approx(0.4)
    with pytest.raises(ValueError):
        startup_and_per_frame(one, Run(frames=15, cpu_s=9.0, wall_s=1.0, load_before=1.0))


@pytest.mark.parametrize("case", ["not a folder", "empty folder", "no intrinsics", "frames 0", "repeats 0",
                                  "name clash"])
def test_bad_inputs_are_one_line_before_any_run(tmp_path, case):
    images = tmp_path / "images"
    images.mkdir()
    if case != "empty folder":
        cv2.imwrite(str(images / "a.png"), np.full((48, 64, 3), 90, np.uint8))
    if case == "name clash":
        cv2.imwrite(str(images / "a_again.png"), np.full((48, 64, 3), 90, np.uint8))
    args = {"not a folder": ["--images", str(images / "a.png")],
            "empty folder": ["--images", str(images)],
            "no intrinsics": ["--images", str(images), "--intrinsics", str(tmp_path / "missing")],
            "frames 0": ["--images", str(images), "--frames", "0"],
            "repeats 0": ["--images", str(images), "--repeats", "0"],
            "name clash": ["--images", str(images)]}[case]
    r = run(["permo", "bench", "perceive-folder", *args], tmp_path)
    expected = {"not a folder": "not a folder", "empty folder": "holds no images", "no intrinsics": "does not exist",
                "frames 0": "--frames", "repeats 0": "--repeats", "name clash": "would clash"}[case]
    assert_one_line_exit_2(r, expected)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["images"]


@pytest.mark.slow
def test_runs_on_a_folder_and_splits_the_cost(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    rng = np.random.default_rng(0)
    for name in ("a", "b"):
        cv2.imwrite(str(images / f"{name}.png"), rng.integers(0, 255, (96, 160, 3), dtype=np.uint8))
    r = run(["permo", "bench", "perceive-folder", "--images", str(images), "--repeats", "1", "--json"], tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["frames"] == 2 and out["repeats"] == 1
    (one, two), = out["runs"]
    assert (one["frames"], two["frames"]) == (2, 4)
    # Loading torch and the models alone costs more than a second of CPU; a noise frame (no vehicle found)
    # far less. The per-frame figure is the difference of two processes' totals, so with frames this
    # cheap it is start-up jitter: a few ms either way on an idle machine (CI measured -2 ms), up to a
    # third of the start-up where other processes compete for the cores (thread pools spin).
    assert out["startup_cpu_s_median"] > 1.0
    assert abs(out["per_frame_cpu_s_median"]) < 0.5 * out["startup_cpu_s_median"]
    assert out["startup_cpu_s_median"] + 2 * out["per_frame_cpu_s_median"] == pytest.approx(one["cpu_s"])
    assert not list(tmp_path.glob("permo-bench-perceive-*"))  # its scratch folder is a temporary one
