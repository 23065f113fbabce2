"""Best pixels: exposure gains solved over all view pairs, per-part sharpness, de-shading."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from perceive.texture.best_pixels import least_squares_gains, part_sharpness, shading_estimate
from perceive.texture.complete import VISIBLE, TexelState, linear_to_srgb, srgb_to_linear
from perceive.texture.fuse import FusionConfig, _exposure_gains, fuse_visible


def _view(rgb, seen=None, conf=0.8):
    rgb = np.array(rgb, np.float64)
    seen = np.ones(len(rgb), bool) if seen is None else seen
    return TexelState(rgb=np.where(seen[:, None], rgb, 0.0), confidence=np.where(seen, conf, 0.0),
                      source=np.where(seen, VISIBLE, 0).astype(np.uint8))


def _chain_layout(n: int, parts: int) -> SimpleNamespace:
    """Texels 0..n-1 in a line, split into ``parts`` equal parts, neighbours linked."""
    i = np.arange(n - 1)
    return SimpleNamespace(edges=np.stack([i, i + 1], 1), part=np.arange(n) * parts // n,
                           material=np.zeros(n, np.int64))


def test_a_gain_mismatch_between_two_views_is_corrected():
    rng = np.random.default_rng(1)
    paint = rng.uniform(40, 200, (300, 3))
    gain = np.array([0.7, 0.85, 1.2])  # darker and bluer: another exposure and white balance
    a, b = _view(paint, conf=1.0), _view(paint * gain, conf=0.9)
    g = least_squares_gains(np.stack([a.rgb, b.rgb]), np.ones((2, 300), bool), 0)
    np.testing.assert_allclose(g[1], 1 / gain, rtol=1e-9)
    fused = fuse_visible([a, b], [1, 1], sharpness=1.0)
    np.testing.assert_allclose(fused.rgb, paint, atol=1e-6)
    raw = fuse_visible([a, b], [1, 1], sharpness=1.0, match_exposure=False)
    assert np.abs(raw.rgb - paint).mean() > 5


def test_a_view_that_overlaps_only_another_view_is_matched_through_it():
    rng = np.random.default_rng(2)
    paint = rng.uniform(40, 200, (600, 3))
    # View 0 (reference) sees texels 0-299, view 1 texels 200-499, view 2 texels 400-599: view 2
    # shares nothing with the reference.
    seen = np.zeros((3, 600), bool)
    seen[0, :300], seen[1, 200:500], seen[2, 400:] = True, True, True
    gains = np.array([[1.0, 1.0, 1.0], [0.8, 0.9, 1.1], [1.3, 1.2, 0.9]])
    rgb = np.stack([np.where(seen[k][:, None], paint * gains[k], 0) for k in range(3)])
    joint = least_squares_gains(rgb, seen, 0)
    np.testing.assert_allclose(joint * gains, 1.0, rtol=1e-9)
    alone = _exposure_gains(rgb, seen, 0, robust=False)
    assert np.allclose(alone[2], 1.0)  # the reference-only match leaves it as it was


def test_a_part_seen_sharp_in_one_view_and_blurred_in_another_takes_the_sharp_one():
    n = 400
    lay = _chain_layout(n, 2)
    stripes = np.where((np.arange(n) // 4) % 2 == 0, 60.0, 180.0)
    sharp = np.repeat(stripes[:, None], 3, 1)
    kernel = np.ones(15) / 15
    blurred = np.stack([np.convolve(np.pad(sharp[:, c], 7, mode="edge"), kernel, "valid") for c in range(3)], 1)
    # Part 0 (texels 0-199): view 0 sharp, view 1 blurred; part 1: the other way round. The
    # blurred view is the closer one (higher confidence), as a near view with motion blur is.
    v0 = _view(np.vstack([sharp[:200], blurred[200:]]), conf=0.6)
    v1 = _view(np.vstack([blurred[:200], sharp[200:]]), conf=0.9)
    rel = part_sharpness(np.stack([v0.rgb, v1.rgb]), np.ones((2, n), bool), lay)
    assert rel[0, 0] == 1.0 and rel[1, 1] == 1.0 and rel[1, 0] < 0.2 and rel[0, 1] < 0.2
    cfg = FusionConfig(match_exposure=False, sharpness_power=1.0)
    fused = fuse_visible([v0, v1], [1, 1], config=cfg, layout=lay)
    err_sharp = np.abs(fused.rgb - sharp).mean()
    assert err_sharp < 3.0
    plain = fuse_visible([v0, v1], [1, 1], config=FusionConfig(match_exposure=False, sharpness_power=0))
    assert np.abs(plain.rgb[:200] - sharp[:200]).mean() > 5 * err_sharp  # confidence alone picks the blur


def test_shading_estimate_recovers_light_that_varies_with_the_normal():
    rng = np.random.default_rng(3)
    n = 2000
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    material = (np.arange(n) % 2).astype(np.int64)
    albedo_lin = np.where(material[:, None] == 0, [0.30, 0.10, 0.08], [0.02, 0.02, 0.03])
    light = np.exp(nrm @ np.array([0.2, -0.5, 0.3]))
    rgb = linear_to_srgb(albedo_lin * light[:, None])
    s = shading_estimate(rgb, np.ones(n, bool), nrm, material)
    np.testing.assert_allclose(s, light / light.mean(), rtol=1e-6)
    flat = srgb_to_linear(rgb) / s[:, None]
    for m in (0, 1):
        spread = flat[material == m].std(0) / flat[material == m].mean(0)
        assert spread.max() < 1e-6  # one albedo per material once the light is divided out
    few = shading_estimate(rgb, np.arange(n) < 50, nrm, material)
    assert np.all(few == 1.0)


def test_deshaded_fusion_gives_one_colour_per_material_and_clamps_a_highlight():
    from perceive.texture.fuse import deshaded

    rng = np.random.default_rng(4)
    n = 1500
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    material = np.zeros(n, np.int64)
    light = np.exp(nrm @ np.array([0.0, 0.0, 0.6]))
    rgb = linear_to_srgb(np.array([0.25, 0.12, 0.05]) * light[:, None])
    rgb[:20] = 250.0  # a specular highlight
    seen = np.ones((1, n), bool)
    out = deshaded(rgb[None], seen, nrm, material, specular_ratio=1.5)[0]
    body = out[20:]
    assert (body.std(0) < 0.05 * body.mean(0)).all()  # the light is gone from the paint
    assert rgb[20:].std(0).min() > 10
    lum_body = (srgb_to_linear(body) @ np.array([0.2126, 0.7152, 0.0722])).mean()
    lum_hot = srgb_to_linear(out[:20]) @ np.array([0.2126, 0.7152, 0.0722])
    assert (lum_hot <= 1.5 * lum_body * 1.02).all()  # clamped to 1.5 x the paint
