"""The multi-task loss L = L_mask + L_part + L_UV + L_type (paper eq. 8)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from perceive.network.outputs import RawDenseOutput


@dataclass(frozen=True)
class DenseTargets:
    """Training targets for N crops at the output resolution M (torch tensors)."""

    mask: torch.Tensor
    """(N, M, M) float {0, 1}: pixels of the crop's own vehicle."""
    part: torch.Tensor
    """(N, M, M) int64 part class 0..18 of the crop's own vehicle (0 elsewhere, other vehicles too)."""
    uv_local: torch.Tensor
    """(N, 2, M, M) float chart-local UV of the own vehicle's pixels (ignored elsewhere)."""
    vehicle_type: torch.Tensor
    """(N,) int64 index into VEHICLE_TYPES."""


def dense_loss(out: RawDenseOutput, tgt: DenseTargets, weights: dict[str, float]) -> dict[str, torch.Tensor]:
    """Per-term losses and their weighted sum under key 'total'."""
    l_mask = F.binary_cross_entropy_with_logits(out.mask_logits, tgt.mask)
    l_part = F.cross_entropy(out.part_logits, tgt.part)
    fg = tgt.part > 0
    if fg.any():
        # Eq. 1: each pixel's UV comes from the regressor of its (ground-truth, in training) part.
        idx = (tgt.part.clamp(min=1) - 1)[:, None, None].expand(-1, 1, 2, -1, -1)
        pred = torch.gather(out.uv, 1, idx)[:, 0]  # (N, 2, M, M)
        l_uv = F.smooth_l1_loss(pred.permute(0, 2, 3, 1)[fg], tgt.uv_local.permute(0, 2, 3, 1)[fg], beta=0.05)
    else:
        l_uv = out.uv.sum() * 0.0
    l_type = F.cross_entropy(out.type_logits, tgt.vehicle_type)
    terms = {"mask": l_mask, "part": l_part, "uv": l_uv, "type": l_type}
    terms["total"] = sum(weights.get(k, 1.0) * v for k, v in terms.items())
    return terms
