"""`permo perceive --kitti` types: KITTI classes from the reconstruction (body type and size), not COCO."""

from __future__ import annotations

import numpy as np

from core.geometry import make_T
from core.types import Detection, VehicleFit, VehicleMesh
from perceive.folder import fit_class, kitti_line

FY = 700.0


def _fit(vehicle_type, dims_lwh, box_height_px, label, depth_m=20.0):
    mesh = VehicleMesh(vertices=np.zeros((3, 3), np.float32), faces=np.array([[0, 1, 2]], np.int32),
                       face_part=np.zeros(1, np.int16), uv=np.zeros((3, 2), np.float32),
                       uv_faces=np.array([[0, 1, 2]], np.int32))
    box = np.array([500.0, 150.0, 560.0, 150.0 + box_height_px], np.float32)
    return VehicleFit(T_cam_from_vehicle=make_T(np.eye(3), [0.0, 1.6, depth_m]), shape_coeffs=np.zeros(1, np.float32),
                      dimensions_lwh=np.asarray(dims_lwh, np.float32), vehicle_type=vehicle_type, mesh=mesh,
                      confidence=0.8, detection=Detection(box, 0.9, label, "ssd-mobilenet"))


def test_hatchback_coco_called_bus_is_a_kitti_car():
    fit = _fit("hatchback", (4.0, 1.75, 1.45), 1.45 * FY / 20.0, "bus")
    assert fit_class(fit, FY) == "car"
    assert kitti_line(fit, np.zeros(3), FY).split()[0] == "Car"


def test_truck_fitted_with_a_van_template_stays_a_truck_by_its_image_height():
    # The car-sized templates fit a box truck as a 2.2 m van; its box at 20 m says it is 3.2 m tall.
    fit = _fit("van", (5.0, 1.9, 2.2), 3.2 * FY / 20.0, "truck")
    assert fit_class(fit, FY) == "truck"
    assert kitti_line(fit, np.zeros(3), FY).split()[0] == "Truck"
    van = _fit("van", (5.0, 1.9, 2.2), 2.2 * FY / 20.0, "truck")
    assert kitti_line(van, np.zeros(3), FY).split()[0] == "Van"


def test_box_height_counts_only_where_the_detector_says_truck_or_bus():
    # A far hatchback whose fitted depth is too large for its box: by the box it would be 2.6 m tall.
    far = _fit("hatchback", (4.0, 1.6, 1.55), 2.6 * FY / 80.0, "car", depth_m=80.0)
    assert fit_class(far, FY) == "car"
