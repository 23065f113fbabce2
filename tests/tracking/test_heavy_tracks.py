"""A track fitted with a heavy template keeps that template's shape space and class."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.tracking.scenario import box_mesh
from tracking.config import DEFAULT
from tracking.finalize import finalize
from tracking.fusion import majority_template
from tracking.tracker import Tracker
from tracking.types import T_from_xyz_yaw, TrackObservation


def run(observations_per_frame):
    tr = Tracker(DEFAULT)
    for k, obs in enumerate(observations_per_frame):
        tr.update(obs, k, 0.1 * k)
    calls = []

    def mesh_fn(shape, template="car"):
        calls.append(template)
        return box_mesh(shape)

    return finalize(tr, mesh_fn), calls


def observation(k, template, coeffs, conf, y=2.0):
    return TrackObservation(T_world_from_vehicle=T_from_xyz_yaw(np.array([20.0 + k, y, 0.0]), 0.0),
                            confidence=conf, shape_coeffs=np.asarray(coeffs, np.float32),
                            dimensions_lwh=np.array([7.4, 2.5, 3.3] if template != "car" else [5.0, 1.9, 2.2],
                                                    np.float32),
                            vehicle_type="van", template=template)


def test_a_truck_track_is_a_truck_with_its_templates_shape():
    # Two early frames fitted with the car template (its shape space has another size), six with the
    # box-truck template; a car drives beside it, so re-identification compares the two tracks.
    frames = [[observation(k, "car" if k < 2 else "box_truck", [5.0, 5.0, 5.0] if k < 2 else [1.0, -1.0], 0.6),
               observation(k, "car", [0.0, 0.0, 0.0], 0.8, y=-12.0)] for k in range(8)]
    truck, car = sorted(run(frames)[0], key=lambda t: -t.translations[0, 1])
    calls = run(frames)[1]
    assert truck.vehicle_class == "truck" and car.vehicle_class is None and sorted(calls) == ["box_truck", "car"]
    assert truck.template == "box_truck" and car.template == "car"
    track = truck
    assert np.allclose(track.shape_coeffs, [1.0, -1.0]) and np.allclose(track.dimensions_lwh, [7.4, 2.5, 3.3])


def test_a_car_track_stays_a_car_and_the_mesh_function_is_called_as_before():
    (track,), calls = run([[observation(k, "car", [0.5, 0.0], 0.8)] for k in range(6)])
    assert track.vehicle_class is None and calls == ["car"]


def test_majority_template_weighs_by_confidence_and_refuses_unknown_templates():
    obs = [observation(0, "bus", [0, 0], 0.9), observation(1, "tanker", [0, 0], 0.3), observation(2, "tanker", [0, 0], 0.3)]
    assert majority_template(obs) == "bus" and majority_template([]) == "car"
    with pytest.raises(ValueError, match="template"):
        observation(0, "lorry", [0, 0], 0.5)
