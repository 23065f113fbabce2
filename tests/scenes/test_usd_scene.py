"""USD scene: validity, layout, and transforms / visibility / camera read back at time codes."""

import shutil

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom

from core.geometry import invert_T, make_T, matrix_from_quat
from scenes.export import export_scene
from scenes.validate import usd_validation_errors


def usd_matrix(prim, t) -> np.ndarray:
    """World matrix of a prim at time code t in our column-vector convention (USD is row-vector)."""
    return np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode(float(t)))).T


@pytest.fixture(scope="module", params=[("scene.usda", False), ("scene.usd", False), ("scene.usdc", True),
                                        ("flat.usda", True)], ids=["usda", "usd", "usdc-flat", "usda-flat"])
def exported(request, tmp_path_factory, moving_scene):
    name, flatten = request.param
    d = tmp_path_factory.mktemp("usd")
    paths = export_scene(moving_scene, d / name, flatten=flatten)
    return paths[-1], flatten


def test_every_written_stage_validates_with_zero_errors(exported):
    path, _ = exported
    assert usd_validation_errors(path) == []
    for asset in path.parent.glob("*_assets/*.usd"):
        assert usd_validation_errors(asset) == []


def test_file_format_follows_the_suffix(exported):
    path, _ = exported
    head = path.read_bytes()[:8]
    if path.suffix == ".usda":
        assert head.startswith(b"#usda")
    else:  # .usd and .usdc are written as crate
        assert head == b"PXR-USDC"


def test_stage_metadata_and_layout(exported, moving_scene):
    path, flatten = exported
    stage = Usd.Stage.Open(str(path))
    assert stage.GetDefaultPrim().GetPath() == "/World"
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == moving_scene.fps
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, 29)
    for p in ("/World/Ground", "/World/Camera", "/World/Vehicles/track_1/Body/hood", "/World/Vehicles/track_3"):
        assert stage.GetPrimAtPath(p).IsValid(), p
    # flattened: one layer, no composition arcs left; otherwise each vehicle references its asset
    layers = [l for l in stage.GetUsedLayers() if not l.anonymous]
    assert len(layers) == (1 if flatten else 1 + len(moving_scene.tracks))
    arcs = stage.GetPrimAtPath("/World/Vehicles/track_1").GetPrimStack()
    assert (len(arcs) == 1) == flatten


def test_vehicle_transforms_at_time_codes_match_the_tracks(exported, moving_scene):
    path, _ = exported
    stage = Usd.Stage.Open(str(path))
    for track in moving_scene.tracks:
        prim = stage.GetPrimAtPath(f"/World/Vehicles/track_{track.track_id}")
        ops = [op.GetOpName() for op in UsdGeom.Xformable(prim).GetOrderedXformOps()]
        assert ops == ["xformOp:translate", "xformOp:orient"]
        for f, t, q in zip(track.frame_indices, track.translations, track.quaternions_xyzw):
            assert np.allclose(usd_matrix(prim, f), make_T(matrix_from_quat(q), t), atol=1e-6)
        # between two samples: translation interpolates linearly
        f0, f1 = track.frame_indices[:2]
        mid = usd_matrix(prim, (f0 + f1) / 2)
        assert np.allclose(mid[:3, 3], (track.translations[0] + track.translations[1]) / 2, atol=1e-6)


def test_visibility_is_animated_outside_each_tracks_life(exported, moving_scene):
    path, _ = exported
    stage = Usd.Stage.Open(str(path))
    for track in moving_scene.tracks:
        img = UsdGeom.Imageable(stage.GetPrimAtPath(f"/World/Vehicles/track_{track.track_id}"))
        first, last = int(track.frame_indices[0]), int(track.frame_indices[-1])
        for f in moving_scene.frame_indices:
            expected = "inherited" if first <= f <= last else "invisible"
            assert img.ComputeVisibility(Usd.TimeCode(float(f))) == expected, (track.track_id, f)


def _project_with_usd(stage, point_world, t, width, height):
    """Pixel (u, v) of a world point through the USD camera's frustum (Gf.Camera), OpenCV pixels."""
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera")).GetCamera(Usd.TimeCode(t))
    view = cam.frustum.ComputeViewMatrix()
    proj = cam.frustum.ComputeProjectionMatrix()
    ndc = proj.Transform(view.Transform(Gf.Vec3d(*point_world)))
    return np.array([(ndc[0] + 1) / 2 * width - 0.5, (1 - ndc[1]) / 2 * height - 0.5])


@pytest.mark.parametrize("moving", [False, True])
def test_camera_reproduces_the_opencv_projection(tmp_path, static_scene, moving_scene, moving):
    scene = moving_scene if moving else static_scene
    # an off-centre principal point exercises the aperture offsets
    from dataclasses import replace
    scene = replace(scene, camera=replace(scene.camera, cx=300.0, cy=200.0, fy=380.0))
    path = export_scene(scene, tmp_path / "s.usda")[-1]
    stage = Usd.Stage.Open(str(path))
    attr = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Camera")).GetOrderedXformOps()[0].GetAttr()
    assert attr.GetNumTimeSamples() == (len(scene.frame_indices) if moving else 0)
    cam = scene.camera
    for f in (0, 17):
        T_cam_from_world = invert_T(scene.T_world_from_cam[f])
        for p in ([12.0, -3.0, 0.5], [25.0, 6.0, 2.0], [8.0, 2.0, 0.0]):
            pc = T_cam_from_world[:3, :3] @ p + T_cam_from_world[:3, 3]
            uv_cv = np.array([cam.fx * pc[0] / pc[2] + cam.cx, cam.fy * pc[1] / pc[2] + cam.cy])
            assert np.allclose(_project_with_usd(stage, p, f, cam.width, cam.height), uv_cv, atol=1e-3)


def test_scene_folder_can_be_moved(tmp_path, static_scene):
    for name, flatten in (("a.usda", False), ("b.usda", True)):
        export_scene(static_scene, tmp_path / "src" / name, flatten=flatten)
    shutil.copytree(tmp_path / "src", tmp_path / "moved")
    shutil.rmtree(tmp_path / "src")
    for name in ("a.usda", "b.usda"):
        stage = Usd.Stage.Open(str(tmp_path / "moved" / name))
        assert usd_validation_errors(stage) == []
        body = stage.GetPrimAtPath("/World/Vehicles/track_1/Body")
        assert body.IsValid()
        shader = stage.GetPrimAtPath("/World/Vehicles/track_1/Looks/Material/Atlas")
        resolved = shader.GetAttribute("inputs:file").Get().resolvedPath
        assert resolved.startswith(str(tmp_path / "moved"))
