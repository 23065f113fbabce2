"""The probe's cases that need whole captures (slow): two runs on one output, a run killed with SIGKILL
while it exports and the same command run again, and a batch on Ray under a deep temporary folder."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tests.cli_probe import BIN, ENV

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def synth_clip(tmp_path_factory) -> tuple[Path, Path]:
    """(video, calib) of an 8-frame synthetic clip with vehicles."""
    d = tmp_path_factory.mktemp("clip")
    r = subprocess.run([str(BIN / "permo"), "synth", "video", "--out", str(d / "clip"), "--frames", "8", "--seed", "1",
                        "--workers", "1", "-q"], capture_output=True, text=True, timeout=600, env=ENV, check=False)
    assert r.returncode == 0, r.stderr
    return d / "clip" / "video.mp4", d / "clip" / "calib" / "000000.txt"


def _capture(clip, out_dir: Path, *extra: str) -> list[str]:
    video, calib = clip
    return [str(BIN / "permo-capture"), str(video), "--intrinsics", str(calib), "--out", str(out_dir / "scene.usda"),
            "--out", str(out_dir / "scene.glb"), "--max-frames", "4", "-q", *extra]


def _assets_all_there(scene_json: Path) -> bool:
    d = json.loads(scene_json.read_text())
    paths = [v for t in d["tracks"] for v in (t.get("assets") or {}).values() if v]
    return all((scene_json.parent / p).is_file() for p in paths)


def test_two_runs_on_one_output_never_mix_or_lose_files(tmp_path, synth_clip):
    """conc.same_out_repeat7: both started together; one is refused with one line, the other's scene
    points at files that are all there."""
    out = tmp_path / "out"
    runs = [subprocess.Popen(_capture(synth_clip, out), cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=ENV) for _ in range(2)]
    results = [(p.wait(timeout=900), p.stderr.read()) for p in runs]
    codes = sorted(rc for rc, _ in results)
    assert codes == [0, 2], results
    refused = next(err for rc, err in results if rc == 2)
    assert len(refused.strip().splitlines()) == 1 and ("another run is writing" in refused or "exists" in refused)
    assert _assets_all_there(out / "scene.permo.json")
    assert not [p for p in out.rglob("*") if ".part" in p.name or p.name.endswith(".permo-lock")]


def test_the_same_command_after_sigkill_runs_and_leaves_no_part_files(tmp_path, synth_clip):
    """sig.kill_export_rerun: killed once its outputs start to appear, then run again without --overwrite."""
    out = tmp_path / "out"
    argv = _capture(synth_clip, out, "--report", str(out / "r.json"), "--rerun", f"save:{out / 's.rrd'}")
    p = subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV,
                         start_new_session=True)
    t0 = time.time()
    while p.poll() is None and time.time() - t0 < 900:
        if (out / "scene_assets").is_dir() and any((out / "scene_assets").iterdir()):
            os.killpg(p.pid, signal.SIGKILL)
            break
        time.sleep(0.05)
    p.wait(timeout=60)
    if p.returncode != -signal.SIGKILL:
        pytest.skip(f"the capture finished (exit {p.returncode}) before it could be killed while exporting")
    r = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=900, env=ENV, check=False)
    assert r.returncode == 0, r.stderr
    assert _assets_all_there(out / "scene.permo.json")
    assert not [q for q in out.rglob("*") if ".part" in q.name or q.name.endswith(".permo-lock")]


def test_batch_on_ray_under_a_deep_temporary_folder(tmp_path, synth_clip):
    """batch.ray_tmpdir_43_chars: Ray's socket paths must fit 107 bytes whatever TMPDIR is."""
    pytest.importorskip("ray")
    deep = tmp_path / ("t" * 60)
    deep.mkdir()
    video, calib = synth_clip
    r = subprocess.run([str(BIN / "permo"), "batch", str(video), "--intrinsics", str(calib), "--out-dir",
                        str(tmp_path / "bo"), "--max-frames", "2", "--no-texture", "-q"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=900, env={**ENV, "TMPDIR": str(deep)},
                       check=False)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
