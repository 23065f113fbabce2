"""Paint per-vehicle dense results back into image-sized maps (instance ids, part classes).

One place for the region-to-pixel mapping of :meth:`perceive.types.DenseCorrespondence.image_cells`,
shared by texture (occluder masks), ego-motion (background masks), viewers and evaluation.
Earlier vehicles keep overlapping pixels (callers order them nearest first when they can).
"""

from __future__ import annotations

import numpy as np

from perceive.types import CameraIntrinsics, DenseCorrespondence


def mask_in_image(dense: DenseCorrespondence, height: int, width: int) -> np.ndarray:
    """(height, width) bool: one vehicle's dense mask painted into the image."""
    out = np.zeros((height, width), bool)
    cells = dense.image_cells(height, width)
    if cells is not None:
        rs, cs, rows, cols = cells
        out[rs, cs] = np.asarray(dense.mask)[rows[:, None], cols[None, :]]
    return out


def instance_map_from_dense(denses: list[DenseCorrespondence], cam: CameraIntrinsics) -> np.ndarray:
    """(H, W) int32: k + 1 where vehicle k's mask covers the pixel, 0 elsewhere."""
    inst = np.zeros((cam.height, cam.width), np.int32)
    for k, d in enumerate(denses):
        cells = d.image_cells(cam.height, cam.width)
        if cells is None:
            continue
        rs, cs, rows, cols = cells
        m = np.asarray(d.mask)[rows[:, None], cols[None, :]]
        region = inst[rs, cs]
        region[m & (region == 0)] = k + 1
    return inst


def part_map_from_dense(denses: list[DenseCorrespondence], cam: CameraIntrinsics) -> np.ndarray:
    """(H, W) uint8 part class (0 background, 1..18) painted from the dense part maps."""
    out = np.zeros((cam.height, cam.width), np.uint8)
    for d in denses:
        cells = d.image_cells(cam.height, cam.width)
        if cells is None:
            continue
        rs, cs, rows, cols = cells
        parts = np.asarray(d.part)[rows[:, None], cols[None, :]]
        region = out[rs, cs]
        free = (region == 0) & (parts > 0)
        region[free] = parts[free]
    return out
