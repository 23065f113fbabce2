"""Dense correspondences as fitting inputs: image pixels tied to points on the template surface."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.geometry import surface_points
from core.types import DenseCorrespondence, SurfaceSamples
from perceive.fitting.surface import SurfaceLookup


@dataclass(frozen=True)
class Correspondences:
    """2D/3D pairs of one vehicle."""

    pixels: np.ndarray
    """(N, 2) float64 image pixel coordinates."""
    faces: np.ndarray
    """(N,) int64 template face of each pixel."""
    bary: np.ndarray
    """(N, 3) float64 barycentric coordinates in that face."""
    part: np.ndarray
    """(N,) int64 part index 0..17."""

    def __len__(self) -> int:
        return len(self.faces)


def from_dense(dense: DenseCorrespondence, lookup: SurfaceLookup, max_points: int, seed: int = 0) -> Correspondences:
    """Valid cells of a dense result (mask, a part and finite UV), subsampled deterministically."""
    valid = dense.mask & (dense.part > 0) & np.isfinite(dense.uv).all(-1)
    pix = dense.cell_centres()[valid]
    part = dense.part[valid].astype(np.int64) - 1
    uv = dense.uv[valid].astype(np.float64)
    if len(pix) > max_points:
        idx = np.sort(np.random.default_rng(seed).choice(len(pix), max_points, replace=False))
        pix, part, uv = pix[idx], part[idx], uv[idx]
    faces, bary = lookup.lookup(part, uv)
    return Correspondences(pixels=pix, faces=faces, bary=bary, part=part)


def spread_over_parts(part: np.ndarray, n: int) -> np.ndarray:
    """Sorted indices of at most ``n`` of the entries with (N,) ``part`` labels: the same number from
    every part where it has enough (the rest shared among the larger parts), evenly spaced within
    each part (deterministic: a car's sides and wheels, not only its biggest panel)."""
    labels, counts = np.unique(part, return_counts=True)
    quota = np.zeros(len(labels), np.int64)
    left = min(int(n), len(part))
    while left > 0:
        open_ = quota < counts
        share = max(left // int(open_.sum()), 1)
        add = np.where(open_, np.minimum(share, counts - quota), 0)
        add[np.cumsum(add) > left] = 0
        if not add.any():
            add[np.flatnonzero(open_)[0]] = 1
        quota += add
        left -= int(add.sum())
    out = []
    for lab, c, q in zip(labels, counts, quota, strict=True):
        idx = np.flatnonzero(part == lab)
        out.append(idx[((np.arange(q) + 0.5) * c / max(q, 1)).astype(np.int64)])
    return np.sort(np.concatenate(out)) if out else np.zeros(0, np.int64)


def surface_samples(corr: Correspondences, used: np.ndarray, vertices: np.ndarray, triangles: np.ndarray,
                    n: int) -> SurfaceSamples:
    """At most ``n`` of the correspondences ``used`` (an (N,) bool mask) by a fit whose mesh is (V, 3)
    ``vertices`` over (F, 3) ``triangles`` (:func:`spread_over_parts`), with their points on that mesh."""
    idx = np.flatnonzero(used)
    idx = idx[spread_over_parts(corr.part[idx], n)]
    return SurfaceSamples(pixels=corr.pixels[idx], points_vehicle=surface_points(vertices, triangles, corr.faces[idx],
                                                                                 corr.bary[idx]),
                          faces=corr.faces[idx], bary=corr.bary[idx])
