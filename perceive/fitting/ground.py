"""Camera height, pitch and roll over the road from fitted vehicles (no calibration target needed).

A vehicle fitted without the ground-plane prior gets its metric distance from its size prior (PnP on
the dense correspondences with the type's mean shape), so the bottom centre of its fitted 3D box is
a point of the road in the camera frame, and its up axis is the road normal there. A plane through
these points over several vehicles and frames gives the camera's height (the plane's distance) and
its pitch and roll (the plane's normal).

Why it works even though each vehicle's size is only known up to its type's spread: a common scale
error ``e`` of the vehicles moves every contact point along its viewing ray by ``e`` times its depth,
which changes ``n . p`` by ``e (n . p) = -e h`` for all of them alike: the height scales by
``1 + e`` and the normal (pitch, roll) is untouched. Pitch comes from how the contact height varies
with depth, roll from how it varies across the image.

Conventions: camera frame OpenCV; the plane is (n, d) with ``n . X + d = 0``, n the unit up normal
(camera -y for a level camera) and d the camera height. Pitch (down) and roll follow
:mod:`core.road` (``R_world_from_cam = R_LEVEL @ rot_x(-pitch) @ rot_z(roll)``), so the world of
:func:`core.road.camera_pose` has its origin on the ground below the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from core.road import camera_pose, ground_normal, ground_plane
from core.types import GroundPlane, VehicleFit


@dataclass(frozen=True)
class GroundObservation:
    """One fitted vehicle as evidence for the ground plane (camera frame)."""

    contact_m: np.ndarray
    """(3,) bottom centre of the fitted 3D box, camera frame, metres."""
    up: np.ndarray
    """(3,) the fitted vehicle's up axis, camera frame (unit)."""
    frame_index: int
    weight: float = 1.0
    """Fit confidence in [0, 1]."""


@dataclass(frozen=True)
class GroundEstimate:
    """Camera height, pitch and roll over the road, with bootstrap standard deviations."""

    height_m: float
    pitch_rad: float
    """Down from horizontal, radians."""
    roll_rad: float
    height_std_m: float
    """Bootstrap (over vehicles) standard deviation of the height, metres."""
    pitch_std_rad: float
    roll_std_rad: float
    vehicles: int
    """Observations given."""
    inliers: int
    """Observations within 3 robust sigmas of the final plane."""
    frames: int
    """Distinct frames the observations came from."""
    estimated: tuple[str, ...]
    """Which of 'height', 'pitch', 'roll' were estimated (the others were held fixed)."""
    rms_residual_m: float
    """RMS of the inliers' distances to the plane, metres."""

    def plane(self) -> GroundPlane:
        return ground_plane(self.height_m, self.pitch_rad, self.roll_rad)

    def T_world_from_cam(self) -> np.ndarray:
        return camera_pose(self.height_m, self.pitch_rad, self.roll_rad)

    def as_dict(self) -> dict:
        return {"height_m": self.height_m, "height_std_m": self.height_std_m,
                "pitch_deg": float(np.degrees(self.pitch_rad)), "pitch_std_deg": float(np.degrees(self.pitch_std_rad)),
                "roll_deg": float(np.degrees(self.roll_rad)), "roll_std_deg": float(np.degrees(self.roll_std_rad)),
                "vehicles": self.vehicles, "inliers": self.inliers, "frames": self.frames,
                "estimated": list(self.estimated), "rms_residual_m": self.rms_residual_m}


@dataclass(frozen=True)
class GroundEstimationConfig:
    """Which vehicles count and how they are weighted."""

    min_vehicles: int = 3
    """Fewer usable vehicles: no estimate (the caller falls back to its defaults)."""
    max_depth_m: float = 50.0
    """Farther contact points are left out (their fitted depth is least certain)."""
    min_box_height_px: float = 20.0
    """Smaller vehicles are left out."""
    sigma_base_m: float = 0.08
    """Plane-distance noise of a contact point: base, metres (size-prior spread times the height)."""
    sigma_per_m: float = 0.003
    """... plus this much per metre of depth (about 2 px at f = 700: a pixel of error moves a far
    point more; depth errors themselves hardly move a point off the plane, see the module doc)."""
    sigma_up: float = 0.1
    """Noise of a fitted vehicle's up axis (unit vector components, about 6 degrees); its weight
    against the contact points."""
    use_up: bool = True
    """Use the vehicles' up axes besides their contact points."""
    bootstrap: int = 100
    """Resamples for the standard deviations."""
    max_abs_pitch_deg: float = 25.0
    max_abs_roll_deg: float = 15.0


def observations_from_fits(fits: list[VehicleFit | None], frame_index: int,
                           cfg: GroundEstimationConfig = GroundEstimationConfig()) -> list[GroundObservation]:
    """Ground evidence of one frame's fits (made without the ground-plane prior)."""
    out = []
    for f in fits:
        if f is None:
            continue
        T = np.asarray(f.T_cam_from_vehicle, np.float64)
        p = T[:3, 3]
        if not (0.5 < p[2] <= cfg.max_depth_m):
            continue
        if f.detection is not None:
            b = f.detection.box_xyxy
            if float(b[3] - b[1]) < cfg.min_box_height_px:
                continue
        out.append(GroundObservation(contact_m=p.copy(), up=T[:3, 2].copy(), frame_index=int(frame_index),
                                     weight=float(np.clip(f.confidence, 0.05, 1.0))))
    return out


def _solve(P: np.ndarray, U: np.ndarray, w: np.ndarray, free: list[str], fixed: dict[str, float],
           cfg: GroundEstimationConfig, x0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Robust least squares of the free parameters; returns (height, pitch, roll) and the contact
    residuals (metres, signed distance of each point above the plane)."""
    sig = cfg.sigma_base_m + cfg.sigma_per_m * P[:, 2]
    sw = np.sqrt(w)

    def unpack(x):
        v = dict(fixed)
        v.update(zip(free, x))
        return v["height"], v["pitch"], v["roll"]

    def res(x):
        h, pitch, roll = unpack(x)
        n = ground_normal(pitch, roll)
        r = [sw * (P @ n + h) / sig]
        if cfg.use_up and ("pitch" in free or "roll" in free):
            r.append((sw[:, None] * (U - n) / cfg.sigma_up).ravel())
        return np.concatenate(r)

    if x0 is None:
        start = {"height": float(np.median(P[:, 1])) if "height" in free else fixed.get("height", 1.5),
                 "pitch": 0.0, "roll": 0.0}
        x0 = np.array([start[k] for k in free])
    lim = {"height": (0.1, 20.0), "pitch": (-np.radians(cfg.max_abs_pitch_deg), np.radians(cfg.max_abs_pitch_deg)),
           "roll": (-np.radians(cfg.max_abs_roll_deg), np.radians(cfg.max_abs_roll_deg))}
    lo = np.array([lim[k][0] for k in free])
    hi = np.array([lim[k][1] for k in free])
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
    # soft_l1: a vehicle fitted at the wrong depth (a wrong type, a truncated box) costs linearly,
    # not quadratically, so a few of them do not tilt the plane.
    sol = least_squares(res, x0, bounds=(lo, hi), loss="soft_l1", f_scale=1.5)
    h, pitch, roll = unpack(sol.x)
    return np.array([h, pitch, roll]), P @ ground_normal(pitch, roll) + h


def estimate_ground(obs: list[GroundObservation], height_m: float | None = None, pitch_rad: float | None = None,
                    roll_rad: float | None = None, cfg: GroundEstimationConfig = GroundEstimationConfig(),
                    seed: int = 0) -> GroundEstimate | None:
    """Robust plane through the vehicles' contact points; None with fewer than ``cfg.min_vehicles``.

    A given ``height_m`` / ``pitch_rad`` / ``roll_rad`` is held fixed; the others are estimated (roll
    is held at 0 when the pitch is given, since a camera whose pitch is known is usually levelled).
    """
    if roll_rad is None and pitch_rad is not None:
        roll_rad = 0.0
    fixed = {k: float(v) for k, v in (("height", height_m), ("pitch", pitch_rad), ("roll", roll_rad)) if v is not None}
    free = [k for k in ("height", "pitch", "roll") if k not in fixed]
    if len(obs) < cfg.min_vehicles or not free:
        return None
    P = np.stack([o.contact_m for o in obs])
    U = np.stack([o.up for o in obs])
    w = np.array([o.weight for o in obs])
    def sel(x_):  # the free parameters of a (height, pitch, roll) vector, as a start point
        return np.array([x_[("height", "pitch", "roll").index(k)] for k in free])

    x, r = _solve(P, U, w, free, fixed, cfg)
    # One round of outlier rejection (3 robust sigmas, at least 15 cm), then the final solve.
    sig = cfg.sigma_base_m + cfg.sigma_per_m * P[:, 2]
    mad = 1.4826 * np.median(np.abs(r / sig))
    keep = np.abs(r) <= np.maximum(3.0 * max(mad, 1.0) * sig, 0.15)
    if keep.sum() >= cfg.min_vehicles:
        x, r = _solve(P[keep], U[keep], w[keep], free, fixed, cfg, sel(x))
        r_all = P @ ground_normal(x[1], x[2]) + x[0]
    else:
        keep = np.ones(len(P), bool)
        r_all = r
    # Bootstrap over vehicles: honest spread of the estimate, including fit errors the noise model
    # does not know about.
    rng = np.random.default_rng(seed)
    idx = np.flatnonzero(keep)
    boots = []
    for _ in range(cfg.bootstrap):
        b = rng.choice(idx, len(idx), replace=True)
        if len(np.unique(b)) < min(cfg.min_vehicles, len(idx)):
            continue
        xb, _ = _solve(P[b], U[b], w[b], free, fixed, cfg, sel(x))
        boots.append(xb)
    sd = np.std(np.stack(boots), axis=0) if len(boots) >= 2 else np.full(3, np.nan)
    return GroundEstimate(height_m=float(x[0]), pitch_rad=float(x[1]), roll_rad=float(x[2]),
                          height_std_m=float(sd[0]), pitch_std_rad=float(sd[1]), roll_std_rad=float(sd[2]),
                          vehicles=len(obs), inliers=int(keep.sum()), frames=len({o.frame_index for o in obs}),
                          estimated=tuple(free), rms_residual_m=float(np.sqrt(np.mean(r_all[keep] ** 2))))


def position_on_ground(dense, cam, plane: GroundPlane) -> np.ndarray | None:
    """(3,) initial camera-frame position of a vehicle's bottom centre from a ground plane: the ray
    through the dense mask's bottom-centre cell meets the plane there (the visible bottom edge), and
    the box centre lies about half a vehicle width further along the ground-projected forward axis.
    Same as :func:`perceive.network.position.geometric_position` for a level camera, but it honours
    pitch and roll. None without a mask or when the ray does not meet the ground ahead."""
    if not dense.mask.any():
        return None
    centres = dense.cell_centres()
    v_bottom = float(centres[..., 1][dense.mask].max())
    u_mid = float(np.median(centres[..., 0][dense.mask]))
    n, d = np.asarray(plane[0], np.float64), float(plane[1])
    ray = np.array([(u_mid - cam.cx) / cam.fx, (v_bottom - cam.cy) / cam.fy, 1.0])
    den = float(n @ ray)
    if den > -2.0 / cam.fy:  # within 2 px of the horizon (or above it): the depth is meaningless
        return None
    p = ray * (-d / den)
    fwd = np.array([0.0, 0.0, 1.0]) - n[2] * n
    return p + fwd / np.linalg.norm(fwd)
