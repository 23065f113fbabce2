"""Overlay labels never overlap, and the legend shows every colour the overlay uses."""

from __future__ import annotations

import itertools

import numpy as np

from perceive.viz import (
    BOX_2D,
    BOX_3D,
    BOX_3D_FRONT,
    LABEL,
    legend_strip,
    overlay,
    part_palette,
    place_labels,
)


def _overlap(a, b) -> int:
    return max(0, min(a[2], b[2]) - max(a[0], b[0])) * max(0, min(a[3], b[3]) - max(a[1], b[1]))


def test_labels_of_bunched_distant_cars_do_not_overlap():
    # Eight small cars side by side near the horizon (KITTI-like 1242x375), boxes touching each other,
    # plus one near car: the labels "notchback 43.2m" (about 110 x 12 px) would all collide above the boxes.
    boxes = [np.array([560 + 14 * i, 170, 580 + 14 * i, 186]) for i in range(8)] + [np.array([100, 150, 400, 360])]
    sizes = [(110, 9)] * len(boxes)
    rects = place_labels(boxes, sizes, 1242, 375)
    assert len(rects) == len(boxes)
    for a, b in itertools.combinations(rects, 2):
        assert _overlap(a, b) == 0, (a, b)
    for x1, y1, x2, y2 in rects:
        assert 0 <= x1 < x2 <= 1242 and 0 <= y1 < y2 <= 375
    # The nearest car (placed first) keeps the spot just above its box.
    assert rects[-1][3] <= 150 and rects[-1][3] >= 150 - 20


def test_legend_holds_every_colour():
    strip = legend_strip(1242)
    assert strip.shape[1] == 1242 and strip.dtype == np.uint8
    colours = {tuple(int(c) for c in px) for px in strip.reshape(-1, 3)}
    for c in [BOX_2D, BOX_3D, BOX_3D_FRONT, LABEL] + [tuple(int(v) for v in p) for p in part_palette()[1:]]:
        assert tuple(c) in colours, c
    # Narrow images wrap the legend onto more rows instead of cutting it.
    assert legend_strip(300).shape[0] > strip.shape[0]


def test_overlay_adds_the_legend_below_the_image():
    img = np.full((120, 400, 3), 90, np.uint8)
    with_legend = overlay(img, [], [], None, legend=True)
    assert with_legend.shape[1] == 400 and with_legend.shape[0] > 120
    assert np.array_equal(with_legend[:120], img)
    assert overlay(img, [], [], None).shape == img.shape
