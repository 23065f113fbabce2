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


def merged_membership(num_part_classes: int) -> torch.Tensor:
    """(11, C) float: 0 where part class c counts as real label l, -inf elsewhere (log-space masks).

    Row 0 (unknown) allows every class: those pixels are dropped from the loss, but an all -inf row would
    still put NaN into the backward pass of logsumexp. Rows 1..9 are the merged classes, row 10 background."""
    from training.real_parts import MERGED_MEMBERS

    m = torch.full((len(MERGED_MEMBERS) + 2, num_part_classes), float("-inf"))
    m[0] = 0.0
    for k, members in enumerate(MERGED_MEMBERS):
        m[k + 1, list(members)] = 0.0
    m[len(MERGED_MEMBERS) + 1, 0] = 0.0
    return m


def partial_label_loss(out: RawDenseOutput, labels: torch.Tensor, membership: torch.Tensor
                       ) -> dict[str, torch.Tensor]:
    """Losses of real crops with merged, partial labels (N, M, M): 0 unknown, 1..9 merged, 10 background.

    Part term: -log of the summed probabilities of the label's member classes (a merged "wheel" is any
    of the four wheels), over labelled pixels only. Mask term: labelled parts are the car, background
    pixels are not; unknown pixels (roof, fenders, the photo's edge) supervise nothing."""
    known = labels > 0
    if not known.any():
        zero = out.part_logits.sum() * 0.0
        return {"real_part": zero, "real_mask": zero}
    logp = F.log_softmax(out.part_logits, dim=1)  # (N, C, M, M)
    allowed = membership.to(logp.device)[labels].permute(0, 3, 1, 2)  # (N, C, M, M) of 0 / -inf
    nll = -torch.logsumexp(logp + allowed, dim=1)
    l_part = nll[known].mean()
    bg = labels == membership.shape[0] - 1
    target = (~bg).float()
    l_mask = F.binary_cross_entropy_with_logits(out.mask_logits[known], target[known])
    return {"real_part": l_part, "real_mask": l_mask}
