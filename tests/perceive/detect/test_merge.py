"""IoU, class-aware NMS, tile layout and tile-border merging on hand-made boxes."""

from __future__ import annotations

import numpy as np
import pytest

from core.geometry import box_iou
from perceive.detect import DEFAULT, FAST, MULTISCALE, TILED, DetectorConfig, tile_boxes
from perceive.detect.merge import cut_by_tile_border, merge_detections, nms


def test_iou_hand_worked():
    a = np.array([[0, 0, 10, 10]])
    b = np.array([[5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 10, 10]])
    np.testing.assert_allclose(box_iou(a, b), [[50 / 150, 0.0, 1.0]])


def test_nms_suppresses_overlap_keeps_order():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60], [0, 0, 10, 9]])
    scores = np.array([0.6, 0.9, 0.5, 0.3])
    keep = nms(boxes, scores, 0.5)
    # box 1 (0.9) suppresses 0 (IoU 9/11) and 3 (IoU 81/109 > 0.5); box 2 is elsewhere.
    assert keep.tolist() == [1, 2]


def test_nms_threshold_is_strict():
    boxes = np.array([[0, 0, 10, 10], [5, 0, 15, 10]])  # IoU exactly 1/3
    assert nms(boxes, [0.9, 0.8], 1 / 3).tolist() == [0, 1]
    assert nms(boxes, [0.9, 0.8], 0.3).tolist() == [0]


def test_nms_is_class_aware():
    boxes = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]])
    labels = np.array(["car", "truck", "car"], dtype=object)
    keep = nms(boxes, [0.9, 0.8, 0.7], 0.5, labels)
    assert keep.tolist() == [0, 1]
    assert nms(boxes, [0.9, 0.8, 0.7], 0.5).tolist() == [0]


def test_nms_empty():
    assert nms(np.zeros((0, 4)), np.zeros(0), 0.5).size == 0


def test_tile_layout_squares_on_band():
    cfg = DetectorConfig(full_input=None, tile_columns=3, tile_side_frac=0.8, tile_center_frac=0.5,
                         tile_span_frac=0.7)
    t = tile_boxes(1242, 375, cfg)
    assert t.shape == (3, 4)
    side = t[:, 2] - t[:, 0]
    assert np.all(side == 300) and np.all(t[:, 3] - t[:, 1] == 300)
    assert np.all(t[:, 1] == 38)  # centred on y = 187.5
    span = t[-1, 2] - t[0, 0]
    assert abs(span - 0.7 * 1242) <= 1 and abs((t[0, 0] + t[-1, 2]) / 2 - 621) <= 1  # centred span
    assert np.all(t[1:, 0] < t[:-1, 2])  # neighbours overlap
    # a span wider than the tiles can cover shrinks: no gaps
    wide = tile_boxes(1242, 375, DetectorConfig(full_input=None, tile_columns=3, tile_side_frac=0.8))
    assert wide[-1, 2] - wide[0, 0] == 900 and np.all(wide[1:, 0] <= wide[:-1, 2])
    full = tile_boxes(1242, 375, DetectorConfig(full_input=None, tile_columns=4, tile_side_frac=1.0))
    assert full[0, 0] == 0 and full[-1, 2] == 1242 and np.all(full[:, 1] == 0) and np.all(full[:, 3] == 375)


def test_tile_layout_clamped_and_empty():
    assert tile_boxes(1242, 375, FAST).shape == (0, 4)
    t = tile_boxes(200, 400, DetectorConfig(full_input=None, tile_columns=2, tile_side_frac=1.0))
    assert np.all(t[:, 2] - t[:, 0] == 200) and np.all(t >= 0) and np.all(t[:, 2] <= 200) and np.all(t[:, 3] <= 400)


def test_presets_and_validation():
    assert DEFAULT.full_pass_size(1242, 375) == (1008, 304)
    assert FAST.full_pass_size(1242, 375) == (300, 300)
    assert TILED.tile_columns == 3
    t = tile_boxes(1242, 375, MULTISCALE)
    assert len(t) == 7 and np.all(t[:, 2] - t[:, 0] == 150) and np.all(t[1:, 0] <= t[:-1, 2] - 25)  # 2x zoom, overlap
    with pytest.raises(ValueError):
        DetectorConfig(tile_max_box_frac=0.0)
    with pytest.raises(ValueError):
        DetectorConfig(tile_score_threshold=1.5)
    with pytest.raises(ValueError):
        DetectorConfig(full_input=None, tile_columns=0)
    with pytest.raises(ValueError):
        DetectorConfig(score_threshold=1.5)


TILES = np.array([[0, 0, 300, 300], [250, 0, 550, 300]])


def test_cut_by_internal_border_only():
    boxes = np.array([[260, 50, 300, 90],    # tile 0, touches its right edge (x=300, internal)
                      [0, 50, 40, 90],       # tile 0, touches the image's left edge: not cut
                      [250, 50, 290, 90],    # tile 1, touches its left edge (x=250, internal)
                      [260, 50, 300, 90]])   # whole-image pass: never cut
    cut = cut_by_tile_border(boxes, TILES, np.array([0, 0, 1, -1]), 550, 300, margin=3.0)
    assert cut.tolist() == [True, False, True, False]


def test_merge_drops_cut_fragment_covered_by_whole_car():
    # A car spanning x 240..330 crosses tile 0's right border: tile 0 sees a fragment 240..300,
    # tile 1 sees the whole car, the full-image pass sees it too with a lower score.
    boxes = np.array([[240, 100, 300, 140],   # fragment, tile 0 (high score, would survive NMS: IoU 0.67)
                      [252, 100, 330, 140],   # tile 1: starts at its left border (cut), covered by the full pass
                      [241, 101, 331, 141],   # full-image pass
                      [400, 100, 440, 140]])  # another car, tile 1
    scores = np.array([0.95, 0.6, 0.7, 0.8])
    labels = np.array(["car"] * 4, dtype=object)
    keep, _ = merge_detections(boxes, scores, labels, np.array([0, 1, -1, 1]), TILES, 550, 300, 0.5)
    assert keep.tolist() == [3, 2]


def test_merge_keeps_uncovered_fragment_and_other_classes():
    boxes = np.array([[240, 100, 300, 140], [244, 100, 300, 140]])  # IoU 0.93
    labels = np.array(["car", "truck"], dtype=object)
    keep, _ = merge_detections(boxes, np.array([0.9, 0.5]), labels, np.array([0, 0]), TILES, 550, 300, 0.5,
                            cross_class_iou=1.0)
    assert sorted(keep.tolist()) == [0, 1]
    # with the cross-class pass one vehicle keeps one label
    keep, _ = merge_detections(boxes, np.array([0.5, 0.9]), labels, np.array([0, 0]), TILES, 550, 300, 0.5)
    assert keep.tolist() == [1]
    # a car and a truck side by side (IoU 0.6) both stay
    side = np.array([[0, 0, 100, 100], [25, 0, 125, 100]])
    keep, _ = merge_detections(side, np.array([0.9, 0.8]), labels, np.array([-1, -1]), TILES, 550, 300, 0.5)
    assert sorted(keep.tolist()) == [0, 1]


def test_merge_joins_halves_of_a_car_on_a_tile_border():
    # A car 220..330 across the 50-px overlap of tiles 0 and 1, seen by neither whole: tile 0 sees its
    # left part up to its right edge (x=300), tile 1 its right part from its left edge (x=250) on. No
    # larger box covers either half; one box, the union, must come out, not two.
    boxes = np.array([[220, 100, 300, 130],   # tile 0, cut on the right
                      [250, 101, 330, 131],   # tile 1, cut on the left
                      [400, 100, 440, 140]])  # another car, whole, tile 1
    labels = np.array(["car"] * 3, dtype=object)
    keep, out = merge_detections(boxes, np.array([0.6, 0.7, 0.8]), labels, np.array([0, 1, 1]), TILES, 550, 300,
                                 0.9, cross_class_iou=0.9)
    assert keep.tolist() == [2, 1]
    np.testing.assert_array_equal(out[1], [220, 100, 330, 131])
    # halves of different labels or rows are different vehicles: both stay
    keep, _ = merge_detections(boxes[:2], np.array([0.6, 0.7]), np.array(["car", "truck"], dtype=object),
                               np.array([0, 1]), TILES, 550, 300, 0.9, cross_class_iou=0.99)
    assert sorted(keep.tolist()) == [0, 1]
    low = boxes[:2] + np.array([[0, 0, 0, 0], [0, 20, 0, 20]])
    keep, _ = merge_detections(low, np.array([0.6, 0.7]), labels[:2], np.array([0, 1]), TILES, 550, 300, 0.9)
    assert sorted(keep.tolist()) == [0, 1]
