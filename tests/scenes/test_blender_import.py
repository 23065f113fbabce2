"""Blender (bpy module) opens exported scenes with the right objects and motion, and renders.

bpy runs in a subprocess (scenes/blender_import.py, the same script users run): importing it takes
seconds, prints NumPy/audio warnings and would share the process with usd-core's pxr.
"""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from scenes.export import export_scene

pytestmark = [pytest.mark.blender, pytest.mark.slow]

SCRIPT = Path(__file__).resolve().parents[2] / "scenes" / "blender_import.py"
FRAMES = (2, 7, 16)  # 7 lies between two samples of track 3 (every 2nd frame); track 2 starts at 5


def run_blender_script(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    if importlib.util.find_spec("bpy") is None:
        pytest.skip("bpy is not installed (pip install --no-deps bpy==5.0.1)")
    proc = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout,
                          check=False)
    if proc.returncode != 0 and "No module named 'bpy'" in proc.stderr:
        pytest.skip("bpy cannot be imported")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def usd_world_matrix(stage, prim_path: str, t: float) -> np.ndarray:
    return np.array(UsdGeom.Xformable(stage.GetPrimAtPath(prim_path)).ComputeLocalToWorldTransform(
        Usd.TimeCode(float(t)))).T


@pytest.fixture(scope="module")
def exported(tmp_path_factory, moving_scene):
    d = tmp_path_factory.mktemp("blender")
    usd = export_scene(moving_scene, d / "scene.usda", flatten=True)[-1]
    glb = export_scene(moving_scene, d / "anim.glb")[-1]
    return d, usd, glb


def _check_vehicle_matrices(dump: dict, usd_path: Path, tracks) -> float:
    stage = Usd.Stage.Open(str(usd_path))
    worst = 0.0
    assert sorted(dump["vehicles"]) == sorted(f"track_{t.track_id}" for t in tracks)
    for track in tracks:
        name = f"track_{track.track_id}"
        for f in FRAMES:
            alive = track.frame_indices[0] <= f <= track.frame_indices[-1]
            assert dump["visible"][name][str(f)] == alive, (name, f)
            if not alive:  # hidden (glTF: scale 0), its matrix says nothing
                continue
            got = np.array(dump["vehicles"][name][str(f)])
            want = usd_world_matrix(stage, f"/World/Vehicles/{name}", f)
            worst = max(worst, float(np.abs(got - want).max()))
            assert np.allclose(got[:3, 3], want[:3, 3], atol=1e-3), (name, f)  # 1 mm
            assert np.allclose(got[:3, :3], want[:3, :3], atol=1e-4), (name, f)
    return worst


def _check_camera(dump: dict, usd_path: Path, scene) -> None:
    """Blender's camera: same pose as the USD camera at each frame, and the intrinsics' field of view."""
    stage = Usd.Stage.Open(str(usd_path))
    cam = dump["camera"]
    for f in FRAMES:
        got = np.array(cam["matrix_world"][str(f)])
        want = usd_world_matrix(stage, "/World/Camera", f)
        assert np.allclose(got[:3, 3], want[:3, 3], atol=1e-3) and np.allclose(got[:3, :3], want[:3, :3], atol=1e-4)
    c = scene.camera
    if cam["sensor_fit"] == "VERTICAL":  # glTF gives a vertical field of view
        assert cam["lens_mm"] / cam["sensor_height_mm"] == pytest.approx(c.fy / c.height, rel=1e-4)
    else:
        assert cam["lens_mm"] / cam["sensor_width_mm"] == pytest.approx(c.fx / c.width, rel=1e-4)
        assert cam["sensor_width_mm"] == pytest.approx(36.0, rel=1e-5)  # USD lens units read as intended
    assert cam["aspect"] == pytest.approx(c.width / c.height, rel=1e-4)


def test_usd_scene_in_blender_matches_usd_and_renders_in_a_new_environment(exported, moving_scene):
    d, usd, _ = exported
    png = d / "render.png"
    run_blender_script(str(usd), "--dump-json", str(d / "usd.json"), "--frames", *map(str, FRAMES),
                       "--environment", "--render", str(png), "--frame", "12", "--resolution", "64",
                       "--samples", "2")
    dump = json.loads((d / "usd.json").read_text())
    stage = Usd.Stage.Open(str(usd))
    # Blender makes one object per imageable prim (Xforms, Meshes, Scopes, the Camera and the light)
    imageable = [p for p in stage.Traverse() if p.IsA(UsdGeom.Imageable)]
    assert len(dump["objects"]) == len(imageable)
    assert dump["frame_range"] == [0, 29] and dump["fps"] == pytest.approx(moving_scene.fps)
    worst = _check_vehicle_matrices(dump, usd, moving_scene.tracks)
    print(f"USD in Blender: max |matrix difference| {worst:.2e}")
    _check_camera(dump, usd, moving_scene)
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_gltf_scene_in_blender_matches_usd(exported, moving_scene):
    d, usd, glb = exported
    run_blender_script(str(glb), "--dump-json", str(d / "glb.json"), "--frames", *map(str, FRAMES))
    dump = json.loads((d / "glb.json").read_text())
    assert [n for n, _ in dump["objects"]] == sorted(["World", "Ground", "Camera", "Vehicles", "track_1", "track_2",
                                                      "track_3"])
    assert dump["fps"] == pytest.approx(moving_scene.fps) and dump["frame_range"] == [0, 29]
    worst = _check_vehicle_matrices(dump, usd, moving_scene.tracks)
    print(f"glTF in Blender: max |matrix difference| {worst:.2e}")
    _check_camera(dump, usd, moving_scene)


def test_bpy_import_noise_is_silenced():
    # bpy 5.0.1 beside NumPy 2 prints NumPy's "compiled using NumPy 1.x" message with a traceback on
    # import, then works; the script drops that (and the headless audio line) and nothing else.
    proc = run_blender_script("--help", timeout=120)
    out = proc.stdout + proc.stderr
    assert "NumPy 1.x" not in out and "Traceback" not in out and "Unable to initialise audio" not in out
    assert proc.stdout.startswith("usage: blender_import")
