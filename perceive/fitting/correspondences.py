"""Dense correspondences as fitting inputs: image pixels tied to points on the template surface."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.types import DenseCorrespondence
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
