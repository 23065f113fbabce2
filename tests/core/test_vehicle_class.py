"""The vehicle class from body type and size; COCO's label only picks between truck and bus."""

from __future__ import annotations

import numpy as np
import pytest

from core.types import VEHICLE_CLASSES, VEHICLE_TYPES
from core.vehicle_class import KITTI_CLASS, apparent_height_m, body_type_class, is_large, reconstructed_class


def test_a_4m_hatchback_is_a_car_whatever_coco_said():
    for label in ("bus", "truck", "car", None):
        assert reconstructed_class("hatchback", np.array([4.0, 1.75, 1.45]), label) == "car"
    assert reconstructed_class("van", np.array([5.0, 1.9, 2.2]), "bus") == "van"
    assert reconstructed_class("suv", np.array([4.7, 1.9, 1.75]), "truck") == "car"


def test_large_vehicles_are_trucks_or_buses():
    box_truck = np.array([7.5, 2.4, 3.3])
    assert is_large(box_truck)
    assert reconstructed_class("van", box_truck, "truck") == "truck"
    assert reconstructed_class("van", box_truck, None) == "truck"
    assert reconstructed_class("van", np.array([12.0, 2.5, 3.1]), "bus") == "bus"
    assert reconstructed_class("van", np.array([5.2, 2.0, 2.6]), "car") == "truck"  # tall: not a van's size


def test_body_types_and_kitti_names_cover_the_vocabulary():
    assert {body_type_class(t) for t in VEHICLE_TYPES} == {"car", "van"}
    assert set(KITTI_CLASS) == set(VEHICLE_CLASSES)
    assert KITTI_CLASS["car"] == "Car" and KITTI_CLASS["van"] == "Van" and KITTI_CLASS["truck"] == "Truck"
    with pytest.raises(ValueError):
        body_type_class("lorry")


def test_apparent_height():
    assert apparent_height_m(70.0, 30.0, 700.0) == pytest.approx(3.0)
    assert np.isnan(apparent_height_m(70.0, float("nan"), 700.0))
