"""Paint per-vehicle dense results back into image-sized maps (instance ids, part classes).

One place for the region-to-pixel mapping of :meth:`core.types.DenseCorrespondence.image_cells`,
shared by texture (occluder masks), ego-motion (background masks), viewers and evaluation.
Earlier vehicles keep overlapping pixels (callers order them nearest first when they can).
"""

from __future__ import annotations

import numpy as np

from core.types import CameraIntrinsics, DenseCorrespondence


def _covered(out: np.ndarray, dense: DenseCorrespondence, dense_map) -> tuple[np.ndarray, np.ndarray] | None:
    """(the part of the image-sized ``out`` (H, W) that ``dense``'s region covers, as a view; the dense
    map ``dense_map`` (h, w) at each of its pixels), or None where the region is off the image."""
    cells = dense.image_cells(*out.shape[:2])
    if cells is None:
        return None
    rs, cs, rows, cols = cells
    return out[rs, cs], np.asarray(dense_map)[rows[:, None], cols[None, :]]


def mask_in_image(dense: DenseCorrespondence, height: int, width: int) -> np.ndarray:
    """(height, width) bool: one vehicle's dense mask painted into the image."""
    out = np.zeros((height, width), bool)
    covered = _covered(out, dense, dense.mask)
    if covered is not None:
        region, m = covered
        region[...] = m
    return out


def instance_map_from_dense(denses: list[DenseCorrespondence], cam: CameraIntrinsics) -> np.ndarray:
    """(H, W) int32: k + 1 where vehicle k's mask covers the pixel, 0 elsewhere."""
    inst = np.zeros((cam.height, cam.width), np.int32)
    for k, d in enumerate(denses):
        covered = _covered(inst, d, d.mask)
        if covered is not None:
            region, m = covered
            region[m & (region == 0)] = k + 1
    return inst


def part_map_from_dense(denses: list[DenseCorrespondence], cam: CameraIntrinsics) -> np.ndarray:
    """(H, W) uint8 part class (0 background, 1..18) painted from the dense part maps."""
    out = np.zeros((cam.height, cam.width), np.uint8)
    for d in denses:
        covered = _covered(out, d, d.part)
        if covered is not None:
            region, parts = covered
            free = (region == 0) & (parts > 0)
            region[free] = parts[free]
    return out
