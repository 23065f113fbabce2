"""SimReady-style USD: every schema a simulator reads is written and reads back with its values."""

from dataclasses import replace

import numpy as np
import pytest
from export_fixtures import box_vehicle_mesh, demo_scene, toy_car_mesh, toy_car_texture
from pxr import Usd, UsdGeom, UsdPhysics, UsdSemantics, UsdShade

from assets_out.metadata import asset_metadata, vehicle_class
from assets_out.simready import BULK_DENSITY_KG_PER_M3, PART_CLASS, box_inertia, vehicle_mass_kg
from assets_out.usd_asset import write_vehicle_usd
from core.types import PART_NAMES, VEHICLE_CLASSES
from scenes.export import export_scene
from scenes.usd_scene import read_usd_scene
from scenes.validate import usd_validation_errors


def labels(prim, taxonomy):
    return list(UsdSemantics.LabelsAPI(prim, taxonomy).GetLabelsAttr().Get())


@pytest.fixture(scope="module")
def car_stage(tmp_path_factory):
    track = replace(demo_scene().tracks[0], vehicle_type="hatchback", mesh=toy_car_mesh(), texture=toy_car_texture(),
                    dimensions_lwh=np.array([4.4, 1.8, 1.45]))
    path = write_vehicle_usd(track, tmp_path_factory.mktemp("car") / "car.usda")[0]
    return Usd.Stage.Open(str(path)), track


def test_the_tables_cover_every_part_and_class():
    assert set(PART_CLASS) == set(PART_NAMES)
    assert set(BULK_DENSITY_KG_PER_M3) == set(VEHICLE_CLASSES)


def test_stage_is_metres_z_up_and_the_pivot_is_on_the_ground_at_the_centre(car_stage):
    stage, _ = car_stage
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0 and UsdGeom.GetStageUpAxis(stage) == "Z"
    assert usd_validation_errors(stage) == []
    root = stage.GetDefaultPrim()
    bound = UsdGeom.Imageable(root).ComputeLocalBound(Usd.TimeCode.Default(), "default").ComputeAlignedRange()
    lo, hi = np.array(bound.GetMin()), np.array(bound.GetMax())
    assert lo[2] == pytest.approx(0.0, abs=1e-6)  # the pivot is on the ground ...
    assert np.allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-6)  # ... under the centre


def test_semantic_labels_on_the_vehicle_and_every_part(car_stage):
    stage, track = car_stage
    root = stage.GetDefaultPrim()
    assert set(UsdSemantics.LabelsAPI.GetDirectTaxonomies(root)) == {"class", "vehicle_type"}
    assert labels(root, "class") == ["vehicle", "car"]
    assert labels(root, "vehicle_type") == ["hatchback"]
    body = UsdGeom.Mesh(root.GetChild("Body"))
    subsets = UsdGeom.Subset.GetGeomSubsets(body, UsdGeom.Tokens.face, "part")
    assert len(subsets) == len(np.unique(track.mesh.face_part))
    seen = set()
    for subset in subsets:
        name = subset.GetPrim().GetName()
        assert labels(subset.GetPrim(), "part") == [name]
        assert labels(subset.GetPrim(), "class") == [PART_CLASS[name]]
        seen.add(PART_CLASS[name])
    assert {"wheel", "door", "window", "body", "chassis"} <= seen


def test_rigid_body_collision_and_mass(car_stage):
    stage, _ = car_stage
    root = stage.GetDefaultPrim()
    body = root.GetChild("Body")
    assert root.HasAPI(UsdPhysics.RigidBodyAPI) and root.HasAPI(UsdPhysics.MassAPI)
    assert body.HasAPI(UsdPhysics.CollisionAPI)
    assert UsdPhysics.MeshCollisionAPI(body).GetApproximationAttr().Get() == "convexHull"
    mass_api = UsdPhysics.MassAPI(root)
    mass = mass_api.GetMassAttr().Get()
    assert mass == pytest.approx(125.0 * 4.4 * 1.8 * 1.45, rel=1e-5)  # about 1.44 t for a hatchback
    assert np.allclose(mass_api.GetDiagonalInertiaAttr().Get(), box_inertia(mass, [4.4, 1.8, 1.45]), rtol=1e-5)
    assert 0.0 < mass_api.GetCenterOfMassAttr().Get()[2] < 1.45


def test_material_is_a_preview_surface_with_the_atlas_bound(car_stage):
    stage, _ = car_stage
    body = stage.GetDefaultPrim().GetChild("Body")
    material, _ = UsdShade.MaterialBindingAPI(body).ComputeBoundMaterial()
    assert material and body.HasAPI(UsdShade.MaterialBindingAPI)
    surface = material.ComputeSurfaceSource()[0]
    assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
    source = surface.GetInput("diffuseColor").GetConnectedSources()[0][0].source
    tex = UsdShade.Shader(source.GetPrim())
    assert tex.GetIdAttr().Get() == "UsdUVTexture"
    atlas = tex.GetInput("file").Get()
    assert atlas.path == "./track_1_atlas.png" and atlas.resolvedPath.endswith("track_1_atlas.png")


@pytest.mark.parametrize("cls, lwh", [("truck", (9.5, 2.5, 3.4)), ("bus", (12.0, 2.55, 3.2))])
def test_trucks_and_buses_are_exported_with_their_own_class(tmp_path, cls, lwh):
    scene = demo_scene()
    big = replace(scene.tracks[0], vehicle_type="van", vehicle_class=cls, dimensions_lwh=np.array(lwh),
                  mesh=box_vehicle_mesh(*lwh))
    assert vehicle_class(big) == cls and asset_metadata(big)["vehicle_class"] == cls
    scene = replace(scene, tracks=(big, *scene.tracks[1:]))
    path = export_scene(scene, tmp_path / "scene.usda")[-1]
    stage = Usd.Stage.Open(str(path))
    prim = stage.GetPrimAtPath("/World/Vehicles/track_1")
    assert labels(prim, "class") == ["vehicle", cls]
    assert labels(prim, "vehicle_type") == ["van"]
    assert UsdPhysics.MassAPI(prim).GetMassAttr().Get() == pytest.approx(vehicle_mass_kg(cls, lwh), rel=1e-5)
    assert labels(stage.GetPrimAtPath("/World/Vehicles/track_3"), "class") == ["vehicle", "van"]
    # the scene replays trajectories: vehicles are kinematic bodies, the ground a collider under gravity
    assert prim.GetAttribute("physics:kinematicEnabled").Get() is True
    assert stage.GetPrimAtPath("/World/Ground").HasAPI(UsdPhysics.CollisionAPI)
    phys = UsdPhysics.Scene(stage.GetPrimAtPath("/World/PhysicsScene"))
    assert tuple(phys.GetGravityDirectionAttr().Get()) == (0.0, 0.0, -1.0)
    assert usd_validation_errors(stage) == []
    back = read_usd_scene(path)
    assert back.tracks[0].vehicle_class == cls and back.tracks[2].vehicle_class is None
