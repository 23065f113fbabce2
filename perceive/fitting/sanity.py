"""Sanity filter of fitted vehicles: implausible fits are dropped before anything is written.

A monocular fit can go absurdly wrong (a box above the horizon placed 2,000 km away, a car squashed
to 0.8 m): such a vehicle is worse than none for every consumer (tracks, scene files, KITTI lines).
:func:`implausibility` names the first reason a fit fails, or returns None for a sane one:

- ``range``: its position is farther than ``max_range_m`` or behind the camera, or not finite;
- ``horizon``: the bottom edge of its 2D box lies on or above the horizon line of the ground plane
  (no vehicle standing on that ground can be seen there);
- ``off-ground``: its fitted bottom centre is farther than ``max_ground_offset_m`` from the plane;
- ``dimensions``: a fitted length, width or height outside the type's plausible range
  (:mod:`perceive.fitting.size_priors`);
- ``not-converged``: the least-squares solve stopped without converging, or its reprojection error
  stayed far above what a correct pose leaves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.types import CameraIntrinsics, GroundPlane, VehicleFit
from perceive.fitting.size_priors import size_prior


@dataclass(frozen=True)
class SanityConfig:
    """Limits of a plausible fit."""

    max_range_m: float = 150.0
    """Farthest plausible vehicle (distance of its bottom centre from the camera), metres."""
    horizon_margin_px: float = 1.0
    """The box bottom must lie at least this far below the horizon line, pixels."""
    max_ground_offset_m: float = 1.5
    """Largest distance of the fitted bottom centre from the ground plane, metres (with a plane)."""
    size_source: str = "kitti"
    """Statistics the dimension ranges come from ('kitti' or 'model', see size_priors)."""
    range_sigmas: float = 4.0
    """Half-width of a type's plausible range, in standard deviations of its size prior."""
    max_ec: float = 8.0
    """Largest final dense reprojection energy Ec (normalised: about 1 for a 2%-of-box-diagonal
    misfit) of a converged fit."""


def horizon_row(cam: CameraIntrinsics, plane: GroundPlane, u: float) -> float | None:
    """Image row of the ground plane's horizon line at column ``u`` (None when the line is vertical,
    a camera rolled by 90 degrees). Rows below it (larger v) see the ground."""
    n = np.asarray(plane[0], np.float64)
    # Horizon: pixels whose ray is parallel to the plane, n . K^-1 (u, v, 1) = 0.
    a, b, c = n[0] / cam.fx, n[1] / cam.fy, n[2] - n[0] * cam.cx / cam.fx - n[1] * cam.cy / cam.fy
    if abs(b) < 1e-12:
        return None
    return float(-(a * u + c) / b)


def below_horizon(cam: CameraIntrinsics, plane: GroundPlane, u: float, v: float,
                  margin_px: float = 0.0) -> bool:
    """Whether pixel (u, v) sees the ground ahead, at least ``margin_px`` below the horizon."""
    n = np.asarray(plane[0], np.float64)
    ray = np.array([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0])
    # n points up: a ray towards the ground has n . ray < 0; the margin is in pixels along v.
    return bool(n @ ray < -margin_px * abs(n[1]) / cam.fy)


def implausibility(fit: VehicleFit, cam: CameraIntrinsics, plane: GroundPlane | None = None,
                   cfg: SanityConfig = SanityConfig(), model=None) -> str | None:
    """The reason ``fit`` is implausible ('range', 'horizon', 'off-ground', 'dimensions',
    'not-converged', with details), or None when it is sane. ``plane``: the ground plane (n, d) in
    the camera frame (n up), when known; ``model``: the deformable model, for ``size_source='model'``."""
    T = np.asarray(fit.T_cam_from_vehicle, np.float64)
    t = T[:3, 3]
    if not np.all(np.isfinite(T)):
        return "range: non-finite pose"
    dist = float(np.linalg.norm(t))
    if t[2] <= 0 or dist > cfg.max_range_m:
        return f"range: {dist:.1f} m (z {t[2]:.1f} m; limit {cfg.max_range_m:.0f} m)"
    if plane is not None:
        if fit.detection is not None:
            x1, _, x2, y2 = (float(v) for v in fit.detection.box_xyxy)
            if not any(below_horizon(cam, plane, u, y2, cfg.horizon_margin_px) for u in (x1, 0.5 * (x1 + x2), x2)):
                return f"horizon: box bottom at row {y2:.1f} is not below the horizon"
        off = float(np.asarray(plane[0], np.float64) @ t + float(plane[1]))
        if abs(off) > cfg.max_ground_offset_m:
            return f"off-ground: bottom centre {off:+.2f} m from the ground plane"
    # KITTI statistics know two families (Car, Van) and the network's type is often wrong on real
    # images, so there a size is plausible when it fits either family.
    types = [fit.vehicle_type] if cfg.size_source != "kitti" else ["notchback", "van"]
    lwh = np.asarray(fit.dimensions_lwh, np.float64)
    ranges = [size_prior(vt, cfg.size_source, model).range_lwh(cfg.range_sigmas) for vt in types]
    if not any(np.all(np.isfinite(lwh)) and np.all(lwh >= lo) and np.all(lwh <= hi) for lo, hi in ranges):
        text = " or ".join(f"{lo[0]:.2f}-{hi[0]:.2f}/{lo[1]:.2f}-{hi[1]:.2f}/{lo[2]:.2f}-{hi[2]:.2f}" for lo, hi in ranges)
        return f"dimensions: l/w/h {lwh[0]:.2f}/{lwh[1]:.2f}/{lwh[2]:.2f} m outside the {fit.vehicle_type} range {text} m"
    res = fit.residuals
    if res is None:
        return None
    if not res.converged:
        return "not-converged: the least-squares solve did not converge"
    ec = res.ec
    if ec is not None and not (np.isfinite(ec) and ec <= cfg.max_ec):
        return f"not-converged: reprojection energy Ec {ec:.1f} above {cfg.max_ec:.1f}"
    return None
