"""Decode raw network output into per-vehicle :class:`DenseCorrespondence` results (numpy)."""

from __future__ import annotations

import numpy as np
import torch

from core.types import DenseCorrespondence, Detection
from perceive.network.outputs import RawDenseOutput
from perceive.network.uvcoding import local_to_atlas


def decode(raw: RawDenseOutput, detections: list[Detection], regions_xyxy: np.ndarray, rects: np.ndarray,
           mask_threshold: float = 0.5) -> list[DenseCorrespondence]:
    """One DenseCorrespondence per detection.

    The instance mask decides which cells belong to the vehicle; eq. 1 then takes the arg-max part
    among the 18 parts and reads that part's UV regressor.
    """
    with torch.no_grad():
        mask = (torch.sigmoid(raw.mask_logits) > mask_threshold).numpy()
        part_idx = raw.part_logits[:, 1:].argmax(dim=1)  # (N, M, M) 0..17
        uv_local = torch.gather(raw.uv, 1, part_idx[:, None, None].expand(-1, 1, 2, -1, -1))[:, 0]
        uv_local = uv_local.permute(0, 2, 3, 1).numpy().astype(np.float64)  # (N, M, M, 2)
        probs = torch.softmax(raw.type_logits, dim=1).numpy()
    part_idx = part_idx.numpy()
    out = []
    for k, det in enumerate(detections):
        m = mask[k]
        uv = local_to_atlas(uv_local[k], part_idx[k], rects).astype(np.float32)
        uv[~m] = np.nan
        part = np.where(m, part_idx[k] + 1, 0).astype(np.uint8)
        out.append(DenseCorrespondence(detection=det, box_xyxy=regions_xyxy[k].astype(np.float32), mask=m,
                                       part=part, uv=uv, type_probs=probs[k]))
    return out
