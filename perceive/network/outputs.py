"""Raw network output, kept apart from the decoded per-vehicle result (DenseCorrespondence)."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class RawDenseOutput:
    """What :class:`perceive.network.model.DenseNet` returns for N crops (maps at side M = S/2)."""

    mask_logits: torch.Tensor
    """(N, M, M) float: instance-mask logits."""
    part_logits: torch.Tensor
    """(N, 19, M, M) float: part-class logits, 0 = background."""
    uv: torch.Tensor
    """(N, 18, 2, M, M) float in [0, 1]: per-part regressors of the chart-local (u, v)."""
    type_logits: torch.Tensor
    """(N, 7) float: vehicle-type logits over VEHICLE_TYPES."""
