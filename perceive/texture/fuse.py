"""Multi-frame texture fusion (per track): texels of every observation, best views first.

``texture_fuser(template)`` gives the ``texture_fuser(textures, weights)`` that ``tracking`` is handed. Per texel,
the observations that *saw* it (source 1) are ranked by ``confidence * weight``; the best one wins,
blended softly with those close to it (weights ``(c w)^sharpness``, so a clearly better view
dominates and near-equal views average out noise). Before that every observation's exposure is
matched to the best-covered one (per-channel gain over the texels both saw), so views of different
brightness do not leave patches. Texels no frame saw are then completed again from the fused
visible texels (part, symmetric, prior stages), so a side seen in any frame is used everywhere its
mirror is missing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.types import VehicleTexture
from perceive.texture.complete import VISIBLE, TexelState


@dataclass(frozen=True)
class FusionConfig:
    """How the views of one vehicle are combined per texel."""

    sharpness: float = 4.0
    """Exponent of the soft blend weights ``(c w / best)^sharpness``."""
    match_exposure: bool = True
    """Match every view's exposure and white balance to the best-covered view first."""
    robust_exposure: bool = False
    """Per-channel gain as the median of the texel ratios over the overlap (shadows, highlights and
    misregistered texels do not pull it) instead of the ratio of the sums."""
    highlight_ratio: float | None = None
    """Drop a texel sample brighter than this times the texel's lower-median luminance over the views
    (plus ``HIGHLIGHT_SLACK``): specular highlights and reflections move with the view, the paint
    does not. None keeps every sample."""
    median: bool = False
    """Per texel and channel, the median of the kept samples instead of the soft blend (robust to a
    view whose sample is off: a highlight, a shadow, a misregistered edge)."""
    joint_exposure: bool = True
    """Exposure gains solved jointly over every pair of overlapping views
    (:func:`perceive.texture.best_pixels.least_squares_gains`) instead of each view against the
    reference alone (with ``robust_exposure`` off)."""
    sharpness_power: float = 0.0
    """With a layout, each view's score on a part is multiplied by ``min(1, d / blur_ratio)`` to
    this power, d its detail there relative to the sharpest view's
    (:func:`perceive.texture.best_pixels.part_sharpness`); 0 ignores sharpness."""
    blur_ratio: float = 1.0
    """Relative detail under which a view counts as blurred on a part (1: any view less detailed
    than the sharpest is down-weighted in proportion)."""
    deshade: bool = True
    """With surface normals, each view's samples are divided by its low-frequency shading estimate
    (:func:`perceive.texture.best_pixels.shading_estimate`) before anything else, so the atlas is an
    albedo that a renderer can light anew. On by default: it raises the synthetic albedo PSNR and the
    held-out PSNR scored relit (`permo eval texture --holdout-views --relit`); the unlit held-out
    score, which rewards shading left in the atlas, falls (docs/results.md#texture-fusion)."""
    specular_ratio: float | None = None
    """With ``deshade``, a de-shaded sample brighter than this times its material's median luminance
    in that view is scaled down to it (specular highlights clamped). None keeps them."""


HIGHLIGHT_SLACK = 8.0
"""Grey levels added to the highlight threshold, so noise on dark paint is not taken for a highlight."""
MIN_OVERLAP = 50
"""Texels two views must share for an exposure gain to be fitted."""


def _exposure_gains(rgb: np.ndarray, seen: np.ndarray, ref: int, robust: bool) -> np.ndarray:
    """(K, 3) per-view, per-channel gains mapping each view onto view ``ref`` (1 where too little overlap)."""
    g = np.ones((len(rgb), 3))
    for k in range(len(rgb)):
        both = seen[k] & seen[ref]
        if k == ref or both.sum() < MIN_OVERLAP:
            continue
        a, b = rgb[ref][both], rgb[k][both]
        if robust:
            ok = (a > 8) & (b > 8)
            g[k] = [np.median(a[ok[:, c], c] / b[ok[:, c], c]) if ok[:, c].sum() >= MIN_OVERLAP else 1.0
                    for c in range(3)]
        else:
            g[k] = a.sum(0) / np.maximum(b.sum(0), 1e-6)
    return np.clip(g, 0.5, 2.0)


def highlight_mask(rgb: np.ndarray, seen: np.ndarray, ratio: float) -> np.ndarray:
    """(K, N) bool samples kept: seen and not brighter than ``ratio`` x the texel's lower-median
    luminance over its seen samples + HIGHLIGHT_SLACK (with two views the lower median is the darker)."""
    lum = np.where(seen, rgb.mean(2), np.nan)
    srt = np.sort(lum, axis=0)  # NaN (unseen) last
    cnt = seen.sum(0)
    idx = np.maximum(cnt - 1, 0) // 2
    ref = np.take_along_axis(srt, idx[None], 0)[0]
    with np.errstate(invalid="ignore"):
        return seen & ~(lum > ratio * ref[None] + HIGHLIGHT_SLACK)


def _exposure(rgb: np.ndarray, seen: np.ndarray, score: np.ndarray, cfg: FusionConfig) -> np.ndarray:
    """(K, 3) gains onto the best-covered view."""
    from perceive.texture.best_pixels import least_squares_gains

    ref = int(np.argmax(score.sum(1)))
    if cfg.joint_exposure and not cfg.robust_exposure:
        return least_squares_gains(rgb, seen, ref)
    return _exposure_gains(rgb, seen, ref, cfg.robust_exposure)


def deshaded(rgb: np.ndarray, seen: np.ndarray, normals: np.ndarray, material: np.ndarray,
             specular_ratio: float | None) -> np.ndarray:
    """(K, N, 3) sRGB samples divided (in linear RGB) by each view's shading estimate; with
    ``specular_ratio``, those brighter than that times their material's median luminance in the view
    scaled down to it."""
    from perceive.texture.best_pixels import LUMA, shading_estimate
    from perceive.texture.complete import linear_to_srgb, srgb_to_linear

    out = rgb.copy()
    for k in range(len(rgb)):
        lin = srgb_to_linear(rgb[k]) / shading_estimate(rgb[k], seen[k], normals, material)[:, None]
        if specular_ratio is not None:
            lum = lin @ LUMA
            for m in np.unique(material[seen[k]]):
                sel = seen[k] & (material == m)
                cap = specular_ratio * float(np.median(lum[sel]))
                hot = sel & (lum > cap)
                lin[hot] *= (cap / lum[hot])[:, None]
        out[k] = np.where(seen[k][:, None], linear_to_srgb(lin), rgb[k])
    return out


def fuse_visible(states: list[TexelState], weights, sharpness: float | None = None,
                 match_exposure: bool | None = None, config: FusionConfig | None = None,
                 layout=None, normals: np.ndarray | None = None) -> TexelState:
    """Fused visible texels of several observations of one vehicle (completion not applied).
    ``sharpness`` and ``match_exposure`` override ``config``'s. ``layout`` (the states'
    :class:`perceive.texture.layout.TexelLayout`) enables the per-part sharpness weights,
    ``normals`` ((N, 3) unit vehicle-frame surface normal per texel) with it the de-shading."""
    cfg = config or FusionConfig()
    sharp = cfg.sharpness if sharpness is None else sharpness
    w = np.clip(np.asarray(weights, np.float64).reshape(-1), 0, None)
    if len(w) != len(states):
        raise ValueError(f"{len(states)} textures but {len(w)} weights")
    if not len(states):
        raise ValueError("nothing to fuse")
    if w.sum() <= 0:
        w = np.ones(len(states))
    seen = np.stack([s.source == VISIBLE for s in states])  # (K, N)
    conf = np.stack([s.confidence for s in states])
    score = conf * w[:, None] * seen
    rgb = np.stack([s.rgb for s in states]).astype(np.float64)  # (K, N, 3)
    if cfg.deshade and layout is not None and normals is not None:
        rgb = deshaded(rgb, seen, normals, layout.material, cfg.specular_ratio)
    if (cfg.match_exposure if match_exposure is None else match_exposure) and len(states) > 1:
        rgb = rgb * _exposure(rgb, seen, score, cfg)[:, None]
    if layout is not None and cfg.sharpness_power > 0 and len(states) > 1:
        from perceive.texture.best_pixels import part_sharpness

        rel = np.minimum(1.0, part_sharpness(rgb, seen, layout) / cfg.blur_ratio)
        score = score * rel[:, layout.part] ** cfg.sharpness_power
    use = seen if cfg.highlight_ratio is None or len(states) < 2 else highlight_mask(rgb, seen, cfg.highlight_ratio)
    return _blend(rgb, conf, score * use, use, sharp, cfg.median)


def _blend(rgb: np.ndarray, conf: np.ndarray, score: np.ndarray, use: np.ndarray, sharp: float,
           median: bool) -> TexelState:
    """Per texel, the soft blend (weights ``(score / best)^sharp``) or the median of the used samples."""
    best = score.max(0)
    any_seen = best > 0
    rel = np.where(any_seen[None], score / np.maximum(best, 1e-12)[None], 0.0)
    ww = rel ** sharp * use
    tot = ww.sum(0)
    n = rgb.shape[1]
    out_rgb = np.zeros((n, 3))
    out_rgb[any_seen] = (ww[:, any_seen, None] * rgb[:, any_seen]).sum(0) / tot[any_seen, None]
    if median and len(rgb) > 2:
        # Only where three or more views saw the texel: the median of two is their mean.
        many = any_seen & (use.sum(0) >= 3)
        out_rgb[many] = np.nanmedian(np.where(use[:, many, None], rgb[:, many], np.nan), axis=0)
    out_conf = np.zeros(n)
    k_best = np.argmax(score, axis=0)
    out_conf[any_seen] = conf[k_best[any_seen], np.flatnonzero(any_seen)]
    return TexelState(rgb=np.clip(out_rgb, 0, 255), confidence=out_conf,
                      source=np.where(any_seen, VISIBLE, 0).astype(np.uint8))


def template_normals(template, layout) -> np.ndarray:
    """(N, 3) unit outward normal of each chart texel's face on the template (vehicle frame)."""
    from perceive.texture.layout import face_normals

    return face_normals(template.mesh.vertices, template.mesh.faces)[layout.face]


def fuse_template_views(states: list[TexelState], weights, template, config: FusionConfig | None = None) -> TexelState:
    """:func:`fuse_visible` with everything the template gives: its layout (per-part sharpness) and
    surface normals (de-shading)."""
    from perceive.texture.layout import texel_layout

    if len(states) == 1 and not (config or FusionConfig()).deshade:
        return states[0]
    layout = texel_layout(template)
    return fuse_visible(states, weights, config=config, layout=layout, normals=template_normals(template, layout))


def fuse_textures(textures: list[VehicleTexture], weights, template, config=None) -> VehicleTexture:
    """Fused, re-completed texture of several observations of one vehicle. ``weights``: per
    observation (e.g. the fit confidence); ``template``: the vehicle model's template the textures
    are laid out in. Tracking's ``texture_fuser`` is this with the template bound
    (:func:`texture_fuser`)."""
    from perceive.texture.api import TextureConfig, complete_state, texture_to_state
    from perceive.texture.layout import texel_layout

    textures = list(textures)
    if len(textures) == 1:
        return textures[0]
    layout = texel_layout(template)
    states = [texture_to_state(t, layout) for t in textures]
    fused = fuse_template_views(states, weights, template)
    tex, _ = complete_state(fused, template, config or TextureConfig())
    return tex


def texture_fuser(template, config=None):
    """Tracking's ``texture_fuser(textures, weights) -> VehicleTexture`` for ``template``."""
    import functools

    return functools.partial(fuse_textures, template=template, config=config)
