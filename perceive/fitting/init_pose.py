"""Pose initialisation from dense correspondences: PnP-RANSAC (A), with the type prior shape (B), and
started from the predicted initial position (C)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perceive.types import CameraIntrinsics


@dataclass(frozen=True)
class PoseInit:
    """Result of the initialisation."""

    R: np.ndarray
    """(3, 3) rotation camera <- vehicle."""
    t: np.ndarray
    """(3,) translation camera <- vehicle, metres."""
    inliers: np.ndarray
    """(N,) bool RANSAC inliers."""
    median_px: float
    """Median reprojection error of the inliers, pixels."""


def _reproj(R: np.ndarray, t: np.ndarray, X: np.ndarray, px: np.ndarray, K: np.ndarray) -> np.ndarray:
    Xc = X @ R.T + t
    z = np.maximum(Xc[:, 2], 1e-6)
    uv = np.stack([K[0, 0] * Xc[:, 0] / z + K[0, 2], K[1, 1] * Xc[:, 1] / z + K[1, 2]], 1)
    err = np.linalg.norm(uv - px, axis=1)
    err[Xc[:, 2] <= 0] = 1e9
    return err


def pnp_init(X: np.ndarray, pixels: np.ndarray, cam: CameraIntrinsics, box_diag: float, reproj_frac: float,
             iterations: int, position: np.ndarray | None = None, seed: int = 0) -> PoseInit | None:
    """PnP-RANSAC on (N, 3) model points and (N, 2) pixels; None when no pose explains them.

    With ``position`` (C), LM refinement also starts from that translation, and the better of the
    two refined poses (lower median inlier error) is kept: the predicted position resolves the
    depth/size ambiguity of a far, small vehicle without ever making a good PnP worse.
    """
    K = cam.K
    X = np.ascontiguousarray(X, np.float64)
    px = np.ascontiguousarray(pixels, np.float64)
    thr = max(1.0, reproj_frac * box_diag)
    cv2.setRNGSeed(seed)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(X, px, K, None, iterationsCount=iterations, reprojectionError=thr,
                                             confidence=0.999, flags=cv2.SOLVEPNP_EPNP)
    if not ok or inl is None or len(inl) < 6:
        return None
    inliers = np.zeros(len(X), bool)
    inliers[inl.ravel()] = True
    candidates = []
    rv, tv = cv2.solvePnPRefineLM(X[inliers], px[inliers], K, None, rvec.copy(), tvec.copy())
    candidates.append((rv, tv))
    if position is not None and np.all(np.isfinite(position)) and position[2] > 0:
        rv2, tv2 = cv2.solvePnPRefineLM(X[inliers], px[inliers], K, None, rvec.copy(),
                                        np.asarray(position, np.float64).reshape(3, 1).copy())
        candidates.append((rv2, tv2))
    best = None
    for rv, tv in candidates:
        R = cv2.Rodrigues(rv)[0]
        t = tv.ravel()
        if t[2] <= 0:
            continue
        med = float(np.median(_reproj(R, t, X[inliers], px[inliers], K)))
        if best is None or med < best.median_px:
            err = _reproj(R, t, X, px, K)
            best = PoseInit(R=R, t=t, inliers=err <= thr, median_px=med)
    return best
