"""A truck and a bus reconstructed with their heavy templates export as trucks and buses."""

from dataclasses import replace

import numpy as np
import pytest
from export_fixtures import demo_scene
from pxr import Usd, UsdGeom, UsdPhysics, UsdSemantics

from assets_out.usd_asset import write_vehicle_usd
from perceive.vehicle_model.heavy import heavy_model

# Kerb masses of the kinds, kg: a 7.5 t box truck weighs 4-7 t empty, a rigid tanker 9-14 t, a 12 m bus 10-13 t.
MASS_RANGE = {"box_truck": (4000, 9000), "tanker": (8000, 16000), "bus": (9000, 14000)}


def labels(prim, taxonomy):
    return list(UsdSemantics.LabelsAPI(prim, taxonomy).GetLabelsAttr().Get())


@pytest.mark.parametrize("template, cls", [("box_truck", "truck"), ("tanker", "truck"), ("bus", "bus")])
def test_heavy_usd_carries_its_class_its_parts_and_a_heavy_mass(tmp_path, template, cls):
    model = heavy_model(template)
    mesh = model.mesh()
    track = replace(demo_scene().tracks[0], vehicle_type="van", vehicle_class=cls, mesh=mesh, texture=None,
                    shape_coeffs=np.zeros(model.num_components, np.float32),
                    dimensions_lwh=model.dimensions(mesh.vertices))
    path = write_vehicle_usd(track, tmp_path / f"{template}.usda")[0]
    stage = Usd.Stage.Open(str(path))
    root = stage.GetDefaultPrim()
    assert labels(root, "class") == ["vehicle", cls]
    lo, hi = MASS_RANGE[template]
    assert lo <= UsdPhysics.MassAPI(root).GetMassAttr().Get() <= hi
    subsets = [UsdGeom.Subset(p) for p in Usd.PrimRange(root) if p.IsA(UsdGeom.Subset)]
    part_classes = {labels(s.GetPrim(), "class")[0] for s in subsets}
    assert {"wheel", "door", "window", "body", "chassis"} <= part_classes
    extent = np.ptp(np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(root.GetPath().AppendChild("Body")))
                               .GetPointsAttr().Get()), axis=0)
    assert extent[0] > 6.0 and extent[2] > 3.0


def test_a_heavy_track_reads_back_with_its_template(tmp_path):
    import json

    from scenes.capture_file import capture_dict, scene_from_dict
    from scenes.export import export_scene
    from scenes.usd_scene import read_usd_scene

    model = heavy_model("tanker")
    shape = np.linspace(-1, 1, model.num_components).astype(np.float32)
    scene = demo_scene()
    truck = replace(scene.tracks[0], vehicle_type="van", vehicle_class="truck", template="tanker", texture=None,
                    mesh=model.mesh(shape), shape_coeffs=shape, dimensions_lwh=model.dimensions(model.vertices(shape)))
    scene = replace(scene, tracks=(truck,))
    # Without its asset the mesh is rebuilt from the coefficients in the tanker's shape space.
    back = scene_from_dict(json.loads(json.dumps(capture_dict(scene, tmp_path, None))), tmp_path)
    assert back.tracks[0].template == "tanker" and back.tracks[0].vehicle_class == "truck"
    assert np.allclose(back.tracks[0].mesh.vertices, truck.mesh.vertices, atol=1e-5)
    path = export_scene(scene, tmp_path / "scene.usda")[-1]
    assert read_usd_scene(path).tracks[0].template == "tanker"
