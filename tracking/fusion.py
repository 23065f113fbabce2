"""One shape, one type and one texture per track, fused from its observations."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from core.types import VEHICLE_TEMPLATES, VEHICLE_TYPES, VehicleTexture

TextureFuser = Callable[[list[VehicleTexture], np.ndarray], VehicleTexture]
"""``fuser(textures, weights) -> VehicleTexture`` (supplied by ``perceive.texture.texture_fuser``)."""


def _weights(weights: Sequence[float], n: int) -> np.ndarray:
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(w) != n:
        raise ValueError(f"{n} values but {len(w)} weights")
    w = np.clip(w, 0.0, None)
    return w if w.sum() > 0 else np.ones(n)


def weighted_mean(values: Sequence[np.ndarray], weights: Sequence[float]) -> np.ndarray:
    """Confidence-weighted mean of equally shaped arrays (equal weights where all are zero)."""
    if not len(values):
        raise ValueError("nothing to fuse")
    v = np.stack([np.asarray(x, dtype=np.float64) for x in values])
    w = _weights(weights, len(v))
    return np.tensordot(w / w.sum(), v, axes=1)


def fuse_shape(coeffs: Sequence[np.ndarray], weights: Sequence[float]) -> np.ndarray:
    """(r,) float32 fused PCA coefficients: the weighted mean (a mean in the linear shape space)."""
    return weighted_mean(coeffs, weights).astype(np.float32)


def fuse_dimensions(dims_lwh: Sequence[np.ndarray], weights: Sequence[float]) -> np.ndarray:
    """(3,) float32 fused length, width, height: the weighted mean, metres."""
    return weighted_mean(dims_lwh, weights).astype(np.float32)


def majority_type(types: Sequence[str | None], weights: Sequence[float],
                  type_probs: Sequence[np.ndarray | None] | None = None) -> str:
    """Vehicle type with the largest weighted vote; an observation with probabilities votes with
    them (weighted), one with only a type votes for it. Ties go to the earlier VEHICLE_TYPES entry."""
    n = len(types)
    w = _weights(weights, n) if n else np.zeros(0)
    votes = np.zeros(len(VEHICLE_TYPES))
    for i in range(n):
        p = None if type_probs is None else type_probs[i]
        if p is not None:
            p = np.clip(np.asarray(p, dtype=np.float64), 0, None)
            if p.sum() > 0:
                votes += w[i] * p / p.sum()
                continue
        if types[i] is not None:
            votes[VEHICLE_TYPES.index(types[i])] += w[i]
    if not votes.any():
        raise ValueError("no vehicle type to vote on")
    return VEHICLE_TYPES[int(np.argmax(votes))]


def fuse_texture(textures: Sequence[VehicleTexture | None], weights: Sequence[float],
                 fuser: TextureFuser | None) -> VehicleTexture | None:
    """Fused texture through the injected ``fuser``; without one, the texture of the observation
    with the largest weight. None where no observation has a texture."""
    pairs = [(t, float(w)) for t, w in zip(textures, weights) if t is not None]
    if not pairs:
        return None
    if fuser is None or len(pairs) == 1:
        return max(pairs, key=lambda p: p[1])[0]
    return fuser([t for t, _ in pairs], np.asarray([w for _, w in pairs]))


def majority_template(observations) -> str:
    """The template with the largest summed confidence over a track's observations (ties: the earlier
    ``VEHICLE_TEMPLATES`` entry, the car template first); 'car' for none."""
    votes = np.zeros(len(VEHICLE_TEMPLATES))
    for o in observations:
        votes[VEHICLE_TEMPLATES.index(o.template)] += max(float(o.confidence), 1e-6)
    return VEHICLE_TEMPLATES[int(np.argmax(votes))]
