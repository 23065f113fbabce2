"""permo batch: many tiny synthetic clips as one job, on a local Ray instance and in-process."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from core.errors import InputError
from scenes.batch import BatchJob, CaptureWorker, collect_videos, is_complete, run_batch, summary_table
from tests.cli_probe import BIN

HAVE_RAY = importlib.util.find_spec("ray") is not None
# Fast capture options shared by the batch and the single captures it is compared with.
OPTIONS = ["--no-texture", "--camera-height", "1.65", "--camera-pitch", "0"]
SCENE = "scene.usda"


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    """Three 4-frame clips at half the KITTI size, each with its own calib file, and a list file."""
    from core.camera import scaled
    from synth.dataset import KITTI_CAM, CameraRig
    from synth.video import VideoConfig, make_clip

    base = tmp_path_factory.mktemp("batch_clips")
    root = base / "videos"
    root.mkdir()
    cam = scaled(KITTI_CAM, KITTI_CAM.width // 2, KITTI_CAM.height // 2)
    lines = []
    for name, seed in (("clip_a", 1), ("clip_b", 2), ("clip_c", 3)):
        made = base / "renders" / name
        make_clip(made, VideoConfig(CameraRig("half", cam, 1.65, 0.0), seed, 4, 10.0, False), workers=1)
        shutil.copy(made / "video.mp4", root / f"{name}.mp4")
        shutil.copy(made / "tracking" / "calib" / "0000.txt", root / f"{name}.calib.txt")
        lines.append(f"{name}.mp4 {name}.calib.txt")
    (root / "videos.txt").write_text("# three clips, each with its intrinsics\n" + "\n".join(lines) + "\n")
    (root / "corrupt.mp4").write_bytes(os.urandom(4096))
    return root


def batch(*args, timeout=900):
    return subprocess.run([str(BIN / "permo"), "batch", *map(str, args)], check=False,
                          capture_output=True, text=True, timeout=timeout)


def outputs(folder: Path) -> dict[str, bytes]:
    """Every output file of a capture folder but the run report (which holds timings and paths)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != "report.json"}


def no_staging_left(out_dir: Path) -> bool:
    return not [p for p in out_dir.iterdir() if p.name.startswith(".")]


def test_inputs_folders_lists_and_names(clips, tmp_path):
    vids = collect_videos([str(clips / "videos.txt")])
    assert [v.name for v in vids] == ["clip_a", "clip_b", "clip_c"]
    assert all(v.intrinsics == str(clips / f"{v.name}.calib.txt") for v in vids)
    # A folder gives every video inside (sorted); a video named again is kept once.
    vids = collect_videos([str(clips), str(clips / "clip_a.mp4")])
    assert [v.name for v in vids] == ["clip_a", "clip_b", "clip_c", "corrupt"]
    assert all(v.intrinsics is None for v in vids)
    # Two inputs with one name get distinct folders, the same on every run.
    other = tmp_path / "other"
    other.mkdir()
    shutil.copy(clips / "clip_a.mp4", other / "clip_a.mp4")
    names = [v.name for v in collect_videos([str(clips / "clip_a.mp4"), str(other / "clip_a.mp4")])]
    assert len(set(names)) == 2 and all(n.startswith("clip_a-") for n in names)
    assert names == [v.name for v in collect_videos([str(clips / "clip_a.mp4"), str(other / "clip_a.mp4")])]
    # A folder of frames is one video, as for permo-capture.
    frames = collect_videos([str(clips.parent / "renders" / "clip_a" / "image_2")])
    assert [v.name for v in frames] == ["image_2"]
    bad = tmp_path / "bad.txt"
    bad.write_text("clip_a.mp4\n")
    with pytest.raises(InputError, match="bad.txt:1: .*clip_a.mp4 does not exist"):
        collect_videos([str(bad)])
    bad.write_text(f"{clips / 'clip_a.mp4'} missing.calib.txt\n")
    with pytest.raises(InputError, match="intrinsics file .*missing.calib.txt does not exist"):
        collect_videos([str(bad)])
    with pytest.raises(InputError, match="does not exist"):
        collect_videos([str(tmp_path / "nothing.mp4")])


@pytest.mark.parametrize("args, message", [
    (["--scene", "sub/scene.usd"], "--scene 'sub/scene.usd': give a file name"),
    (["--scene", "scene.obj"], "--scene 'scene.obj'"),
    (["--address", "nowhere"], "--address must be local, auto"),
    (["--camera-height", "50"], "--camera-height must be between"),
    (["--retries", "-1"], "--retries must be 0 or more"),
    (["--intrinsics", "/no/such/calib.txt"], "--intrinsics /no/such/calib.txt does not exist"),
])
def test_bad_options_fail_before_any_capture(clips, tmp_path, args, message):
    r = batch(clips / "clip_a.mp4", "--out-dir", tmp_path / "out", *args)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and message in r.stderr, r.stderr
    assert not (tmp_path / "out" / "clip_a").exists()


@pytest.mark.slow
@pytest.mark.skipif(not HAVE_RAY, reason="ray is not installed (pip install -e '.[batch]')")
def test_ray_batch_equals_single_captures_and_resumes(clips, tmp_path):
    out = tmp_path / "out"
    r = batch(clips / "videos.txt", clips / "corrupt.mp4", "--out-dir", out, "--workers", "2",
              "--scene", SCENE, *OPTIONS)
    assert r.returncode == 1, r.stderr  # one video failed; the others finished
    report = json.loads((out / "batch_report.json").read_text())
    assert report["mode"] == "ray" and report["workers"] == 2
    rows = {row["name"]: row for row in report["videos"]}
    assert [rows[n]["status"] for n in ("clip_a", "clip_b", "clip_c", "corrupt")] == ["done"] * 3 + ["failed"]
    assert "corrupt.mp4 is not a video" in rows["corrupt"]["reason"]
    assert rows["corrupt"]["attempts"] == 1  # bad input fails the same every time: not retried
    assert "corrupt" in r.stdout and "failed: " in r.stdout
    assert no_staging_left(out) and not (out / "corrupt").exists()
    for name in ("clip_a", "clip_b", "clip_c"):
        single = tmp_path / "single" / name
        s = subprocess.run([str(BIN / "permo-capture"), str(clips / f"{name}.mp4"), "--intrinsics",
                            str(clips / f"{name}.calib.txt"), "--out", str(single / SCENE), "--report",
                            str(single / "report.json"), "-q", *OPTIONS], check=False, capture_output=True, text=True,
                           timeout=600)
        assert s.returncode == 0, s.stderr
        got, want = outputs(out / name), outputs(single)
        assert sorted(got) == sorted(want) and "scene.permo.json" in got
        assert got == want, f"{name}: batch outputs differ from permo-capture's"
        text = (out / name / "report.json").read_text()
        assert ".partial" not in text and str(out / name / SCENE) in text  # where the outputs ended up
        rep = json.loads((single / "report.json").read_text())
        assert rows[name]["frames"] == rep["frames"] == 4 and rows[name]["tracks"] == len(rep["tracks"])
    # A rerun skips what is complete and tries the failed one again.
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and p.name != "batch_report.json"}
    r = batch(clips / "videos.txt", clips / "corrupt.mp4", "--out-dir", out, "--workers", "2",
              "--scene", SCENE, *OPTIONS)
    assert r.returncode == 1, r.stderr
    rerun_rows = {row["name"]: row for row in json.loads((out / "batch_report.json").read_text())["videos"]}
    again = {name: row["status"] for name, row in rerun_rows.items()}
    assert again == {"clip_a": "skipped", "clip_b": "skipped", "clip_c": "skipped", "corrupt": "failed"}
    for name in ("clip_a", "clip_b", "clip_c"):  # a skipped video keeps the time of the run that captured it
        assert rerun_rows[name]["time_s"] == rows[name]["time_s"] > 0
    assert stamps == {p: p.stat().st_mtime_ns for p in stamps}


@pytest.mark.slow
def test_in_process_batch_reports_the_corrupt_video_and_retries_failures(clips, tmp_path):
    """--workers 1 (and a machine without Ray) runs the same worker in this process."""
    import argparse
    import dataclasses

    from perceive.config import NetworkConfig
    from permo_cli.batch import batch_capture_job
    from permo_cli.capture import add_capture_options

    p = argparse.ArgumentParser()
    add_capture_options(p)
    args = p.parse_args(OPTIONS)
    args.verbose = 0
    capture = batch_capture_job(args)
    cfg = capture.config
    job = BatchJob(out_dir=tmp_path / "out", scenes=(SCENE,), capture=capture)
    videos = collect_videos([str(clips / "clip_b.mp4"), str(clips / "corrupt.mp4")])
    report = run_batch(videos, job, workers=1, retries=2)
    assert report["mode"] == "in-process"
    rows = {row["name"]: row for row in report["videos"]}
    assert rows["clip_b"]["status"] == "done" and rows["clip_b"]["frames"] == 4
    assert rows["corrupt"]["status"] == "failed" and "is not a video" in rows["corrupt"]["reason"]
    assert is_complete(job, videos[0]) and no_staging_left(job.out_dir)
    assert json.loads((job.out_dir / "batch_report.json").read_text()) == report
    table = summary_table(report)
    assert table.splitlines()[0].split() == ["video", "frames", "tracks", "coverage", "time", "status"]
    assert "1 done, 0 skipped, 1 failed" in table
    # A failure that is not bad input (here a torch device name torch does not know, past the CLI's
    # choices) is tried 1 + retries times, then reported.
    odd = dataclasses.replace(cfg, perceive=dataclasses.replace(cfg.perceive, network=NetworkConfig(device="no-such-device")))
    broken = BatchJob(out_dir=tmp_path / "broken", scenes=(SCENE,), capture=dataclasses.replace(capture, config=odd))
    report = run_batch(videos[:1], broken, workers=1, retries=2)
    row = report["videos"][0]
    assert row["status"] == "failed" and row["attempts"] == 3 and row["reason"].startswith("RuntimeError")
    assert no_staging_left(broken.out_dir) and not (broken.out_dir / "clip_b").exists()
    # One worker, one loaded model for every video of a configuration, and reusing it changes nothing.
    first = outputs(job.out_dir / "clip_b")
    worker = CaptureWorker()
    for _ in range(2):
        assert worker.capture(job, videos[0]).status == "done"
        assert outputs(job.out_dir / "clip_b") == first
    assert worker.loaded_models() == 1


@pytest.mark.slow
@pytest.mark.parametrize("workers", ["1", pytest.param("2", marks=pytest.mark.skipif(
    not HAVE_RAY, reason="ray is not installed (pip install -e '.[batch]')"))])
def test_ctrl_c_leaves_no_half_written_output(clips, tmp_path, workers):
    out = tmp_path / "out"
    proc = subprocess.Popen([str(BIN / "permo"), "batch", str(clips / "videos.txt"), "--out-dir", str(out),
                             "--workers", workers, "--scene", SCENE, *OPTIONS],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if out.is_dir() and any(p.name.endswith(".partial") for p in out.iterdir()):
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the batch ended before a capture started"
    time.sleep(1.0)  # well inside the capture of the first video(s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    assert no_staging_left(out)
    # Whatever folder is there is complete; the report is only written by a finished batch.
    job = BatchJob(out_dir=out, scenes=(SCENE,))
    for v in collect_videos([str(clips / "videos.txt")]):
        assert not (out / v.name).exists() or is_complete(job, v)
    assert not (out / "batch_report.json").exists()


def test_a_rerun_reads_the_capture_times_of_the_earlier_report(tmp_path):
    from scenes.batch import _earlier_rows

    p = tmp_path / "batch_report.json"
    assert _earlier_rows(p) == {}
    p.write_text(json.dumps({"videos": [{"name": "a", "status": "done", "time_s": 12.5, "attempts": 2},
                                        {"name": "b", "status": "failed", "time_s": 3.0, "attempts": 1},
                                        {"name": "c", "status": "skipped", "time_s": float("nan")}]}))
    # A failed row is not a capture time; a non-finite time makes the report unreadable, not a figure.
    assert _earlier_rows(p) == {}
    p.write_text(json.dumps({"videos": [{"name": "a", "status": "done", "time_s": 12.5, "attempts": 2},
                                        {"name": "b", "status": "failed", "time_s": 3.0, "attempts": 1}]}))
    assert _earlier_rows(p) == {"a": {"time_s": 12.5, "attempts": 2}}
    p.write_text("{not json")
    assert _earlier_rows(p) == {}


def test_ray_gets_a_temporary_root_short_enough_for_its_sockets(tmp_path, monkeypatch):
    """Under a deep $TMPDIR Ray's socket paths pass AF_UNIX's 107 bytes and Ray stops with an OSError;
    the batch then hands Ray one of the system's own short temporary folders."""
    import tempfile

    from scenes.batch import RAY_SOCKET_TAIL, UNIX_PATH_MAX, ray_temp_root

    monkeypatch.setattr(tempfile, "tempdir", None)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    if len(str(tmp_path)) + RAY_SOCKET_TAIL <= UNIX_PATH_MAX:
        assert ray_temp_root() is None  # short enough: Ray's own choice
    deep = tmp_path / ("t" * 60)
    deep.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", None)
    monkeypatch.setenv("TMPDIR", str(deep))
    root = ray_temp_root()
    assert root is not None and len(os.fsencode(root)) + RAY_SOCKET_TAIL <= UNIX_PATH_MAX and Path(root).is_dir()
