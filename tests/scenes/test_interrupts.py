"""Interrupts (issue 19, item 8): Ctrl-C and SIGTERM leave no partial output and the same command
then succeeds; a .part left by a SIGKILLed run is removed by the next; two first --demo runs at once
both succeed, and an interrupted demo render leaves nothing in the cache.

The signals are real (``os.kill``); where a test must hit one exact moment (after the first asset is
written) the child process sends the signal to itself at that point.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.cli_probe import BIN

HERE = Path(__file__).resolve().parent
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}

# Exports the fixture scene behind the command-line error boundary; with SIGNAL set, the process
# signals itself right after the first vehicle asset is written (midway through the export).
EXPORT_CHILD = """
import argparse, os, signal, sys
sys.path.insert(0, {here!r})
from export_fixtures import demo_scene
import scenes.export as ex
from permo_cli.common import run_command

out, sig = sys.argv[1], sys.argv[2]
real = ex.write_vehicle_asset

def write_then_signal(track, adir, overwrite=False):
    files = real(track, adir, overwrite=overwrite)
    if sig != "none":
        os.kill(os.getpid(), getattr(signal, sig))
    return files

ex.write_vehicle_asset = write_then_signal
scene = demo_scene(moving_camera=False)
assert len(scene.tracks) >= 2
sys.exit(run_command("export", lambda a: ex.export_scenes(scene, [out, out[:-5] + ".glb"]) and 0,
                     argparse.Namespace(verbose=0, quiet=True)))
"""


def child(code: str, *args, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], cwd=cwd, capture_output=True, text=True,
                          env=ENV, timeout=timeout, check=False)


def files_under(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.mark.parametrize("sig, rc, word", [("SIGINT", 130, "interrupted"), ("SIGTERM", 143, "terminated")])
def test_signal_during_export_leaves_nothing_and_the_rerun_succeeds(tmp_path, sig, rc, word):
    code = EXPORT_CHILD.format(here=str(HERE))
    out = tmp_path / "scene.usda"
    r = child(code, out, sig, cwd=tmp_path)
    assert r.returncode == rc, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and word in lines[0] and "partial outputs were removed" in lines[0], r.stderr
    assert files_under(tmp_path) == [], "no scene, no finished assets, no .part, no empty folder"
    # The same command again, uninterrupted: no "exists; pass --overwrite".
    r = child(code, out, "none", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    from scenes.validate import validate_file

    assert validate_file(out) == [] and (tmp_path / "scene.glb").is_file()
    assert len(list((tmp_path / "scene_assets").glob("track_*.usd"))) >= 2
    assert not [f for f in files_under(tmp_path) if ".part" in f]


def test_signal_during_export_keeps_what_was_there(tmp_path):
    """With --overwrite over an earlier run, an interrupted export removes only what is new: the
    earlier scene stays whole (each file is replaced atomically)."""
    code = EXPORT_CHILD.format(here=str(HERE))
    out = tmp_path / "scene.usda"
    assert child(code, out, "none", cwd=tmp_path).returncode == 0
    before = {f: (tmp_path / f).read_bytes() for f in files_under(tmp_path) if (tmp_path / f).is_file()}
    (tmp_path / "scene_assets" / "notes.txt").write_text("mine")
    overwrite = code.replace('[out, out[:-5] + ".glb"])', '[out, out[:-5] + ".glb"], overwrite=True)')
    assert overwrite != code
    assert child(overwrite, out, "SIGTERM", cwd=tmp_path).returncode == 143
    after = {f: (tmp_path / f).read_bytes() for f in files_under(tmp_path) if (tmp_path / f).is_file()}
    assert after.pop("scene_assets/notes.txt") == b"mine"
    assert set(after) == set(before) and after["scene.usda"] == before["scene.usda"]


KILLED_CHILD = """
import os, signal, sys
from core.fsio import atomic_path
with atomic_path(sys.argv[1]) as tmp:
    tmp.write_text("half written")
    os.kill(os.getpid(), signal.SIGKILL)
"""


def test_part_of_a_killed_run_is_removed_by_the_next(tmp_path, static_scene):
    from scenes.export import export_scene

    out = tmp_path / "scene.usda"
    for target in (out, tmp_path / "scene_assets" / "track_1.glb"):
        r = child(KILLED_CHILD, target, cwd=tmp_path)
        assert r.returncode == -signal.SIGKILL
    parts = [f for f in files_under(tmp_path) if ".part" in f]
    assert len(parts) == 2, parts
    export_scene(static_scene, out, overwrite=True)
    assert not [f for f in files_under(tmp_path) if ".part" in f]


def test_part_of_a_live_writer_is_left_alone(tmp_path):
    from core.fsio import part_path, remove_stale_parts

    mine = part_path(tmp_path / "x.usda")
    mine.write_text("being written")
    other = tmp_path / f".y.{os.getppid()}-0123abcd.part.usda"  # the parent: alive
    other.write_text("being written")
    assert remove_stale_parts(tmp_path) == 0 and mine.exists() and other.exists()


DEMO_CHILD = """
import argparse, sys
from permo_cli.common import run_command
from scenes.capture_run import demo_clip
sys.exit(run_command("demo", lambda a: print(demo_clip(frames=2)), argparse.Namespace(verbose=0, quiet=True)))
"""


@pytest.mark.slow
def test_two_first_demo_runs_at_once_both_succeed(tmp_path):
    env = {**ENV, "PERMO_CACHE": str(tmp_path / "cache")}
    procs = [subprocess.Popen([sys.executable, "-c", DEMO_CHILD], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err for _, err in results]
    mp4s = {out.strip() for out, _ in results}
    assert len(mp4s) == 1 and Path(mp4s.pop()).stat().st_size > 1000
    from synth import generator_fingerprint

    assert sorted(os.listdir(tmp_path / "cache")) == [f"demo_2_0_{generator_fingerprint()}"], "the loser's render is removed"


@pytest.mark.slow
@pytest.mark.parametrize("sig, rc", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_demo_render_leaves_nothing(tmp_path, sig, rc):
    cache = tmp_path / "cache"
    env = {**ENV, "PERMO_CACHE": str(cache)}
    p = subprocess.Popen([sys.executable, "-c", DEMO_CHILD], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (cache.is_dir() and any(".part" in n for n in os.listdir(cache))):
        time.sleep(0.05)
    assert cache.is_dir(), "the render never started"
    time.sleep(0.5)  # into the render proper
    p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    assert p.returncode == rc, err
    assert os.listdir(cache) == [], "no .demo/.part folder left in the cache"


# The real permo-capture command; the process signals itself right after the first vehicle asset
# of the export is written (the capture itself has finished by then).
CAPTURE_CHILD = """
import os, signal, sys
import scenes.export as ex
from permo_cli.main import capture_main

sig = getattr(signal, sys.argv[1])
real = ex.write_vehicle_asset

def write_then_signal(track, adir, overwrite=False):
    files = real(track, adir, overwrite=overwrite)
    os.kill(os.getpid(), sig)
    return files

ex.write_vehicle_asset = write_then_signal
sys.exit(capture_main(sys.argv[2:]))
"""


@pytest.fixture(scope="module")
def small_clip(tmp_path_factory):
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip

    out = tmp_path_factory.mktemp("clip3")
    make_clip(out, VideoConfig(camera_rig("kitti"), seed=4, frames=3, fps=10.0, ego_motion=False), workers=1)
    return out


@pytest.mark.slow
def test_interrupted_capture_leaves_nothing_and_the_same_command_succeeds(tmp_path, small_clip):
    work = tmp_path / "run"
    work.mkdir()
    argv = [str(small_clip / "video.mp4"), "--intrinsics", str(small_clip / "tracking" / "calib" / "0000.txt"),
            "--detector", "gt", "--labels", str(small_clip / "label_2"), "--no-texture", "-q",
            "--out", "s.usda", "--out", "s.glb", "--report", "r.json", "--rerun", "save:run.rrd"]
    for sig, rc, word in (("SIGINT", 130, "interrupted"), ("SIGTERM", 143, "terminated")):
        r = child(CAPTURE_CHILD, sig, *argv, cwd=work, timeout=600)
        assert r.returncode == rc, r.stderr
        assert word in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert files_under(work) == [], f"{sig} left {files_under(work)}"
    r = subprocess.run([str(BIN / "permo-capture"), *argv], cwd=work, capture_output=True, text=True, env=ENV,
                       timeout=600, check=False)
    assert r.returncode == 0, r.stderr
    from scenes.validate import validate_file

    assert validate_file(work / "s.usda") == [] and validate_file(work / "s.glb") == []
    assert {"s.permo.json", "r.json", "run.rrd"} <= set(files_under(work))
    assert not [f for f in files_under(work) if ".part" in f]
