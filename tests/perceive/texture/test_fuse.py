"""Fusion of a vehicle's views: robust exposure matching and highlight rejection on hand cases."""

from __future__ import annotations

import numpy as np

from perceive.texture.complete import VISIBLE, TexelState
from perceive.texture.fuse import FusionConfig, _exposure_gains, fuse_visible, highlight_mask


def _view(rgb, conf=0.8):
    rgb = np.array(rgb, np.float64)
    return TexelState(rgb=rgb, confidence=np.full(len(rgb), conf), source=np.full(len(rgb), VISIBLE, np.uint8))


def test_robust_gain_ignores_highlight_texels_that_pull_the_sum_ratio():
    rng = np.random.default_rng(0)
    paint = rng.uniform(40, 160, (400, 3))
    ref = paint.copy()
    dim = paint * 0.8  # a darker exposure of the same paint
    dim[:60] = 250  # a highlight in this view only
    rgb = np.stack([ref, dim])
    seen = np.ones((2, 400), bool)
    robust = _exposure_gains(rgb, seen, 0, robust=True)[1]
    plain = _exposure_gains(rgb, seen, 0, robust=False)[1]
    assert np.allclose(robust, 1.25, atol=0.01)
    assert np.all(np.abs(plain - 1.25) > 0.1)


def test_highlight_mask_keeps_the_lower_median_and_drops_the_bright_outlier():
    rgb = np.array([[[100, 100, 100]], [[104, 100, 98]], [[240, 240, 240]]], np.float64)
    seen = np.ones((3, 1), bool)
    assert highlight_mask(rgb, seen, 1.3)[:, 0].tolist() == [True, True, False]
    # Two views: the darker one is the reference; an unseen sample is never kept.
    seen2 = np.array([[True], [False], [True]])
    assert highlight_mask(rgb, seen2, 1.3)[:, 0].tolist() == [True, False, False]


def test_fusion_with_highlight_rejection_recovers_the_paint():
    n = 200
    paint = np.full((n, 3), 90.0)
    views = [_view(paint), _view(paint), _view(paint)]
    views[0].rgb[:50] = 250  # the best view has a highlight on a quarter of the texels
    views[0].confidence[:] = 1.0
    plain = fuse_visible(views, [1, 1, 1], config=FusionConfig(match_exposure=False))
    clean = fuse_visible(views, [1, 1, 1], config=FusionConfig(match_exposure=False, highlight_ratio=1.3))
    assert plain.rgb[:50].mean() > 150
    assert np.allclose(clean.rgb, 90.0)
    assert np.all(clean.source == VISIBLE)


def test_median_fusion_ignores_one_view_off_where_three_saw():
    n = 50
    views = [_view(np.full((n, 3), v)) for v in (80.0, 84.0, 200.0)]
    views[2].confidence[:] = 1.0  # the off view is the most confident: the soft blend follows it
    soft = fuse_visible(views, [1, 1, 1], config=FusionConfig(match_exposure=False))
    med = fuse_visible(views, [1, 1, 1], config=FusionConfig(match_exposure=False, median=True))
    assert soft.rgb.mean() > 120
    assert np.allclose(med.rgb, 84.0)
    two = fuse_visible(views[:2], [1, 1], config=FusionConfig(match_exposure=False, median=True))
    assert np.allclose(two.rgb, 82.0)
