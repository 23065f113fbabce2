"""Crop-level validation metrics of the dense head (fast, used during training).

Image-level COCO mask AP lives in :mod:`benchmarks.metrics.masks`; these numbers compare predicted and
target maps of validation crops with ground-truth boxes.
"""

from __future__ import annotations

import numpy as np
import torch

from perceive.network.outputs import RawDenseOutput
from training.losses import DenseTargets


class CropMetrics:
    """Accumulates confusion counts over batches."""

    def __init__(self, num_parts: int = 18, num_types: int = 7):
        self.conf = np.zeros((num_parts + 1, num_parts + 1), np.int64)
        self.mask_inter = 0
        self.mask_union = 0
        self.uv_err_sum = 0.0
        self.uv_n = 0
        self.type_correct = 0
        self.n = 0

    def update(self, out: RawDenseOutput, tgt: DenseTargets) -> None:
        with torch.no_grad():
            pm = torch.sigmoid(out.mask_logits) > 0.5
            pp = torch.where(pm, out.part_logits[:, 1:].argmax(1) + 1, torch.zeros_like(tgt.part))
            k = self.conf.shape[0]
            self.conf += np.bincount((tgt.part * k + pp).ravel().numpy(), minlength=k * k).reshape(k, k)
            tm = tgt.mask > 0.5
            self.mask_inter += int((pm & tm).sum())
            self.mask_union += int((pm | tm).sum())
            both = (tgt.part > 0) & (pp == tgt.part)
            if both.any():
                idx = (pp.clamp(min=1) - 1)[:, None, None].expand(-1, 1, 2, -1, -1)
                pred = torch.gather(out.uv, 1, idx)[:, 0]
                err = (pred - tgt.uv_local).norm(dim=1)[both]
                self.uv_err_sum += float(err.sum())
                self.uv_n += int(both.sum())
            self.type_correct += int((out.type_logits.argmax(1) == tgt.vehicle_type).sum())
            self.n += int(tgt.vehicle_type.numel())

    def result(self) -> dict[str, float]:
        inter = np.diag(self.conf)[1:].astype(np.float64)
        union = self.conf[1:, :].sum(1) + self.conf[:, 1:].sum(0) - np.diag(self.conf)[1:]
        valid = union > 0
        return {
            "part_miou": float(np.mean(inter[valid] / union[valid])) * 100 if valid.any() else 0.0,
            "mask_iou": 100.0 * self.mask_inter / max(self.mask_union, 1),
            "uv_err_local": self.uv_err_sum / max(self.uv_n, 1),
            "type_acc": 100.0 * self.type_correct / max(self.n, 1),
        }
