"""The multi-scale preset finds 20-px-tall cars the wide whole-image pass misses (real SSD, rendered car)."""

from __future__ import annotations

import cv2
import pytest

from perceive.detect import make_detector

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def scene():
    """A car crop from one synthetic KITTI-rig render (the largest vehicle) and another render's image
    as the background: both generated, deterministic by seed."""
    from perceive.vehicle_model import load_default_model
    from synth.dataset import camera_rig
    from synth.sample import ShapeSource, generate_sample

    shapes, rig = ShapeSource(load_default_model()), camera_rig("kitti")
    s = generate_sample(shapes, rig, seed=3, index=1, min_vehicles=1, max_vehicles=4)
    x1, y1, x2, y2 = (round(c) for c in max((v.box_visible for v in s.vehicles),
                                              key=lambda b: (b[3] - b[1]) * (b[2] - b[0])))
    assert y2 - y1 > 100  # a near car: its crop is a good look at a car
    crop = s.rgb[y1:y2, x1:x2]
    background = generate_sample(shapes, rig, seed=3, index=0, min_vehicles=1, max_vehicles=4).rgb
    return crop, background


def _found(detector, image, box) -> bool:
    return any(abs(d.box_xyxy[0] - box[0]) < 8 and abs(d.box_xyxy[3] - box[3]) < 6 for d in detector.detect(image))


def test_20px_car_found_by_multiscale_not_by_the_wide_pass(scene):
    crop, background = scene
    h = 20
    small = cv2.resize(crop, (round(crop.shape[1] * h / crop.shape[0]), h), interpolation=cv2.INTER_AREA)
    multi, wide = make_detector("ssd-mobilenet", "multiscale"), make_detector("ssd-mobilenet", "default")
    hits = {"multiscale": 0, "default": 0}
    for x0 in (400, 450, 500, 560, 800):  # on the horizon band, left of, at and right of the centre
        img = background.copy()
        y0 = 175
        img[y0:y0 + h, x0:x0 + small.shape[1]] = small
        box = (x0, y0, x0 + small.shape[1], y0 + h)
        hits["multiscale"] += _found(multi, img, box)
        hits["default"] += _found(wide, img, box)
    assert hits["multiscale"] >= 4, hits
    assert hits["multiscale"] > hits["default"], hits
