"""permo-capture end to end on a short synthetic clip with known trajectories."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from perceive.network.infer import DEFAULT_WEIGHTS
from tests.cli_probe import BIN


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip

    out = tmp_path_factory.mktemp("clip")
    make_clip(out, VideoConfig(camera_rig("kitti"), seed=4, frames=8, fps=10.0, ego_motion=False), workers=1)
    return out


def gt_positions_in_capture_world(clip: Path, height: float) -> dict[int, np.ndarray]:
    """Ground-truth vehicle origins per frame, moved into permo-capture's static-camera world."""
    from core.road import camera_pose

    T_ours = camera_pose(height)
    out = {}
    for f in sorted((clip / "labels").glob("*.json")):
        meta = json.loads(f.read_text())
        pts = [np.asarray(v["T_cam_from_vehicle"])[:3, 3] for v in meta["vehicles"] if v.get("visible_px", 0) > 800]
        if pts:
            out[int(meta["frame"])] = (np.asarray(pts) @ T_ours[:3, :3].T) + T_ours[:3, 3]
    return out


@pytest.mark.slow
def test_capture_synthetic_clip(clip, tmp_path):
    assert DEFAULT_WEIGHTS.is_file(), "the shipped dense-network weights are missing"
    out = tmp_path / "scene.usda"
    cmd = [str(BIN / "permo-capture"), str(clip / "video.mp4"), "--intrinsics", str(clip / "tracking" / "calib" / "0000.txt"),
           "--detector", "gt", "--labels", str(clip / "label_2"), "--out", str(out), "--report", str(tmp_path / "r.json"),
           "--rerun", f"save:{tmp_path / 'run.rrd'}", "--no-texture", "-q"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    from scenes.validate import validate_file

    assert validate_file(out) == []
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["frames"] == 8 and len(report["tracks"]) >= 1
    assert set(report["timings_ms_per_frame_median"]) >= {"detect", "dense", "fit", "track", "frame"}
    assert (tmp_path / "run.rrd").stat().st_size > 10_000
    # Every track's first pose is near some ground-truth vehicle of that frame (world frame, metres).
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(out))
    gt = gt_positions_in_capture_world(clip, 1.65)
    errors = []
    for prim in stage.GetPrimAtPath("/World/Vehicles").GetChildren():
        xf = UsdGeom.Xformable(prim)
        times = xf.GetTimeSamples()
        for tc in times:
            if int(tc) in gt:
                p = np.array(xf.ComputeLocalToWorldTransform(tc).ExtractTranslation())
                errors.append(np.min(np.linalg.norm(gt[int(tc)] - p, axis=1)))
    assert errors, "no track overlaps a ground-truth frame"
    assert np.median(errors) < 3.0, f"median distance of track positions to ground truth {np.median(errors):.2f} m"
    check_in_blender(out, stage, tmp_path)


def check_in_blender(usd_path: Path, stage, tmp_path: Path) -> None:
    """The captured scene opens in Blender with every vehicle where USD has it, at two frames (1 mm)."""
    import importlib.util

    from pxr import Usd, UsdGeom

    if importlib.util.find_spec("bpy") is None:
        pytest.skip("bpy is not installed (pip install --no-deps bpy==5.0.1)")
    vehicles = stage.GetPrimAtPath("/World/Vehicles").GetChildren()
    spans = {p.GetName(): UsdGeom.Xformable(p).GetTimeSamples() for p in vehicles}
    frames = sorted({int(t[len(t) // 3]) for t in spans.values()} | {int(t[-1]) for t in spans.values()})[:2]
    script = Path(__file__).resolve().parents[2] / "scenes" / "blender_import.py"
    dump = tmp_path / "poses.json"
    r = subprocess.run([sys.executable, str(script), str(usd_path), "--dump-json", str(dump), "--frames",
                        *map(str, frames)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(dump.read_text())
    assert sorted(got["vehicles"]) == sorted(spans)
    checked = 0
    for name, samples in spans.items():
        for f in frames:
            if not samples[0] <= f <= samples[-1]:
                continue
            want = np.array(UsdGeom.Xformable(stage.GetPrimAtPath(f"/World/Vehicles/{name}"))
                            .ComputeLocalToWorldTransform(Usd.TimeCode(float(f)))).T
            np.testing.assert_allclose(np.array(got["vehicles"][name][str(f)]), want, atol=1e-3)
            checked += 1
    assert checked >= 2


def test_capture_refuses_to_clobber(tmp_path):
    out = tmp_path / "scene.usd"
    out.write_text("keep me")
    r = subprocess.run([str(BIN / "permo-capture"), "--demo", "--out", str(out)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "--overwrite" in r.stderr and out.read_text() == "keep me"
