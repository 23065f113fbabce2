"""Motion models of the refit: a static vehicle (one world pose) and a moving one (the bounded
kinematic model of :mod:`tracking.refit.bounded`: controls integrated into poses, velocity along
the heading, every solution within the motion bounds).

Pure functions of numpy arrays.
"""

from __future__ import annotations

import numpy as np

from tracking.refit.config import RefitConfig

STATIC_PARAMS = 4
"""x, y, z (metres, world) and yaw (radians) of the one pose."""


def static_poses(theta: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) positions and (K,) yaws of the static model: the same pose at every step."""
    return np.broadcast_to(theta[:3], (k, 3)), np.full(k, theta[3])


def unwrap_towards(yaw: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``yaw`` moved by whole turns to lie within pi of ``ref``."""
    return ref + np.mod(yaw - ref + np.pi, 2 * np.pi) - np.pi


def travel_heading(positions: np.ndarray, yaw: np.ndarray, times_s: np.ndarray, cfg: RefitConfig) -> np.ndarray:
    """(K,) unwrapped yaws of a track to start the moving model from: the direction of travel where
    the track moves faster than a car reverses, elsewhere its own yaw turned to agree (within a
    quarter turn) with the nearest such state (moving vehicles face their direction of travel; a
    start facing backwards would leave the solver reversing at its bound)."""
    yaw = np.asarray(yaw, np.float64).copy()
    if len(times_s) > 1:
        vel = np.gradient(np.asarray(positions, np.float64)[:, :2], times_s, axis=0)
        fast = np.linalg.norm(vel, axis=1) > cfg.reverse_max
        yaw[fast] = np.arctan2(vel[fast, 1], vel[fast, 0])
        if fast.any() and not fast.all():
            idx = np.flatnonzero(fast)
            near = idx[np.argmin(np.abs(np.arange(len(yaw))[:, None] - idx[None, :]), axis=1)]
            off = np.abs(np.mod(yaw - yaw[near] + np.pi, 2 * np.pi) - np.pi) > np.pi / 2
            yaw = np.where(~fast & off, yaw + np.pi, yaw)
    return np.unwrap(yaw)
