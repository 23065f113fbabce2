"""Rauch-Tung-Striebel smoother over a finished track's filter history."""

from __future__ import annotations

import numpy as np


def rts_smooth(x_post: np.ndarray, P_post: np.ndarray, x_prior: np.ndarray, P_prior: np.ndarray,
               F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed states and covariances of a linear Gaussian state-space history.

    ``x_post`` (K, n), ``P_post`` (K, n, n): filtered estimates at each step; ``x_prior``,
    ``P_prior``: the predictions for each step made from the previous one (row 0 unused);
    ``F`` (K, n, n): ``F[k]`` is the transition from step k-1 to step k (row 0 unused). Steps
    without a measurement simply have ``x_post[k] = x_prior[k]``. Angles in the state must be
    continuous (unwrapped).
    """
    x_post = np.asarray(x_post, dtype=np.float64)
    P_post = np.asarray(P_post, dtype=np.float64)
    k_steps = len(x_post)
    xs = x_post.copy()
    Ps = P_post.copy()
    for k in range(k_steps - 2, -1, -1):
        Pp = P_prior[k + 1]
        C = np.linalg.solve(Pp.T, (P_post[k] @ F[k + 1].T).T).T  # P_post F^T Pp^-1
        xs[k] = x_post[k] + C @ (xs[k + 1] - x_prior[k + 1])
        Ps[k] = P_post[k] + C @ (Ps[k + 1] - Pp) @ C.T
    return xs, Ps
