"""The class of a vehicle (``core.types.VEHICLE_CLASSES``: car, van, truck, bus), decided once, here.

The class follows from the reconstruction, not from the 2D detector: the body type the dense head
reads (``core.types.VEHICLE_TYPES``) says car or van, and the metric size says whether the vehicle
is large (a truck or a bus). COCO's label is not trusted on its own (it calls SUVs "truck" and
hatchbacks seen from behind "bus"); it only chooses between the two large classes, once the size
says the vehicle is large. A 4 m hatchback is therefore never a truck.

Foreign vocabularies are mapped at their I/O edge from this one (``KITTI_CLASS``).
"""

from __future__ import annotations

import numpy as np

from core.types import VEHICLE_TYPES, VehicleFit

LARGE_LENGTH_M = 6.0
"""A vehicle at least this long (metres) is large: the longest vans and pickups are about 5.9 m."""
LARGE_HEIGHT_M = 2.5
"""... or at least this tall (metres): high-roof vans reach about 2.5 m, box trucks and buses 3 m and more."""

TEMPLATE_CLASS: dict[str, str] = {"box_truck": "truck", "tanker": "truck", "bus": "bus"}
"""Class of a vehicle fitted with a heavy template (``core.types.VEHICLE_TEMPLATES`` other than car)."""
CLASS_TEMPLATES: dict[str, tuple[str, ...]] = {"truck": ("box_truck", "tanker"), "bus": ("bus",)}
"""The heavy templates a vehicle of a large class is (re)fitted with; the best fit is kept."""

KITTI_CLASS: dict[str, str] = {"car": "Car", "van": "Van", "truck": "Truck", "bus": "Truck"}
"""KITTI object class of each of ``core.types.VEHICLE_CLASSES``. KITTI has no bus class; its large road vehicles are
``Truck`` (``Tram`` is for rail vehicles)."""


def body_type_class(vehicle_type: str) -> str:
    """The class a body type implies: van for ``van``, car for the others (pickups, SUVs and MPVs
    are cars, as in KITTI's Car class)."""
    if vehicle_type not in VEHICLE_TYPES:
        raise ValueError(f"unknown vehicle type {vehicle_type!r}; expected one of {VEHICLE_TYPES}")
    return "van" if vehicle_type == "van" else "car"


def is_large(dimensions_lwh: np.ndarray) -> bool:
    """Whether (length, width, height) in metres is a truck's or a bus's size."""
    L, _, H = (float(v) for v in np.asarray(dimensions_lwh, np.float64).reshape(3))
    return L >= LARGE_LENGTH_M or H >= LARGE_HEIGHT_M


def reconstructed_class(vehicle_type: str, dimensions_lwh: np.ndarray, detector_label: str | None = None) -> str:
    """The class of a reconstructed vehicle: its body type's class when its size is a car's or a
    van's, else ``bus`` where the detector said bus and ``truck`` otherwise.

    ``dimensions_lwh``: the vehicle's metric size (the fitted one, or larger where the image shows
    more, see :func:`apparent_height_m`)."""
    if not is_large(dimensions_lwh):
        return body_type_class(vehicle_type)
    return "bus" if detector_label == "bus" else "truck"


def apparent_height_m(box_height_px: float, depth_m: float, fy_px: float) -> float:
    """Metric height of an image box at a depth (pinhole): a vehicle fitted with a car-sized template
    but standing on the road at ``depth_m`` with a box this tall is at least this tall."""
    if not (np.isfinite(box_height_px) and np.isfinite(depth_m) and fy_px > 0):
        return float("nan")
    return float(box_height_px) * max(float(depth_m), 0.0) / float(fy_px)


def fit_class(fit: VehicleFit, fy: float) -> str:
    """The vehicle class of one fit. A fit with a heavy template is its template's class. A car-template
    fit is :func:`reconstructed_class` of its body type and size, where, when the detector also says
    truck or bus, the size is at least as tall as its box at its depth (a truck fitted with the car
    template stays as tall as the image shows it). Not otherwise: far away the fitted depth is
    uncertain, and on the KITTI frames a 23-px hatchback placed at 82 m came out 2.6 m tall by its
    box. ``fy``: the camera's focal length, pixels."""
    if fit.template in TEMPLATE_CLASS:
        return TEMPLATE_CLASS[fit.template]
    dims = np.asarray(fit.dimensions_lwh, np.float64).copy()
    label = None if fit.detection is None else fit.detection.label
    if label in ("truck", "bus"):
        b = fit.detection.box_xyxy
        h_img = apparent_height_m(float(b[3] - b[1]), float(fit.T_cam_from_vehicle[2, 3]), fy)
        if np.isfinite(h_img):
            dims[2] = max(dims[2], h_img)
    return reconstructed_class(fit.vehicle_type, dims, label)
