"""Data association: a combined 3D (BEV centre distance) and 2D (box IoU) cost, gating, and the
Hungarian assignment of :func:`scipy.optimize.linear_sum_assignment`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from core.geometry import box_iou
from tracking.config import TrackerConfig

INFEASIBLE = 1e6
"""Cost given to gated-out pairs (never accepted as a match)."""


def gate_radius(position_std: np.ndarray, cfg: TrackerConfig) -> np.ndarray:
    """(N,) gating radius per track from the spread of its predicted BEV position, metres."""
    r = cfg.gate_sigma * np.asarray(position_std, dtype=np.float64)
    return np.clip(r, cfg.gate_min_m, cfg.gate_max_m)


def gated_distance(track_xy: np.ndarray, track_cov: np.ndarray, obs_xy: np.ndarray, obs_cov: np.ndarray,
                   cfg: TrackerConfig) -> np.ndarray:
    """(N, M) BEV distance of each track-observation pair in units of its gate (1 on the gate's edge).

    The gate is the ellipse of the innovation covariance S = P_xy (track, (N, 2, 2)) + R_xy
    (observation, (M, 2, 2)) scaled by ``cfg.gate_sigma``, each semi-axis clipped to
    [``gate_min_m``, ``gate_max_m``]: a far vehicle, whose monocular depth is uncertain, may jump
    farther along the line of sight than across it. With isotropic covariances this is the
    distance divided by :func:`gate_radius`.
    """
    track_xy = np.asarray(track_xy, dtype=np.float64).reshape(-1, 2)
    obs_xy = np.asarray(obs_xy, dtype=np.float64).reshape(-1, 2)
    S = np.asarray(track_cov, dtype=np.float64)[:, None] + np.asarray(obs_cov, dtype=np.float64)[None, :]
    lam, vec = np.linalg.eigh(S)  # (N, M, 2), (N, M, 2, 2): columns are the axes
    radius = np.clip(cfg.gate_sigma * np.sqrt(np.maximum(lam, 0.0)), cfg.gate_min_m, cfg.gate_max_m)
    y = obs_xy[None, :, :] - track_xy[:, None, :]
    proj = np.einsum("nmij,nmi->nmj", vec, y)
    return np.sqrt(np.sum((proj / radius) ** 2, axis=-1))


def association_cost(track_xy: np.ndarray, radius: np.ndarray | None, obs_xy: np.ndarray,
                     track_boxes: list[np.ndarray | None] | None, obs_boxes: list[np.ndarray | None] | None,
                     cfg: TrackerConfig, gated: np.ndarray | None = None) -> np.ndarray:
    """(N, M) cost of pairing track i (predicted BEV centre ``track_xy[i]``) with observation j.

    3D term: BEV centre distance divided by the track's gating radius (0..1 inside the gate), or
    ``gated`` (N, M) from :func:`gated_distance` when given (then ``radius`` is unused);
    2D term: 1 - IoU, only where both the track's (previous-frame) box and the observation's box are
    known. The terms are averaged with ``cfg.weight_3d`` and ``cfg.weight_2d``; pairs farther than
    the radius cost :data:`INFEASIBLE`, unless their boxes overlap at IoU ``cfg.gate_iou_rescue`` or
    more: those cost 1 + (1 - IoU), more than any pair inside the gate.
    """
    track_xy = np.asarray(track_xy, dtype=np.float64).reshape(-1, 2)
    obs_xy = np.asarray(obs_xy, dtype=np.float64).reshape(-1, 2)
    n, m = len(track_xy), len(obs_xy)
    if gated is not None:
        c3 = np.asarray(gated, dtype=np.float64).reshape(n, m)
    else:
        d = np.linalg.norm(track_xy[:, None, :] - obs_xy[None, :, :], axis=2)
        c3 = d / np.asarray(radius, dtype=np.float64).reshape(-1, 1)
    cost = c3.copy()
    rescued = np.zeros((n, m))  # 1 + (1 - IoU) where a box overlap makes a gated-out pair feasible
    if track_boxes is not None and obs_boxes is not None and n and m:
        ti = [i for i, b in enumerate(track_boxes) if b is not None]
        oj = [j for j, b in enumerate(obs_boxes) if b is not None]
        if ti and oj:
            iou = box_iou(np.stack([track_boxes[i] for i in ti]), np.stack([obs_boxes[j] for j in oj]))
            if cfg.weight_2d > 0:
                w3, w2 = cfg.weight_3d, cfg.weight_2d
                cost[np.ix_(ti, oj)] = (w3 * c3[np.ix_(ti, oj)] + w2 * (1.0 - iou)) / (w3 + w2)
            if cfg.gate_iou_rescue > 0:
                rescued[np.ix_(ti, oj)] = np.where(iou >= cfg.gate_iou_rescue, 2.0 - iou, 0.0)
    out = c3 > 1.0
    cost[out] = np.where(rescued[out] > 0, rescued[out], INFEASIBLE)
    return cost


@dataclass(frozen=True)
class Assignment:
    matches: tuple[tuple[int, int], ...]
    """(track row, observation column) pairs."""
    unmatched_tracks: tuple[int, ...]
    unmatched_observations: tuple[int, ...]


def assign(cost: np.ndarray) -> Assignment:
    """Minimum-cost one-to-one assignment; pairs at :data:`INFEASIBLE` are left unmatched."""
    cost = np.asarray(cost, dtype=np.float64)
    n, m = cost.shape if cost.ndim == 2 else (0, 0)
    matches = []
    if n and m:
        rows, cols = linear_sum_assignment(cost)
        matches = [(int(r), int(c)) for r, c in zip(rows, cols) if cost[r, c] < INFEASIBLE]
    mt = {r for r, _ in matches}
    mo = {c for _, c in matches}
    return Assignment(tuple(matches), tuple(i for i in range(n) if i not in mt),
                      tuple(j for j in range(m) if j not in mo))
