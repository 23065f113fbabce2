"""Vehicle assets: .glb (per-part primitives, Y up) and .usd (subsets, textured preview surface)."""

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
import trimesh
from export_fixtures import demo_scene, straight_track
from pxr import Usd, UsdGeom, UsdShade

from assets_out.axes import yup_to_zup
from assets_out.gltf_builder import read_accessor, read_glb, read_view_bytes
from assets_out.vehicle_asset import write_vehicle_asset
from core.errors import InputError
from core.types import PART_NAMES, VehicleTexture
from scenes.validate import usd_validation_errors


@pytest.fixture(scope="module")
def tracks():
    return demo_scene().tracks


def test_glb_has_one_primitive_per_part_with_exact_geometry_uv_and_texture(tmp_path, tracks):
    track = tracks[0]
    files = write_vehicle_asset(track, tmp_path)
    doc, binary = read_glb(files.glb.read_bytes())
    mesh = track.mesh
    prims = doc["meshes"][0]["primitives"]
    assert [p["extras"]["part"] for p in prims] == list(PART_NAMES)  # the fixture uses all 18
    assert len({p["material"] for p in prims}) == 18  # one material per part: selectable in Blender
    n_faces = 0
    for p in prims:
        part = PART_NAMES.index(p["extras"]["part"])
        pos = yup_to_zup(read_accessor(doc, binary, p["attributes"]["POSITION"]))
        uv = read_accessor(doc, binary, p["attributes"]["TEXCOORD_0"])
        tri = read_accessor(doc, binary, p["indices"]).reshape(-1, 3)
        sel = np.flatnonzero(mesh.face_part == part)
        # every corner of every face of this part, as (position, uv), in face order
        assert np.allclose(pos[tri], mesh.vertices[mesh.faces[sel]], atol=1e-6)
        assert np.allclose(uv[tri], mesh.uv[mesh.uv_faces[sel]], atol=1e-7)
        n_faces += len(tri)
    assert n_faces == len(mesh.faces)
    png = read_view_bytes(doc, binary, doc["images"][0]["bufferView"])
    atlas = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert np.array_equal(atlas, track.texture.atlas)
    meta = doc["nodes"][0]["extras"]["permo"]
    assert meta["vehicle_type"] == "suv" and meta["track_id"] == 1
    assert meta["dimensions_lwh_m"] == pytest.approx([4.2, 1.8, 1.5], abs=1e-6)
    assert meta["source_frames"] == list(range(30)) and meta["confidence"] == pytest.approx(0.8)
    # an independent reader sees the same thing
    scene = trimesh.load(files.glb)
    assert len(scene.geometry) == 18
    assert sum(len(g.faces) for g in scene.geometry.values()) == len(mesh.faces)
    bounds = yup_to_zup(scene.bounds)
    assert np.allclose(np.sort(bounds, axis=0), [[-2.1, -0.9, 0.0], [2.1, 0.9, 1.5]], atol=1e-6)


def test_usd_asset_is_valid_with_part_subsets_st_and_bound_texture(tmp_path, tracks):
    track = tracks[0]
    files = write_vehicle_asset(track, tmp_path)
    stage = Usd.Stage.Open(str(files.usd))
    assert usd_validation_errors(stage) == []
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    root = stage.GetDefaultPrim()
    assert root.GetName() == "track_1" and Usd.ModelAPI(root).GetKind() == "component"
    body = UsdGeom.Mesh(root.GetChild("Body"))
    assert np.allclose(np.array(body.GetPointsAttr().Get()), track.mesh.vertices)
    assert np.array_equal(np.array(body.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3), track.mesh.faces)
    # st per face corner = (u, 1 - v) of the atlas UV
    pv = UsdGeom.PrimvarsAPI(body).GetPrimvar("st")
    assert pv.GetInterpolation() == UsdGeom.Tokens.faceVarying
    st = np.array(pv.ComputeFlattened()).reshape(-1, 3, 2)
    uv = track.mesh.uv[track.mesh.uv_faces]
    assert np.allclose(st[..., 0], uv[..., 0]) and np.allclose(st[..., 1], 1.0 - uv[..., 1])
    # one subset per part, a partition of the faces
    subsets = UsdGeom.Subset.GetGeomSubsets(body, UsdGeom.Tokens.face, "part")
    assert sorted(s.GetPrim().GetName() for s in subsets) == sorted(PART_NAMES)
    assert UsdGeom.Subset.GetFamilyType(body, "part") == UsdGeom.Tokens.partition
    for s in subsets:
        part = PART_NAMES.index(s.GetPrim().GetName())
        assert np.array_equal(np.array(s.GetIndicesAttr().Get()), np.flatnonzero(track.mesh.face_part == part))
    # material bound through MaterialBindingAPI; UsdUVTexture reads primvars:st through a primvar reader
    assert body.GetPrim().HasAPI(UsdShade.MaterialBindingAPI)
    material, _ = UsdShade.MaterialBindingAPI(body.GetPrim()).ComputeBoundMaterial()
    surface = material.ComputeSurfaceSource()[0]
    assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
    tex = UsdShade.Shader(surface.GetInput("diffuseColor").GetConnectedSources()[0][0].source.GetPrim())
    assert tex.GetIdAttr().Get() == "UsdUVTexture"
    tex_file = tex.GetInput("file").Get()
    assert tex_file.resolvedPath and cv2.imread(tex_file.resolvedPath) is not None
    reader = UsdShade.Shader(tex.GetInput("st").GetConnectedSources()[0][0].source.GetPrim())
    assert reader.GetIdAttr().Get() == "UsdPrimvarReader_float2" and reader.GetInput("varname").Get() == "st"
    # metadata
    meta = json.loads(root.GetCustomDataByKey("permo:metadata"))
    assert meta["vehicle_type"] == "suv" and meta["source_frames"] == list(range(30))
    assert root.GetAttribute("permo:vehicleType").Get() == "suv"
    assert tuple(root.GetAttribute("permo:dimensionsLWH").Get()) == pytest.approx((4.2, 1.8, 1.5), abs=1e-6)
    assert list(root.GetAttribute("permo:sourceFrames").Get()) == list(range(30))


def test_untextured_track_gets_a_grey_material_and_no_atlas(tmp_path, tracks):
    track = tracks[2]
    files = write_vehicle_asset(track, tmp_path)
    assert files.texture is None and not list(tmp_path.glob("*.png"))
    stage = Usd.Stage.Open(str(files.usd))
    assert usd_validation_errors(stage) == []
    doc, _ = read_glb(files.glb.read_bytes())
    assert "images" not in doc and "baseColorFactor" in doc["materials"][0]["pbrMetallicRoughness"]


def test_existing_assets_are_not_clobbered_without_overwrite(tmp_path, tracks):
    files = write_vehicle_asset(tracks[0], tmp_path)
    before = files.glb.read_bytes()
    with pytest.raises(InputError, match="--overwrite"):
        write_vehicle_asset(tracks[0], tmp_path)
    assert files.glb.read_bytes() == before
    write_vehicle_asset(tracks[0], tmp_path, overwrite=True)


def test_a_failing_usd_write_leaves_no_file_behind(tmp_path, tracks, monkeypatch):
    import assets_out.usd_asset as ua

    def boom(*a, **k):
        raise RuntimeError("interrupted")

    monkeypatch.setattr(ua, "define_vehicle", boom)
    with pytest.raises(RuntimeError):
        ua.write_vehicle_usd(tracks[2], tmp_path / "v.usd")
    assert list(tmp_path.iterdir()) == []


def test_real_vehicle_model_mesh_exports(tmp_path):
    """The project's template (18 parts, packed atlas): every face exported, assets valid."""
    vm = pytest.importorskip("perceive.vehicle_model", reason="perceive.vehicle_model not built yet")
    try:
        model = vm.load_default_model()
        mesh, atlas = model.mesh(np.zeros(len(model.basis.stds), dtype=np.float32)), model.template.prior_atlas
    except InputError:  # the shipped basis is not built yet: the code-built template has the same topology
        from perceive.vehicle_model.model import build_template

        template = build_template()
        mesh, atlas = template.mesh, template.prior_atlas
    texture = VehicleTexture(atlas=atlas, confidence=np.ones(atlas.shape[:2], np.float32),
                             source=np.ones(atlas.shape[:2], np.uint8))
    track = replace(straight_track(7, np.arange(3), 10.0, mesh=mesh), texture=texture)
    files = write_vehicle_asset(track, tmp_path)
    assert usd_validation_errors(files.usd) == []
    doc, _ = read_glb(files.glb.read_bytes())
    prims = doc["meshes"][0]["primitives"]
    assert len(prims) == len(np.unique(mesh.face_part))
    assert sum(doc["accessors"][p["indices"]]["count"] for p in prims) == 3 * len(mesh.faces)
    stage = Usd.Stage.Open(str(files.usd))  # keep the stage alive while its prims are used
    body = UsdGeom.Mesh(stage.GetPrimAtPath("/track_7/Body"))
    subsets = UsdGeom.Subset.GetGeomSubsets(body, UsdGeom.Tokens.face, "part")
    assert sum(len(s.GetIndicesAttr().Get()) for s in subsets) == len(mesh.faces)
