"""The multi-scale preset finds 20-px-tall cars the wide whole-image pass misses (real SSD, rendered car)."""

from __future__ import annotations

import pytest

from perceive.detect import make_detector
from tests.perceive.detect.conftest import paste_car

pytestmark = pytest.mark.slow


def _found(detector, image, box) -> bool:
    return any(abs(d.box_xyxy[0] - box[0]) < 8 and abs(d.box_xyxy[3] - box[3]) < 6 for d in detector.detect(image))


def test_20px_car_found_by_multiscale_not_by_the_wide_pass(car_scene):
    crop, background = car_scene
    multi, wide = make_detector("ssd-mobilenet", "multiscale"), make_detector("ssd-mobilenet", "default")
    hits = {"multiscale": 0, "default": 0}
    for x0 in (400, 450, 500, 560, 800):  # on the horizon band, left of, at and right of the centre
        img, box = paste_car(crop, background, x0, 175, 20)
        hits["multiscale"] += _found(multi, img, box)
        hits["default"] += _found(wide, img, box)
    assert hits["multiscale"] >= 4, hits
    assert hits["multiscale"] > hits["default"], hits
