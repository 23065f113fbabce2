"""``permo synth images|video`` and ``permo bench synth`` with the real vehicle model."""

from __future__ import annotations

import json

import numpy as np
import pytest

from permo_cli.main import permo_main


def test_synth_images_cli_with_preview(tmp_path, small_camera, capsys):
    out = tmp_path / "ds"
    rc = permo_main(["synth", "images", "--out", str(out), "--count", "2", "--seed", "4", "--camera", small_camera,
                     "--workers", "1", "--preview", "--json", "-q"])
    assert rc == 0
    st = json.loads(capsys.readouterr().out)
    assert st["made"] == 2 and (out / "preview" / "contact_sheet.png").is_file()
    lab = json.loads((out / "labels" / "000000.json").read_text())
    assert lab["format"] == "permo-synth/1" and lab["vehicles"]
    v = lab["vehicles"][0]
    assert len(v["shape_coeffs"]) > 0 and v["keypoints"] and v["type"]
    # Rerunning the same command resumes: nothing left to do.
    rc = permo_main(["synth", "images", "--out", str(out), "--count", "2", "--seed", "4", "--camera", small_camera,
                     "--workers", "1", "--json", "-q"])
    assert rc == 0 and json.loads(capsys.readouterr().out)["skipped"] == 2


def test_real_model_labels_match_reprojection():
    """One vehicle of the real template: the label maps equal a brute-force re-projection."""
    from core.geometry import R_CAM_FROM_VEHICLE_RY0, make_T, rot_y, transform_points
    from core.types import CameraIntrinsics
    from perceive.render.scene import RenderVehicle, SceneGeometry
    from perceive.vehicle_model import load_default_model
    from tests.synth.test_labels import reference_raster

    model = load_default_model()
    mesh = model.mesh(model.sample_coeffs("suv", np.random.default_rng(0)))
    cam = CameraIntrinsics(fx=120.0, fy=120.0, cx=63.5, cy=47.5, width=128, height=96)
    v = RenderVehicle(mesh=mesh, T_cam_from_vehicle=make_T(rot_y(0.8) @ R_CAM_FROM_VEHICLE_RY0, [0.2, 1.3, 8.0]))
    geo = SceneGeometry(cam, [v])
    lab = geo.labels(geo.hits(geo.rasterize()))
    inst, part, depth, uv, edge = reference_raster(cam, [(transform_points(v.T_cam_from_vehicle, mesh.vertices), mesh)])
    ok = ~edge
    assert (inst > 0).sum() > 1000
    assert np.array_equal(lab.instance[ok], inst[ok]) and np.array_equal(lab.part[ok], part[ok])
    m = ok & (inst > 0)
    assert np.max(np.abs(lab.depth[m] - depth[m]) / depth[m]) < 1e-4
    assert np.max(np.abs(lab.uv[m] - uv[m])) < 1e-4


def test_cad_folder_errors(tmp_path, small_camera, capsys):
    rc = permo_main(["synth", "images", "--out", str(tmp_path / "x"), "--count", "1", "--camera", small_camera,
                     "--cad", str(tmp_path / "missing")])
    assert rc == 2 and "--cad" in capsys.readouterr().err


def test_camera_errors(tmp_path, capsys):
    rc = permo_main(["synth", "images", "--out", str(tmp_path / "x"), "--count", "1", "--camera", "nope"])
    assert rc == 2 and "--camera" in capsys.readouterr().err


@pytest.mark.slow
def test_bench_synth_cli(small_camera, capsys):
    rc = permo_main(["bench", "synth", "--count", "2", "--repeats", "1", "--workers", "1", "--camera", small_camera,
                     "--json", "-q"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["images_per_s_median"] > 0 and out["width"] == 310
