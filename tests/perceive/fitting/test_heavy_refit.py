"""Trucks and buses rendered with exact labels are refitted with their own templates."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.network.oracle import dense_from_labels
from core.geometry import kitti_box_to_T_cam_from_vehicle
from core.road import ground_plane
from core.types import CameraIntrinsics, Detection
from core.vehicle_class import fit_class
from perceive.fitting.config import PRESETS
from perceive.fitting.fit import Fitter
from perceive.fitting.heavy_refit import HeavyRefitter
from perceive.render.scene import RenderVehicle, SceneGeometry
from perceive.vehicle_model import load_default_model
from perceive.vehicle_model.heavy import heavy_model

CAM = CameraIntrinsics(fx=721.5, fy=721.5, cx=609.6, cy=172.9, width=1242, height=375)
GROUND = ground_plane(1.65)


@pytest.fixture(scope="module")
def fitters():
    return Fitter(load_default_model(), PRESETS["lm"]), HeavyRefitter(PRESETS["lm"])


def render(mesh, xyz, ry, label, vtype="van"):
    """(true pose, dense result) of one mesh rendered with exact part and UV labels."""
    T = kitti_box_to_T_cam_from_vehicle(np.asarray(xyz, float), ry)
    geo = SceneGeometry(CAM, [RenderVehicle(mesh, T)])
    lab = geo.labels(geo.hits(geo.rasterize()))
    ys, xs = np.nonzero(lab.instance == 1)
    det = Detection(np.array([xs.min(), ys.min(), xs.max(), ys.max()], float), 0.9, label, "gt")
    return T, dense_from_labels(lab.instance.astype(np.int32), lab.part, lab.uv, 1, det, vtype)


# (template, position, ry, COCO label): the bus is called a truck by the detector, the box truck a car.
CASES = [("box_truck", (3.0, 1.65, 18.0), 0.5, "truck"), ("tanker", (-4.0, 1.65, 25.0), -2.3, "truck"),
         ("bus", (2.0, 1.65, 30.0), -0.3, "truck"), ("box_truck", (-3.0, 1.65, 14.0), 3.0, "car")]


@pytest.mark.parametrize("case", range(len(CASES)))
def test_a_rendered_heavy_vehicle_is_reconstructed_with_its_template(fitters, case):
    car, heavy = fitters
    template, xyz, ry, label = CASES[case]
    model = heavy_model(template)
    mesh = model.mesh(model.sample_coeffs("van", np.random.default_rng(case)))
    T, dense = render(mesh, xyz, ry, label)
    first = car.fit(dense, CAM, ground=GROUND)
    assert first.template == "car"
    fit = heavy.refit(first, dense, CAM, ground=GROUND)
    true = model.dimensions(mesh.vertices)
    assert fit.template == template and fit_class(fit, CAM.fy) == {"bus": "bus"}.get(template, "truck")
    assert np.all(np.abs(fit.dimensions_lwh - true) / true < 0.15), (fit.dimensions_lwh, true)
    # The car template leaves it too short: the car fit's size is not what is kept.
    assert abs(fit.dimensions_lwh[0] - true[0]) < abs(first.dimensions_lwh[0] - true[0])
    assert np.linalg.norm(fit.T_cam_from_vehicle[:3, 3] - T[:3, 3]) < 0.1 * np.linalg.norm(T[:3, 3])
    assert heavy.implausibility(fit, CAM, GROUND, _sanity()) is None


def test_a_car_the_detector_calls_a_truck_keeps_the_car_template(fitters):
    car, heavy = fitters
    model = load_default_model()
    mesh = model.mesh(model.sample_coeffs("hatchback", np.random.default_rng(4)))
    _, dense = render(mesh, (1.0, 1.65, 12.0), 0.8, "truck", "hatchback")
    first = car.fit(dense, CAM, ground=GROUND)
    assert heavy.refit(first, dense, CAM, ground=GROUND) is first and fit_class(first, CAM.fy) == "car"


def _sanity():
    from perceive.fitting.sanity import SanityConfig

    return SanityConfig()


@pytest.mark.slow
def test_the_perceiver_keeps_a_rendered_box_truck_as_a_textured_truck():
    """Through the single-frame pipeline (KITTI size priors, sanity filter on): the car fit alone
    would be a van-sized vehicle; the refit is a box truck within 15% of its size, textured."""
    import dataclasses

    from core.types import Frame
    from perceive.pipeline import PerceiveConfig, Perceiver

    class NoDetector:
        def detect(self, image, frame_id=None):
            return []

    model = heavy_model("box_truck")
    mesh = model.mesh(model.sample_coeffs("van", np.random.default_rng(9)))
    _, dense = render(mesh, (2.5, 1.65, 16.0), 0.6, "truck")
    frame = Frame(index=0, time_s=0.0, image=np.full((CAM.height, CAM.width, 3), 90, np.uint8), camera=CAM)
    cfg = PerceiveConfig(initial_position="geometric")
    (vehicle,) = Perceiver(cfg, detector=NoDetector()).fit_dense(frame, [dense]).perception.vehicles
    true = model.dimensions(mesh.vertices)
    assert vehicle.fit.template == "box_truck" and vehicle.texture is not None
    assert np.all(np.abs(vehicle.fit.dimensions_lwh - true) / true < 0.15)
    without = Perceiver(dataclasses.replace(cfg, heavy_templates=False), detector=NoDetector())
    kept = without.fit_dense(frame, [dense], texture=False).perception.vehicles
    assert all(v.fit.template == "car" and v.fit.dimensions_lwh[0] < 0.9 * true[0] for v in kept)
