"""Pose initialisation from dense correspondences: PnP-RANSAC (A), with the type prior shape (B), and
started from the predicted initial position (C)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.types import CameraIntrinsics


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
             iterations: int, position: np.ndarray | None = None, seed: int = 0,
             prior_T: np.ndarray | None = None, prior_margin: float = 0.25) -> PoseInit | None:
    """PnP-RANSAC on (N, 3) model points and (N, 2) pixels; None when no pose explains them.

    With ``position`` (C), LM refinement also starts from that translation, and the better of the
    two refined poses (lower median inlier error) is kept: the predicted position resolves the
    depth/size ambiguity of a far, small vehicle without ever making a good PnP worse.

    With ``prior_T`` (a track's predicted pose, camera <- vehicle), LM also starts from that whole
    pose, and it is kept whenever its median error is within ``prior_margin`` (relative) of the best
    other candidate: where the correspondences cannot tell front from back (a symmetric view, a
    confused UV map) the track's heading decides, instead of whichever way RANSAC happened to go.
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
    if prior_T is not None and np.all(np.isfinite(prior_T)) and prior_T[2, 3] > 0:
        cand = _refine_from(X, px, K, prior_T[:3, :3], prior_T[:3, 3], thr)
        # Compare like with like: both on their own inliers, and the prior's pose must explain
        # about as many points as the best hypothesis.
        if cand is not None and (best is None or (cand.median_px <= (1.0 + prior_margin) * best.median_px
                                                  and cand.inliers.sum() >= (1.0 - prior_margin) * best.inliers.sum())):
            best = cand
    return best


def _refine_from(X: np.ndarray, px: np.ndarray, K: np.ndarray, R0: np.ndarray, t0: np.ndarray, thr: float,
                 rounds: int = 3) -> PoseInit | None:
    """Robust LM refinement from a given pose: its own inliers (first with a loose threshold, since
    a predicted pose is off by a few pixels) are refined on, re-selected, refined again. RANSAC's
    inliers cannot be used: they belong to RANSAC's hypothesis and may exclude exactly the points
    that support this pose."""
    rv = cv2.Rodrigues(np.ascontiguousarray(R0, np.float64))[0]
    tv = np.asarray(t0, np.float64).reshape(3, 1).copy()
    R, t = cv2.Rodrigues(rv)[0], tv.ravel()
    inl = _reproj(R, t, X, px, K) <= 4.0 * thr
    for _ in range(rounds):
        if inl.sum() < 6:
            return None
        rv, tv = cv2.solvePnPRefineLM(X[inl], px[inl], K, None, rv, tv)
        R, t = cv2.Rodrigues(rv)[0], tv.ravel()
        if t[2] <= 0:
            return None
        err = _reproj(R, t, X, px, K)
        inl = err <= thr
    if inl.sum() < 6:
        return None
    return PoseInit(R=R, t=t, inliers=inl, median_px=float(np.median(err[inl])))
