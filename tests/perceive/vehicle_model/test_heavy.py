"""Heavy-vehicle templates: box truck, tanker and bus on the car template's grid."""

from __future__ import annotations

import numpy as np
import pytest

from core.types import PART_NAMES
from perceive.vehicle_model import build_template
from perceive.vehicle_model.heavy import (
    HEAVY_KINDS,
    KIND_EXAMPLES,
    heavy_model,
    heavy_vertices,
    reference_heavy,
)
from perceive.vehicle_model.model import topology

# The sizes the kinds stand for (l, w, h in metres): a 7.5 t box truck, a rigid tanker, a 12 m bus.
NOMINAL_LWH = {"box_truck": (7.5, 2.5, 3.3), "tanker": (11.0, 2.55, 3.5), "bus": (12.0, 2.55, 3.2)}


@pytest.mark.parametrize("kind", HEAVY_KINDS)
def test_heavy_mean_shape_has_its_kinds_size_and_the_car_topology(kind):
    model = heavy_model(kind)
    car = build_template()
    assert np.array_equal(model.template.mesh.faces, car.mesh.faces)
    assert np.array_equal(model.template.mesh.face_part, car.mesh.face_part)
    dims = model.dimensions(model.vertices())
    assert np.all(np.abs(dims - NOMINAL_LWH[kind]) / NOMINAL_LWH[kind] < 0.1), dims
    ex = np.array([e[1:4] for e in KIND_EXAMPLES[kind]])
    assert np.all(dims >= ex.min(0) - 0.05) and np.all(dims <= ex.max(0) + 0.05)
    # Every body type gets the kind's size statistics (the car types say nothing about a truck).
    assert np.allclose(model.basis.type_dims_mean, model.basis.type_dims_mean[0])
    assert 1 <= model.num_components <= 8


@pytest.mark.parametrize("kind", HEAVY_KINDS)
def test_heavy_shapes_are_mirror_symmetric_and_stand_on_the_ground(kind):
    model = heavy_model(kind)
    rng = np.random.default_rng(0)
    v = model.vertices(rng.uniform(-2, 2, model.num_components).astype(np.float32)).astype(np.float64)
    m = model.template.mirror_vertex
    assert np.allclose(v[m] * [1, -1, 1], v, atol=1e-4)
    assert abs(v[:, 2].min()) < 1e-4


def test_bus_template_has_its_parts():
    mesh = heavy_model("bus").mesh()
    present = {PART_NAMES[p] for p in np.unique(mesh.face_part)}
    assert present == set(PART_NAMES)
    part = np.asarray(mesh.face_part)
    centres = np.asarray(mesh.vertices, np.float64)[mesh.faces].mean(1)
    L = float(np.ptp(mesh.vertices[:, 0]))
    # Windscreen at the very front and high up; doors along the side between the axles; four wheels.
    ws = centres[part == PART_NAMES.index("front_windshield")]
    assert ws[:, 0].min() > L / 2 - 0.6 and np.median(ws[:, 2]) > 1.5
    doors = centres[part == PART_NAMES.index("left_doors")]
    assert np.ptp(doors[:, 0]) > 4.0 and np.all(doors[:, 1] > 1.0)
    wheels = [centres[part == PART_NAMES.index(n)] for n in PART_NAMES if n.startswith("wheel_")]
    assert len(wheels) == 4 and all(len(w) > 0 for w in wheels)


def test_box_truck_cab_is_lower_than_its_cargo_box():
    p = reference_heavy("box_truck")
    v = heavy_vertices(p, topology())
    cab = v[v[:, 0] > p.cab_rear_x + 0.05]
    box = v[v[:, 0] < p.cab_rear_x - 1.5]
    assert cab[:, 2].max() == pytest.approx(p.cab_height, abs=0.05)
    assert box[:, 2].max() == pytest.approx(p.body.height, abs=0.01)
    assert box[:, 2].max() - cab[:, 2].max() > 0.3


def test_tanker_narrows_to_its_chassis_below_the_tank():
    p = reference_heavy("tanker")
    topo = topology()
    v = heavy_vertices(p, topo)[: topo.n_body]
    behind = v[:, 0] < p.cab_rear_x - 1.0
    low = behind & (v[:, 2] < p.load_bottom - 0.2)
    tank = behind & (np.abs(v[:, 2] - p.body.beltline_height) < 0.1)
    assert np.abs(v[low, 1]).max() < np.abs(v[tank, 1]).max() - 0.25
    # The tank's top is rounded: its edges stand lower than its crown.
    top = behind & (v[:, 2] > p.body.height - 0.5)
    assert np.abs(v[top, 1]).max() < 0.85 * p.body.width / 2


def test_heavy_parameters_outside_the_cab_range_are_refused():
    import dataclasses

    p = reference_heavy("box_truck")
    with pytest.raises(ValueError, match="cab height"):
        heavy_vertices(dataclasses.replace(p, cab_height=p.body.height + 0.5), topology())
