"""The command-line error boundary: every bad input gives one line on stderr, exit 2, no outputs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.cli_probe import BIN


def run(args, cwd):
    exe = BIN / args[0]
    cmd = [str(exe), *args[1:]] if exe.exists() else [sys.executable, "-m", "permo_cli.main", *args[1:]]
    return subprocess.run(cmd, check=False, cwd=cwd, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})


def listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.fixture
def clip(tmp_path):
    path = tmp_path / "clip.mp4"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (64, 48))
    for _ in range(3):
        vw.write(np.zeros((48, 64, 3), np.uint8))
    vw.release()
    return path


def test_help_lists_commands(tmp_path):
    r = run(["permo-capture", "--help"], tmp_path)
    assert r.returncode == 0 and "--out" in r.stdout and "--intrinsics" in r.stdout
    r = run(["permo", "--help"], tmp_path)
    assert r.returncode == 0 and "probe" in r.stdout


def bad_case(kind, tmp_path, clip):
    """Returns (argv, expected text in the message)."""
    if kind == "missing":
        return ["permo-capture", "missing.mp4", "--out", "x.usd"], "missing.mp4 does not exist"
    if kind == "not_video":
        (tmp_path / "notes.mp4").write_text("plain text\n" * 50)
        return ["permo-capture", "notes.mp4", "--out", "x.usd"], "not a video"
    if kind == "empty_video":
        (tmp_path / "empty.mp4").write_bytes(b"")
        return ["permo-capture", "empty.mp4", "--out", "x.usd"], "empty"
    if kind == "calib_without_p2":
        (tmp_path / "calib.txt").write_text("P0: 1 0 0 0 0 1 0 0 0 0 1 0\n")
        return ["permo-capture", str(clip), "--intrinsics", "calib.txt", "--out", "x.usd"], "no P2"
    if kind == "malformed_json":
        (tmp_path / "cam.json").write_text("{fx: 1")
        return ["permo-capture", str(clip), "--intrinsics", "cam.json", "--out", "x.usd"], "not valid JSON"
    if kind == "unwritable_out":
        (tmp_path / "afile").write_text("x")
        return ["permo-capture", str(clip), "--out", "afile/sub/x.usd"], "cannot create output folder"
    if kind == "bad_suffix":
        return ["permo-capture", str(clip), "--out", "x.abc"], "unknown scene format"
    if kind == "bad_second_out":
        return ["permo-capture", str(clip), "--out", "x.usd", "--out", "x.fbx"], "unknown scene format"
    if kind == "same_out_twice":
        return ["permo-capture", str(clip), "--out", "x.usd", "--out", "./x.usd"], "given twice"
    if kind == "capture_file_exists":
        (tmp_path / "x.permo.json").write_text("{}")
        return ["permo-capture", str(clip), "--out", "x.usd", "--out", "y.glb"], "x.permo.json exists"
    if kind == "road_beside_the_scenario_exists":
        (tmp_path / "x.xodr").write_text("<OpenDRIVE/>")
        return ["permo-capture", str(clip), "--out", "x.xosc"], "x.xodr exists"
    if kind == "txt_first_assets_exist":
        (tmp_path / "t_assets").mkdir()
        (tmp_path / "t_assets" / "track_1.glb").write_bytes(b"old")
        return ["permo-capture", str(clip), "--out", "t.txt"], "already holds vehicle assets"
    if kind == "no_input":
        return ["permo-capture", "--out", "x.usd"], "no input given"
    if kind == "bad_pitch":
        return ["permo-capture", str(clip), "--camera-pitch", "60", "--out", "x.usd"], "--camera-pitch must be"
    if kind == "bad_texture_views":
        return ["permo-capture", str(clip), "--texture-views", "-1", "--out", "x.usd"], "--texture-views must be"
    if kind == "bad_calibration_frames":
        return ["permo-capture", str(clip), "--calibration-frames", "0", "--out", "x.usd"], "--calibration-frames must"
    if kind == "bad_fps":
        return ["permo-capture", str(clip), "--fps", "0", "--out", "x.usd"], "--fps must be a frame rate"
    if kind == "bad_fps_nan":
        return ["permo-capture", str(clip), "--fps", "nan", "--out", "x.usd"], "--fps must be a frame rate"
    if kind == "bad_fps_huge":
        return ["permo-capture", str(clip), "--fps", "1e6", "--out", "x.usd"], "--fps must be a frame rate"
    if kind == "probe_missing":
        return ["permo", "probe", "nothing.avi"], "does not exist"
    raise AssertionError(kind)


CASES = ["missing", "not_video", "empty_video", "calib_without_p2", "malformed_json", "unwritable_out",
         "bad_suffix", "bad_second_out", "same_out_twice", "capture_file_exists", "road_beside_the_scenario_exists",
         "txt_first_assets_exist", "no_input", "bad_pitch", "bad_texture_views", "bad_calibration_frames",
         "bad_fps", "bad_fps_nan", "bad_fps_huge", "probe_missing"]


@pytest.mark.parametrize("kind", CASES)
def test_bad_input_exits_2_with_one_line(tmp_path, clip, kind):
    argv, expected = bad_case(kind, tmp_path, clip)
    before = listing(tmp_path)
    r = run(argv, tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr and expected in lines[0]
    assert listing(tmp_path) == before, "a failed command must not leave files behind"


def test_probe_reports_the_clip(tmp_path, clip):
    r = run(["permo", "probe", str(clip), "--fov", "90", "--json", "--decode"], tmp_path)
    assert r.returncode == 0, r.stderr
    import json

    info = json.loads(r.stdout)
    assert info["frame_count"] == 3 and info["decoded"] == 3 and info["intrinsics"]["fx"] == pytest.approx(32)


def test_fps_overrides_the_rate_the_frames_are_timed_with(tmp_path, clip):
    from permo_cli.capture import build_parser
    from scenes.capture_run import open_input

    def times(*extra):
        args = build_parser().parse_args([str(clip), "--out", str(tmp_path / "x.usd"), "--fov", "90", *extra])
        _, reader, _ = open_input(args)
        return reader.info.fps, [t for _, t, _ in reader]

    assert times() == (10.0, pytest.approx([0.0, 0.1, 0.2]))
    assert times("--fps", "2") == (2.0, pytest.approx([0.0, 0.5, 1.0]))
