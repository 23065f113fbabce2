"""Atlas UV <-> chart-local UV.

Labels carry atlas UV (template layout, origin top-left). Each part's chart occupies a rectangle of
the atlas; the network regresses the position inside that rectangle in [0, 1]^2, which keeps every
regressor's target range the same whatever the packing.
"""

from __future__ import annotations

import numpy as np

from core.types import NUM_PARTS, VehicleMesh


def chart_rects(mesh: VehicleMesh) -> np.ndarray:
    """(18, 4) float32 (u0, v0, u1, v1) bounding rectangle of each part's UV chart."""
    rects = np.zeros((NUM_PARTS, 4), np.float32)
    for p in range(NUM_PARTS):
        corners = mesh.uv[mesh.uv_faces[mesh.face_part == p].ravel()]
        if len(corners) == 0:
            raise ValueError(f"part {p} has no faces in the template")
        lo, hi = corners.min(0), corners.max(0)
        rects[p] = (lo[0], lo[1], max(hi[0], lo[0] + 1e-6), max(hi[1], lo[1] + 1e-6))
    return rects


def atlas_to_local(uv: np.ndarray, part_index: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """(..., 2) atlas UV of pixels on part ``part_index`` (0..17, same leading shape) -> local [0, 1]."""
    r = rects[part_index]
    return np.clip((uv - r[..., :2]) / (r[..., 2:] - r[..., :2]), 0.0, 1.0)


def local_to_atlas(local: np.ndarray, part_index: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """Inverse of :func:`atlas_to_local`."""
    r = rects[part_index]
    return r[..., :2] + local * (r[..., 2:] - r[..., :2])
