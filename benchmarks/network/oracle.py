"""Ground-truth dense correspondences from exact label maps (the upper bound of the ablation).

Samples the synthetic labels on the same square grid the network predicts on, so fitting sees the
same kind of input with perfect values.
"""

from __future__ import annotations

import numpy as np

from core.types import VEHICLE_TYPES, DenseCorrespondence, Detection
from perceive.network.roi import square_boxes


def dense_from_labels(instance: np.ndarray, part: np.ndarray, uv: np.ndarray, instance_id: int,
                      detection: Detection, vehicle_type: str, grid: int = 48, padding: float = 1.15,
                      position_cam: np.ndarray | None = None) -> DenseCorrespondence:
    """DenseCorrespondence of vehicle ``instance_id`` over the padded square of ``detection``."""
    region = square_boxes(detection.box_xyxy[None], padding)[0]
    x1, y1, x2, y2 = region
    t = (np.arange(grid) + 0.5) / grid
    us = x1 + (x2 - x1) * t
    vs = y1 + (y2 - y1) * t
    h, w = instance.shape
    cols = np.round(us).astype(np.int64)
    rows = np.round(vs).astype(np.int64)
    inside = (cols[None, :] >= 0) & (cols[None, :] < w) & (rows[:, None] >= 0) & (rows[:, None] < h)
    rc = np.clip(rows, 0, h - 1)[:, None]
    cc = np.clip(cols, 0, w - 1)[None, :]
    mask = inside & (instance[rc, cc] == instance_id)
    part_map = np.where(mask, part[rc, cc], 0).astype(np.uint8)
    mask &= part_map > 0
    uv_map = np.where(mask[..., None], uv[rc, cc], np.nan).astype(np.float32)
    probs = np.zeros(len(VEHICLE_TYPES), np.float32)
    probs[VEHICLE_TYPES.index(vehicle_type)] = 1.0
    return DenseCorrespondence(detection=detection, box_xyxy=region.astype(np.float32), mask=mask,
                               part=part_map, uv=uv_map, type_probs=probs, position_cam=position_cam)
