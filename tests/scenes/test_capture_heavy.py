"""A synthetic clip with trucks and buses: the capture exports them as trucks, not car-sized vans."""

from __future__ import annotations

import json
import subprocess

import pytest

from tests.cli_probe import BIN


@pytest.mark.slow
def test_capture_exports_heavy_vehicles_as_trucks(tmp_path):
    from pxr import Usd, UsdSemantics

    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip

    clip = tmp_path / "clip"
    make_clip(clip, VideoConfig(camera_rig("kitti"), seed=3, frames=12, fps=10.0, ego_motion=False, heavy_share=0.5),
              workers=1)
    labelled = [v for f in sorted((clip / "labels").glob("*.json")) for v in json.loads(f.read_text())["vehicles"]]
    assert any(v.get("template") for v in labelled), "the clip has no heavy vehicle"
    out = tmp_path / "scene.usda"
    cmd = [str(BIN / "permo-capture"), str(clip / "video.mp4"), "--intrinsics", str(clip / "tracking" / "calib" / "0000.txt"),
           "--detector", "gt", "--labels", str(clip / "label_2"), "--out", str(out), "--out", str(tmp_path / "scene.xosc"),
           "--no-texture", "-q"]
    r = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    capture = json.loads((tmp_path / "scene.permo.json").read_text())
    trucks = [t for t in capture["tracks"] if t["class"] == "truck"]
    assert trucks and all(t["dimensions_lwh"][0] > 6.0 and t["dimensions_lwh"][2] > 2.8 for t in trucks)
    assert all(t["dimensions_lwh"][0] < 6.0 for t in capture["tracks"] if t["class"] == "car")
    stage = Usd.Stage.Open(str(tmp_path / "scene_assets" / f"track_{trucks[0]['track_id']}.usd"))
    assert list(UsdSemantics.LabelsAPI(stage.GetDefaultPrim(), "class").GetLabelsAttr().Get()) == ["vehicle", "truck"]
    assert 'vehicleCategory="truck"' in (tmp_path / "scene.xosc").read_text()
