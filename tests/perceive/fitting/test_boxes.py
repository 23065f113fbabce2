"""Tight boxes from the dense head's mask and part layout, on generated car-like maps."""

from __future__ import annotations

import numpy as np
import pytest

from core.types import PART_NAMES, DenseCorrespondence, Detection
from perceive.fitting.boxes import tight_box, truncation

IMAGE_WH = (1242, 375)
REGION = (100.0, 100.0, 228.0, 228.0)  # 64 cells of 2 px
PART = {name: PART_NAMES.index(name) + 1 for name in PART_NAMES}


def _side_view_car(shadow_rows: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(64, 64) mask and part map of a car seen from its left, cells 8..56 wide and 20..44 tall:
    roof and windows on top, doors and fenders below, wheels at the bottom (rows 38..43); then
    ``shadow_rows`` rows of road the mask took in, labelled as doors."""
    part = np.zeros((64, 64), np.uint8)
    part[20:28, 18:46] = PART["roof"]
    part[28:38, 8:56] = PART["left_doors"]
    part[28:38, 8:18] = PART["left_front_fender"]
    part[38:44, 8:56] = PART["chassis"]
    part[38:44, 12:20] = PART["wheel_front_left"]
    part[38:44, 44:52] = PART["wheel_rear_left"]
    part[44:44 + shadow_rows, 6:58] = PART["left_doors"]
    return part > 0, part


def _dense(det_box, mask, part) -> DenseCorrespondence:
    return DenseCorrespondence(detection=Detection(np.asarray(det_box, np.float32), 0.8, "car", "ssd-mobilenet"),
                               box_xyxy=np.asarray(REGION, np.float32), mask=mask, part=part,
                               uv=np.full(mask.shape + (2,), np.nan, np.float32),
                               type_probs=np.full(7, 1 / 7, np.float32))


def test_a_loose_box_is_tightened_to_the_vehicle_mask_and_ignores_a_neighbour():
    mask, part = _side_view_car()
    true_box = np.array([116.0, 140.0, 212.0, 188.0])  # outer cell edges of the car
    # A neighbour's blob in the top right corner, apart from the car and mostly outside the detector
    # box: the whole mask's box would reach up to y = 128 and right to x = 228.
    mask[14:20, 54:64] = True
    part[14:20, 54:64] = PART["rear_face"]
    # The detector's box: 14-20% too large on each side (both within the 25% trust margin).
    loose = true_box + np.array([-15.0, -8.0, 14.0, 9.0])
    tb = tight_box(_dense(loose, mask, part), IMAGE_WH)
    assert tb.from_mask.all() and not tb.truncated.any()
    assert np.abs(tb.box_xyxy - true_box).max() <= 1.0, tb.box_xyxy


def test_the_bottom_edge_is_the_lowest_wheel_not_the_road_below_it():
    mask, part = _side_view_car(shadow_rows=6)  # 12 px of road under the wheels, a quarter of the height
    tb = tight_box(_dense((114, 138, 214, 192), mask, part), IMAGE_WH)
    assert tb.box_xyxy[3] == pytest.approx(188.0) and tb.from_mask[3]
    # A thin fringe under the wheels (within 10% of the height) is the wheel's own edge: kept.
    mask, part = _side_view_car(shadow_rows=2)
    tb = tight_box(_dense((114, 138, 214, 192), mask, part), IMAGE_WH)
    assert tb.box_xyxy[3] == pytest.approx(192.0)


def test_the_top_edge_is_the_roof_not_background_above_it():
    mask, part = _side_view_car()
    # Six rows over the roof taken into the mask as "hood": a quarter of the height, not the car.
    mask[14:20, 18:46] = True
    part[14:20, 18:46] = PART["hood"]
    tb = tight_box(_dense((114, 128, 214, 190), mask, part), IMAGE_WH)
    assert tb.box_xyxy[1] == pytest.approx(140.0) and tb.from_mask[1]


def test_a_mask_running_into_the_border_is_truncated_there_even_if_the_detector_stopped_short():
    mask, part = _side_view_car()
    # The region starts left of the image: the car's cells 8..56 span x = -4..92.
    region = (-20.0, 100.0, 108.0, 228.0)
    d = DenseCorrespondence(detection=Detection(np.array([6, 138, 92, 190], np.float32), 0.8, "car", "ssd-mobilenet"),
                            box_xyxy=np.asarray(region, np.float32), mask=mask, part=part,
                            uv=np.full(mask.shape + (2,), np.nan, np.float32), type_probs=np.full(7, 1 / 7, np.float32))
    tb = tight_box(d, IMAGE_WH)
    assert tb.truncated[0] and not tb.from_mask[0] and tb.box_xyxy[0] == 0.0
    assert tb.edge_weights()[0] == 0.0 and tb.from_mask[1:].all()
    assert tb.box_xyxy[2] == pytest.approx(92.0)  # the right edge: the mask's (cell 56 -> x = 92)


def test_truncation_is_the_share_of_the_amodal_box_outside_the_image():
    assert truncation(np.array([10.0, 10.0, 110.0, 60.0]), IMAGE_WH) == 0.0
    assert truncation(np.array([-100.0, 10.0, 100.0, 60.0]), IMAGE_WH) == pytest.approx(0.5)
    assert truncation(np.array([-300.0, 10.0, -100.0, 60.0]), IMAGE_WH) == 1.0
    with pytest.raises(ValueError):
        truncation(np.array([10.0, 10.0, 10.0, 60.0]), IMAGE_WH)
