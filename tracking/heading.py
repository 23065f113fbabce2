"""Heading from motion: a moving vehicle points where it goes (which also settles the 180-degree
ambiguity of a monocular fit). Reversing vehicles are not modelled: a vehicle that moves fast
enough is taken to drive forwards."""

from __future__ import annotations

import numpy as np

from tracking.config import TrackerConfig
from tracking.kalman import wrap_angle


def speed_and_std(x: np.ndarray, P: np.ndarray) -> tuple[float, float]:
    """BEV speed of a state (m/s) and its standard deviation along the direction of motion."""
    v = np.asarray(x[4:6], dtype=np.float64)
    speed = float(np.hypot(v[0], v[1]))
    if speed < 1e-9:
        return 0.0, float(np.sqrt(0.5 * (P[4, 4] + P[5, 5])))
    u = v / speed
    return speed, float(np.sqrt(max(u @ P[4:6, 4:6] @ u, 0.0)))


def is_moving(x: np.ndarray, P: np.ndarray, cfg: TrackerConfig) -> bool:
    """True when the speed is above ``cfg.heading_min_speed`` and clearly above its uncertainty."""
    speed, std = speed_and_std(x, P)
    return speed > cfg.heading_min_speed and speed > cfg.heading_speed_sigmas * std


def disagrees_with_motion(x: np.ndarray, P: np.ndarray, cfg: TrackerConfig) -> bool:
    """True when the state's yaw points more than 90 degrees away from a confident motion."""
    if not is_moving(x, P, cfg):
        return False
    heading = np.arctan2(x[5], x[4])
    return bool(abs(wrap_angle(x[3] - heading)) > np.pi / 2)


def blend_weights(speed: np.ndarray, speed_std: np.ndarray, cfg: TrackerConfig) -> np.ndarray:
    """(K,) weight of the motion direction in the output yaw: 0 below ``heading_min_speed`` (or an
    uncertain speed), rising linearly to ``heading_blend_max`` at ``heading_full_speed``."""
    speed = np.asarray(speed, dtype=np.float64)
    ramp = np.clip((speed - cfg.heading_min_speed) / (cfg.heading_full_speed - cfg.heading_min_speed), 0.0, 1.0)
    confident = speed > cfg.heading_speed_sigmas * np.asarray(speed_std, dtype=np.float64)
    return np.where(confident, ramp * cfg.heading_blend_max, 0.0)


def blend_heading(yaw: np.ndarray, velocity_xy: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(K,) continuous yaw pulled toward the direction of motion by ``weights``.

    The target is the velocity direction, or its opposite where the yaw points backwards (a
    reversing vehicle keeps its orientation), so the blend never introduces a 180-degree turn.
    """
    yaw = np.asarray(yaw, dtype=np.float64)
    v = np.asarray(velocity_xy, dtype=np.float64).reshape(-1, 2)
    motion = np.arctan2(v[:, 1], v[:, 0])
    d = wrap_angle(motion - yaw)
    d = np.where(np.abs(d) > np.pi / 2, wrap_angle(d + np.pi), d)
    return yaw + np.asarray(weights, dtype=np.float64) * d
