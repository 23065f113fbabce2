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

The road point of a vehicle is where its tyres meet the road in the image, not the fitted box's
bottom centre (:func:`anchored_contact`): a shape fitted too tall or too flat moves that centre off
the road at an unchanged depth, an error the box's bottom row does not have.

Conventions: camera frame OpenCV; the plane is (n, d) with ``n . X + d = 0``, n the unit up normal
(camera -y for a level camera) and d the camera height. Pitch (down) and roll follow
:mod:`core.road` (``R_world_from_cam = R_LEVEL @ rot_x(-pitch) @ rot_z(roll)``), so the world of
:func:`core.road.camera_pose` has its origin on the ground below the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from core.camera import back_project, project
from core.road import camera_pose, ground_normal, ground_plane
from core.types import CameraIntrinsics, GroundPlane, VehicleFit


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
    vehicle: int = -1
    """The same number for one vehicle seen in several frames (its observations share one size
    factor, see :func:`estimate_ground`); -1: not known to be any other observation's vehicle."""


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
    distinct_vehicles: int = 0
    """Vehicles the observations are of (observations of one vehicle in several frames count once)."""

    def plane(self) -> GroundPlane:
        return ground_plane(self.height_m, self.pitch_rad, self.roll_rad)

    def T_world_from_cam(self) -> np.ndarray:
        return camera_pose(self.height_m, self.pitch_rad, self.roll_rad)

    def as_dict(self) -> dict:
        return {"height_m": self.height_m, "height_std_m": self.height_std_m,
                "pitch_deg": float(np.degrees(self.pitch_rad)), "pitch_std_deg": float(np.degrees(self.pitch_std_rad)),
                "roll_deg": float(np.degrees(self.roll_rad)), "roll_std_deg": float(np.degrees(self.roll_std_rad)),
                "vehicles": self.vehicles, "inliers": self.inliers, "frames": self.frames,
                "estimated": list(self.estimated), "rms_residual_m": self.rms_residual_m,
                "distinct_vehicles": self.distinct_vehicles}


@dataclass(frozen=True)
class GroundEstimationConfig:
    """Which vehicles count and how they are weighted."""

    min_vehicles: int = 3
    """Fewer distinct usable vehicles: no estimate (the caller looks at more frames or falls back to
    its defaults)."""
    max_depth_m: float = 50.0
    """Farther contact points are left out (their fitted depth is least certain)."""
    min_box_height_px: float = 20.0
    """Smaller vehicles are left out."""
    sigma_base_m: float = 0.04
    """Plane-distance noise of one road point beyond its vehicle's size error: base, metres (the
    fit's depth from frame to frame, a pixel or two of the box's bottom row)."""
    sigma_per_m: float = 0.003
    """... plus this much per metre of depth (about 2 px at f = 700: a pixel of error moves a far
    point more; depth errors themselves hardly move a point off the plane, see the module doc)."""
    scale_sigma: float = 0.05
    """Spread of one vehicle's size about its type's prior, as a fraction (log scale): KITTI's cars
    vary by 3-11 % per dimension (:mod:`perceive.fitting.size_priors`), about 5 % in the overall
    scale the fit's depth follows. Shared by all the frames of a vehicle."""
    sigma_up: float = 0.1
    """Noise of a fitted vehicle's up axis (unit vector components, about 6 degrees); its weight
    against the contact points."""
    use_up: bool = True
    """Use the vehicles' up axes besides their contact points."""
    bootstrap: int = 100
    """Resamples for the standard deviations."""
    max_abs_pitch_deg: float = 25.0
    max_abs_roll_deg: float = 15.0


def anchored_contact(fit: VehicleFit, cam: CameraIntrinsics, border_px: float = 2.0) -> np.ndarray | None:
    """(3,) camera-frame road point of a fitted vehicle, metres: its mesh vertex lowest in the image,
    moved along its image column onto the detection box's bottom row at the vertex's fitted depth,
    then down the vehicle's up axis by the vertex's height over the vehicle's bottom.

    Why not the box's bottom centre: a fitted shape too tall (a van for an MPV) or a pose tilted sinks
    that centre below the road at an unchanged depth (on the synthetic clips by 4 cm in the median and
    up to 1.2 m), and the plane through such points is too low; the box's bottom row is where the
    tyres meet the road, whatever the fitted shape. Only the depth's error is left, which scales the
    height (module docstring). None without a box or mesh, or for a box cut by the image's bottom."""
    if fit.detection is None or fit.mesh is None:
        return None
    v_bottom = float(fit.detection.box_xyxy[3])
    if v_bottom >= cam.height - 1 - border_px:
        return None
    T = np.asarray(fit.T_cam_from_vehicle, np.float64)
    verts = np.asarray(fit.mesh.vertices, np.float64)
    uv, z = project(cam, verts @ T[:3, :3].T + T[:3, 3])
    ok = np.isfinite(uv[:, 1]) & (z > 0.1)
    if not ok.any():
        return None
    k = int(np.flatnonzero(ok)[np.argmax(uv[ok, 1])])
    on_row = back_project(cam, np.array([[uv[k, 0], v_bottom]]), z[k:k + 1])[0]
    return on_row - verts[k, 2] * T[:3, 2]


def observations_from_fits(fits: list[VehicleFit | None], frame_index: int,
                           cfg: GroundEstimationConfig = GroundEstimationConfig(),
                           camera: CameraIntrinsics | None = None,
                           vehicle_ids: list[int] | None = None) -> list[GroundObservation]:
    """Ground evidence of one frame's fits (made without the ground-plane prior). With ``camera`` each
    vehicle's road point is :func:`anchored_contact` where it has one, else its fitted bottom centre;
    ``vehicle_ids`` (one per fit) say which vehicle each fit is of (:attr:`GroundObservation.vehicle`)."""
    out = []
    for i, f in enumerate(fits):
        if f is None:
            continue
        T = np.asarray(f.T_cam_from_vehicle, np.float64)
        p = T[:3, 3]
        anchored = None if camera is None else anchored_contact(f, camera)
        if anchored is not None:
            p = anchored
        if not (0.5 < p[2] <= cfg.max_depth_m):
            continue
        if f.detection is not None:
            b = f.detection.box_xyxy
            if float(b[3] - b[1]) < cfg.min_box_height_px:
                continue
        out.append(GroundObservation(contact_m=p.copy(), up=T[:3, 2].copy(), frame_index=int(frame_index),
                                     weight=float(np.clip(f.confidence, 0.05, 1.0)),
                                     vehicle=-1 if vehicle_ids is None else int(vehicle_ids[i])))
    return out


@dataclass(frozen=True)
class _Evidence:
    """The observations as arrays for the solver: points, up axes, weights and vehicle groups."""

    P: np.ndarray
    """(N, 3) road points, camera frame, metres."""
    U: np.ndarray
    """(N, 3) up axes."""
    w: np.ndarray
    """(N,) weights."""
    group: np.ndarray
    """(N,) int, 0..G-1: the vehicle each observation is of (one scale factor per vehicle)."""

    @staticmethod
    def of(obs: list[GroundObservation]) -> _Evidence:
        keys = [(o.vehicle,) if o.vehicle >= 0 else ("single", k) for k, o in enumerate(obs)]
        ids = {key: g for g, key in enumerate(dict.fromkeys(keys))}
        return _Evidence(np.stack([o.contact_m for o in obs]), np.stack([o.up for o in obs]),
                         np.array([o.weight for o in obs]), np.array([ids[key] for key in keys]))

    @property
    def groups(self) -> int:
        return int(self.group.max()) + 1

    def take(self, rows: np.ndarray) -> _Evidence:
        """The observations ``rows`` (repeats allowed), their groups renumbered 0..G'-1."""
        _, g = np.unique(self.group[rows], return_inverse=True)
        return _Evidence(self.P[rows], self.U[rows], self.w[rows], g.reshape(-1))


def _solve(ev: _Evidence, free: list[str], fixed: dict[str, float], cfg: GroundEstimationConfig,
           x0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Robust maximum a posteriori plane and vehicle scales; returns (height, pitch, roll) and the
    road points' residuals (metres, signed distance above the plane, before the scales).

    Each vehicle's road points are scaled about the camera by its own factor exp(-c): a vehicle
    larger than its prior by 5 % was fitted 5 % too close in every frame (module docstring), with
    ``c`` ~ N(0, ``scale_sigma``) its size prior. Seen at several depths (it or the camera moves),
    a vehicle's points tell the road's tilt whatever its size; seen once, its factor and the plane
    share the residual as the earlier per-point noise did."""
    P, U, sw = ev.P, ev.U, np.sqrt(ev.w)
    sig = cfg.sigma_base_m + cfg.sigma_per_m * P[:, 2]
    with_up = cfg.use_up and ("pitch" in free or "roll" in free)
    prior = 1.0 / cfg.scale_sigma ** 2

    def unpack(x):
        v = dict(fixed)
        v.update(zip(free, x))
        return v["height"], v["pitch"], v["roll"]

    def res(x):
        h, pitch, roll = unpack(x)
        n = ground_normal(pitch, roll)
        q = P @ n
        # The scales are profiled out: for a given plane each vehicle's best factor is a weighted
        # linear least-squares solution (residual linear in c for small c), in closed form.
        a, b = sw * q / sig, sw * (q + h) / sig
        c = np.clip(np.bincount(ev.group, a * b, ev.groups) / (np.bincount(ev.group, a * a, ev.groups) + prior),
                    -1.0, 1.0)
        r = [sw * (np.exp(-c[ev.group]) * q + h) / sig]
        if with_up:
            r.append((sw[:, None] * (U - n) / cfg.sigma_up).ravel())
        r.append(c / cfg.scale_sigma)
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


def _inliers(ev: _Evidence, r: np.ndarray, h: float, cfg: GroundEstimationConfig) -> np.ndarray:
    """(N,) bool: residuals within 3 robust sigmas (at least 15 cm) of the plane, the sigma of a
    point with its vehicle's size spread (a vehicle of the wrong size is out in every frame)."""
    sig = np.hypot(cfg.sigma_base_m + cfg.sigma_per_m * ev.P[:, 2], cfg.scale_sigma * h)
    mad = 1.4826 * np.median(np.abs(r / sig))
    return np.abs(r) <= np.maximum(3.0 * max(mad, 1.0) * sig, 0.15)


def _bootstrap(ev: _Evidence, free: list[str], fixed: dict[str, float], cfg: GroundEstimationConfig,
               x: np.ndarray, seed: int) -> np.ndarray:
    """(3,) standard deviations of (height, pitch, roll) over resamples of whole vehicles (their
    frames together: frames of one vehicle are not independent evidence)."""
    rng = np.random.default_rng(seed)
    members = [np.flatnonzero(ev.group == g) for g in range(ev.groups)]
    start = np.array([x[("height", "pitch", "roll").index(k)] for k in free])
    boots = []
    for _ in range(cfg.bootstrap):
        pick = rng.integers(0, len(members), len(members))
        if len(np.unique(pick)) < min(cfg.min_vehicles, len(members)):
            continue
        xb, _ = _solve(ev.take(np.concatenate([members[g] for g in pick])), free, fixed, cfg, start)
        boots.append(xb)
    return np.std(np.stack(boots), axis=0) if len(boots) >= 2 else np.full(3, np.nan)


def estimate_ground(obs: list[GroundObservation], height_m: float | None = None, pitch_rad: float | None = None,
                    roll_rad: float | None = None, cfg: GroundEstimationConfig = GroundEstimationConfig(),
                    seed: int = 0) -> GroundEstimate | None:
    """Robust plane through the vehicles' road points, one size factor per vehicle
    (:func:`_solve`); None with fewer than ``cfg.min_vehicles`` distinct vehicles.

    A given ``height_m`` / ``pitch_rad`` / ``roll_rad`` is held fixed; the others are estimated (roll
    is held at 0 when the pitch is given, since a camera whose pitch is known is usually levelled).
    """
    if roll_rad is None and pitch_rad is not None:
        roll_rad = 0.0
    fixed = {k: float(v) for k, v in (("height", height_m), ("pitch", pitch_rad), ("roll", roll_rad)) if v is not None}
    free = [k for k in ("height", "pitch", "roll") if k not in fixed]
    if len(obs) < cfg.min_vehicles or not free:
        return None
    ev = _Evidence.of(obs)
    if ev.groups < cfg.min_vehicles:  # one vehicle in many frames is one vehicle's size
        return None
    x, r = _solve(ev, free, fixed, cfg)
    # One round of outlier rejection, then the final solve.
    keep = _inliers(ev, r, x[0], cfg)
    if keep.sum() >= cfg.min_vehicles:
        x, _ = _solve(ev.take(np.flatnonzero(keep)), free, fixed, cfg,
                      np.array([x[("height", "pitch", "roll").index(k)] for k in free]))
    else:
        keep = np.ones(len(ev.P), bool)
    r_all = ev.P @ ground_normal(x[1], x[2]) + x[0]
    sd = _bootstrap(ev.take(np.flatnonzero(keep)), free, fixed, cfg, x, seed)
    return GroundEstimate(height_m=float(x[0]), pitch_rad=float(x[1]), roll_rad=float(x[2]),
                          height_std_m=float(sd[0]), pitch_std_rad=float(sd[1]), roll_std_rad=float(sd[2]),
                          vehicles=len(obs), inliers=int(keep.sum()), frames=len({o.frame_index for o in obs}),
                          estimated=tuple(free), rms_residual_m=float(np.sqrt(np.mean(r_all[keep] ** 2))),
                          distinct_vehicles=ev.groups)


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
