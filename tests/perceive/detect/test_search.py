"""Track-guided search: a car the detector misses is found again where its track predicts it."""

from __future__ import annotations

import numpy as np
import pytest

from core.geometry import box_iou
from core.types import Detection
from perceive.detect.search import SearchConfig, search_predicted, search_region


class BrightBlobDetector:
    """Finds the bright rectangle of a synthetic image, but only when it is at least 30 px tall in the
    image it is given (like an SSD that cannot see small cars)."""

    name = "blob"

    def detect(self, image_rgb, frame_id=None):
        ys, xs = np.nonzero(image_rgb[..., 0] > 128)
        if len(ys) == 0 or ys.max() - ys.min() + 1 < 30:
            return []
        box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], np.float32)
        return [Detection(box_xyxy=box, score=0.8, label="car", detector=self.name)]


def _frame(box):
    img = np.zeros((200, 400, 3), np.uint8)
    x1, y1, x2, y2 = box
    img[y1:y2, x1:x2] = 220
    return img


def test_car_missed_for_three_frames_is_found_by_the_search():
    det = BrightBlobDetector()
    for k in range(3):  # a 20-px car moving right; the track's prediction is a few pixels off
        true = np.array([150 + 6 * k, 90, 186 + 6 * k, 110])
        img = _frame(true)
        assert det.detect(img) == []  # the detector misses it in all three frames
        pred = true + np.array([-3, 2, -3, 2])
        found = search_predicted(img, [pred], det)
        assert len(found) == 1 and found[0].detector == "blob+search"
        assert box_iou(found[0].box_xyxy[None].astype(np.float64), true[None].astype(np.float64))[0, 0] > 0.95


def test_search_skips_detected_and_rejects_far_boxes():
    det = BrightBlobDetector()
    true = np.array([150, 90, 186, 110])
    img = _frame(true)
    have = [Detection(box_xyxy=true.astype(np.float32), score=0.9, label="car", detector="blob")]
    assert search_predicted(img, [true], det, have) == []  # already detected: not searched again
    far = np.array([300, 20, 336, 40])  # the track predicts the car where it is not
    assert search_predicted(img, [far], det) == []
    assert search_predicted(img, np.zeros((0, 4)), det) == []


def test_search_region_grows_and_clips():
    r = search_region(np.array([100, 50, 120, 70]), 400, 200, SearchConfig(context=1.0, min_region_px=8))
    assert r.tolist() == [80, 30, 140, 90]
    r = search_region(np.array([0, 0, 10, 10]), 400, 200, SearchConfig())
    assert r[0] == 0 and r[1] == 0 and r[2] - r[0] >= 32
    assert search_region(np.array([500, 50, 520, 70]), 400, 200, SearchConfig()) is None
    with pytest.raises(ValueError):
        SearchConfig(scale=0.5)


@pytest.mark.slow
def test_rendered_20px_car_missed_by_the_ssd_found_at_twice_the_scale(car_scene):
    from perceive.detect import make_detector
    from tests.perceive.detect.conftest import paste_car

    crop, background = car_scene
    ssd = make_detector("ssd-mobilenet", "default")
    img, true = paste_car(crop, background, 500, 175, 20)
    assert not any(box_iou(d.box_xyxy[None].astype(np.float64), true[None])[0, 0] >= 0.5 for d in ssd.detect(img))
    found = search_predicted(img, [true + [4, -2, 4, -2]], ssd, ssd.detect(img))
    assert len(found) == 1 and box_iou(found[0].box_xyxy[None].astype(np.float64), true[None])[0, 0] >= 0.6
