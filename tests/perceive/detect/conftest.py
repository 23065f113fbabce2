"""A rendered car and a rendered road background, for the detection tests that run the real SSD."""

from __future__ import annotations

import cv2
import numpy as np
import pytest


@pytest.fixture(scope="session")
def car_scene():
    """(car crop, background image): the largest vehicle of one synthetic KITTI-rig render and another
    render's image, both generated and deterministic by seed."""
    from perceive.vehicle_model import load_default_model
    from synth.dataset import camera_rig
    from synth.sample import ShapeSource, generate_sample

    shapes, rig = ShapeSource(load_default_model()), camera_rig("kitti")
    s = generate_sample(shapes, rig, seed=3, index=1, min_vehicles=1, max_vehicles=4)
    x1, y1, x2, y2 = (round(c) for c in max((v.box_visible for v in s.vehicles),
                                              key=lambda b: (b[3] - b[1]) * (b[2] - b[0])))
    assert y2 - y1 > 100  # a near car: its crop is a good look at a car
    background = generate_sample(shapes, rig, seed=3, index=0, min_vehicles=1, max_vehicles=4).rgb
    return s.rgb[y1:y2, x1:x2], background


def paste_car(crop: np.ndarray, background: np.ndarray, x0: int, y0: int, height_px: int):
    """The background with the car crop shrunk to ``height_px`` at (x0, y0); returns (image, box)."""
    small = cv2.resize(crop, (round(crop.shape[1] * height_px / crop.shape[0]), height_px),
                       interpolation=cv2.INTER_AREA)
    img = background.copy()
    img[y0:y0 + height_px, x0:x0 + small.shape[1]] = small
    return img, np.array([x0, y0, x0 + small.shape[1], y0 + height_px], np.float64)
