"""synth draws trucks and buses from the heavy templates when asked, and labels them as such."""

from __future__ import annotations

import numpy as np
import pytest

from core.types import CameraIntrinsics
from perceive.vehicle_model import load_default_model
from synth.dataset import CameraRig
from synth.sample import ShapeSource, generate_sample, kitti_fields, vehicle_json

CAM = CameraIntrinsics(fx=360.8, fy=360.8, cx=304.8, cy=86.5, width=621, height=188)


@pytest.fixture(scope="module")
def model():
    return load_default_model()


def test_heavy_share_one_draws_only_heavy_vehicles_of_heavy_size(model):
    shapes = ShapeSource(model, heavy_share=1.0)
    rng = np.random.default_rng(0)
    specs = [shapes.sample(rng, False) for _ in range(9)]
    assert {s.template for s in specs} <= {"box_truck", "tanker", "bus"} and len({s.template for s in specs}) > 1
    assert all(s.dims[0] > 6.0 and s.dims[2] > 3.0 for s in specs)
    with pytest.raises(ValueError, match="heavy_share"):
        ShapeSource(model, heavy_share=1.5)


def test_without_heavy_vehicles_the_draws_are_unchanged(model):
    a = [ShapeSource(model).sample(np.random.default_rng(3), False) for _ in range(2)]
    b = [ShapeSource(model, heavy_share=0.0).sample(np.random.default_rng(3), False) for _ in range(2)]
    assert all(x.template == "car" and np.array_equal(x.coeffs, y.coeffs) for x, y in zip(a, b))


def test_a_rendered_truck_is_labelled_a_truck_with_its_template(model):
    rig = CameraRig("small", CAM, 1.65)
    s = generate_sample(ShapeSource(model, heavy_share=1.0), rig, seed=5, index=0, min_vehicles=1, max_vehicles=2)
    assert s.vehicles
    for v in s.vehicles:
        rec = vehicle_json(v, CAM, [])
        assert rec["template"] == v.spec.template and kitti_fields(v, CAM)["type"] == "Truck"
        assert rec["dimensions_lwh"][0] > 6.0
