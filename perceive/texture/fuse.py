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

import numpy as np

from core.types import VehicleTexture
from perceive.texture.complete import VISIBLE, TexelState


def fuse_visible(states: list[TexelState], weights, sharpness: float = 4.0, match_exposure: bool = True
                 ) -> TexelState:
    """Fused visible texels of several observations of one vehicle (completion not applied)."""
    w = np.clip(np.asarray(weights, np.float64).reshape(-1), 0, None)
    if len(w) != len(states):
        raise ValueError(f"{len(states)} textures but {len(w)} weights")
    if not len(states):
        raise ValueError("nothing to fuse")
    if w.sum() <= 0:
        w = np.ones(len(states))
    seen = np.stack([s.source == VISIBLE for s in states])  # (K, N)
    score = np.stack([s.confidence for s in states]) * w[:, None] * seen
    rgb = np.stack([s.rgb for s in states])  # (K, N, 3)
    if match_exposure and len(states) > 1:
        ref = int(np.argmax(score.sum(1)))
        for k in range(len(states)):
            both = seen[k] & seen[ref]
            if k == ref or both.sum() < 50:
                continue
            g = rgb[ref][both].sum(0) / np.maximum(rgb[k][both].sum(0), 1e-6)
            rgb[k] = rgb[k] * np.clip(g, 0.5, 2.0)
    best = score.max(0)
    any_seen = best > 0
    rel = np.where(any_seen[None], score / np.maximum(best, 1e-12)[None], 0.0)
    ww = rel ** sharpness * seen
    tot = ww.sum(0)
    n = rgb.shape[1]
    out_rgb = np.zeros((n, 3))
    out_rgb[any_seen] = (ww[:, any_seen, None] * rgb[:, any_seen]).sum(0) / tot[any_seen, None]
    conf = np.zeros(n)
    k_best = np.argmax(score, axis=0)
    conf[any_seen] = np.stack([s.confidence for s in states])[k_best[any_seen], np.flatnonzero(any_seen)]
    return TexelState(rgb=np.clip(out_rgb, 0, 255), confidence=conf,
                      source=np.where(any_seen, VISIBLE, 0).astype(np.uint8))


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
    fused = fuse_visible(states, weights)
    tex, _ = complete_state(fused, template, config or TextureConfig())
    return tex


def texture_fuser(template, config=None):
    """Tracking's ``texture_fuser(textures, weights) -> VehicleTexture`` for ``template``."""
    import functools

    return functools.partial(fuse_textures, template=template, config=config)
