"""Physically plausible tracks at export: kinematic bounds, one pose for a parked car, heading along
the direction of travel, no two vehicles in one place.

Pure functions on :class:`core.types.Track` (world frame Z up, metres, seconds; conventions in
:mod:`core.types`); the bounds are :class:`tracking.config.PlausibilityConfig`.
:func:`make_plausible` is the export check (docs/design.md#physically-plausible-output):

1. static tracks (``Track.motion == 'static'``, or a 'moving' track whose net speed is below
   ``static_max_speed_mps``) get one world pose: the median position, the yaw of the majority;
2. moving tracks face their direction of travel: a heading against the motion is turned round, one
   that slips more than ``max_slip_deg`` from it is set to it, and the yaw rate is limited to what a
   car can turn at its speed;
3. a moving track outside the speed or acceleration bounds is repaired: re-solved by a robust
   least-squares trajectory (soft-L1 on the positions, so a single depth spike is absorbed, each
   state held with its range's depth noise, ``depth_sigma_frac``) with an acceleration prior made
   stiffer step by step, the repair kept only where it stays near the observations (further along
   the line of sight for a far car, ``smooth_max_shift_frac``, than across it,
   ``smooth_max_shift_m``); one that is still outside is split at its worst step, a part shorter
   than ``min_track_states`` dropped;
4. overlapping ground footprints (separating-axis test, :func:`core.geometry.footprint_penetration`)
   are pushed apart: both vehicles, each its share, where both were detected there, else the one
   coasting or less confident (faded in and out); where a vehicle's part is more than
   ``max_push_m``, the less confident vehicle loses its overlapping states;
5. what a push broke is smoothed again, a last overlap pass drops the states that still overlap, and
   a last kinematic pass splits or drops whatever remains outside, so every exported track is within
   the bounds and overlaps no other.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve
from scipy.spatial.transform import Rotation

from core.geometry import footprint_corners, footprint_penetration, footprint_push_along
from core.types import Track
from tracking.config import PlausibilityConfig


@dataclass(frozen=True)
class KinematicFigures:
    """Per-track kinematics from its world trajectory (finite differences of consecutive states)."""

    max_speed_mps: float
    """Largest speed between two consecutive states, m/s."""
    max_accel_mps2: float
    """Largest acceleration magnitude (from consecutive velocities), m/s^2."""
    max_yaw_rate_radps: float
    """Largest |yaw rate| between consecutive states, rad/s."""
    max_yaw_rate_excess: float
    """Largest ratio of |yaw rate| to the bound at that speed (at most 1 within the bounds)."""
    max_slip_deg: float
    """Largest angle between heading and direction of travel where the speed is at least
    ``slip_min_speed_mps``, degrees (0 where never that fast)."""
    median_speed_mps: float
    """Median speed over the steps, m/s (the wrong-rate check's typical speed)."""
    worst_step: int
    """Index k of the state after the step (k-1 -> k) that breaks the speed or acceleration bound the
    most; -1 where none does."""

    def within(self, cfg: PlausibilityConfig) -> bool:
        """True where every figure is inside the bounds of ``cfg``."""
        return (self.max_speed_mps <= cfg.max_speed_mps * (1 + 1e-9)
                and self.max_accel_mps2 <= cfg.max_accel_mps2 * (1 + 1e-9)
                and self.max_yaw_rate_excess <= 1.0 + 1e-6 and self.max_slip_deg <= cfg.max_slip_deg + 1e-6)

    def as_dict(self) -> dict:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in dataclasses.asdict(self).items()}


@dataclass(frozen=True)
class PlausibilityReport:
    """What :func:`make_plausible` found and changed (``report.json``'s ``quality.plausibility``)."""

    tracks_in: int
    """Tracks given."""
    tracks_out: int
    """Tracks returned."""
    within_bounds_before: float | None
    """Share of the given tracks inside every bound (None without tracks)."""
    within_bounds_after: float | None
    """Share of the returned tracks inside every bound (1 when enabled)."""
    smoothed: int
    """Tracks brought within the bounds by the robust smoother."""
    split: int
    """Splits made at an offending step."""
    dropped: int
    """Tracks, or parts of a split, dropped: outside the bounds and shorter than ``min_track_states``."""
    static_tracks: int
    """Tracks given one world pose."""
    static_detected: int
    """Of those, tracks the refit had left 'moving' that stood still (``static_max_speed_mps``)."""
    static_spread_median_m: float | None
    """Median over the static tracks of their world spread before they got one pose (RMS ground
    distance of the observed positions from their median), metres; None without static tracks."""
    headings_turned: int
    """States of moving tracks whose heading was turned round (a 180-degree flip against the motion)."""
    headings_to_motion: int
    """States whose heading slipped more than ``max_slip_deg`` and was set to the direction of travel."""
    overlaps_pushed: int
    """Overlapping vehicle pairs pushed apart."""
    overlap_states_dropped: int
    """States dropped from the less confident vehicle of a deep overlap."""
    overlaps_left: int
    """Overlapping (vehicle, vehicle, frame) triples left in the output (0 when enabled)."""
    fps: float | None
    """Frame rate the times were made with, frames per second (None: not checked)."""
    suggested_fps: float | None
    """A candidate rate at which the speeds are plausible, where they are not at ``fps``; else None."""
    warnings: tuple[str, ...] = ()
    """One line each, also logged."""

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["warnings"] = list(self.warnings)
        return d


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------


def track_yaws(track: Track) -> np.ndarray:
    """(K,) yaw about world Z of each state (direction of the vehicle's x axis), radians."""
    x = Rotation.from_quat(np.asarray(track.quaternions_xyzw)).apply([1.0, 0.0, 0.0])
    return np.arctan2(x[:, 1], x[:, 0])


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def step_kinematics(t: np.ndarray, xy: np.ndarray, yaw: np.ndarray):
    """Per-step figures of a trajectory: (dt (K-1,), velocity (K-1, 2) m/s, speed (K-1,), accel (K-2,)
    m/s^2 magnitude at the inner states, yaw rate (K-1,) rad/s, heading-to-travel angle (K-1,) rad)."""
    dt = np.maximum(np.diff(t), 1e-6)
    vel = np.diff(xy, axis=0) / dt[:, None]
    speed = np.linalg.norm(vel, axis=1)
    mid = 0.5 * (dt[1:] + dt[:-1])
    accel = np.linalg.norm(np.diff(vel, axis=0), axis=1) / mid if len(vel) > 1 else np.zeros(0)
    dyaw = _wrap(np.diff(yaw))
    yaw_mid = yaw[:-1] + 0.5 * dyaw
    slip = np.abs(_wrap(np.arctan2(vel[:, 1], vel[:, 0]) - yaw_mid))
    return dt, vel, speed, accel, dyaw / dt, slip


def kinematic_figures(track: Track, cfg: PlausibilityConfig) -> KinematicFigures:
    """The :class:`KinematicFigures` of one track against the bounds of ``cfg``."""
    if len(track.frame_indices) < 2:
        return KinematicFigures(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1)
    xy = np.asarray(track.translations)[:, :2]
    _, _, speed, accel, yaw_rate, slip = step_kinematics(np.asarray(track.times_s), xy, track_yaws(track))
    excess = np.abs(yaw_rate) / cfg.max_yaw_rate(speed)
    fast = speed >= cfg.slip_min_speed_mps
    # Badness of the step k-1 -> k: speed over its bound, or the acceleration at either end over its.
    bad = speed / cfg.max_speed_mps
    if len(accel):
        a = accel / cfg.max_accel_mps2
        bad = np.maximum(bad, np.maximum(np.r_[a, 0.0], np.r_[0.0, a]))
    # An acceleration belongs to both of its steps: the tie goes to the step whose speed is further
    # from the track's median (the jump, not its neighbour).
    tie = 1e-3 * np.abs(speed - np.median(speed)) / cfg.max_speed_mps
    worst = int(np.argmax(bad + tie)) + 1 if bad.max() > 1.0 + 1e-9 else -1
    return KinematicFigures(
        max_speed_mps=float(speed.max()), max_accel_mps2=float(accel.max()) if len(accel) else 0.0,
        max_yaw_rate_radps=float(np.abs(yaw_rate).max()), max_yaw_rate_excess=float(excess.max()),
        max_slip_deg=float(np.degrees(slip[fast].max())) if fast.any() else 0.0,
        median_speed_mps=float(np.median(speed)), worst_step=worst)


def net_speed(track: Track) -> float:
    """Robust speed of a whole track, m/s: ground distance between the medians of its first and last
    thirds over the time between their median times (per-frame depth noise mostly cancels)."""
    k = len(track.frame_indices)
    if k < 3:
        return 0.0
    n = max(1, k // 3)
    xy, t = np.asarray(track.translations)[:, :2], np.asarray(track.times_s)
    span = float(np.median(t[-n:]) - np.median(t[:n]))
    if span <= 0:
        return 0.0
    return float(np.linalg.norm(np.median(xy[-n:], axis=0) - np.median(xy[:n], axis=0)) / span)


def world_spread(track: Track) -> float:
    """RMS ground distance (m) of a track's observed positions from their median: how far a vehicle
    that should stand still wanders."""
    xy = np.asarray(track.translations)[:, :2]
    obs = np.asarray(track.observed)
    xy = xy[obs] if obs.any() else xy
    return float(np.sqrt(np.mean(np.sum((xy - np.median(xy, axis=0)) ** 2, axis=1))))


# --------------------------------------------------------------------------------------------
# Repairs of one track
# --------------------------------------------------------------------------------------------


def with_yaws(track: Track, yaw: np.ndarray) -> Track:
    """``track`` with each state's yaw set to ``yaw`` (radians), keeping any roll and pitch."""
    dz = _wrap(np.asarray(yaw) - track_yaws(track))
    q = (Rotation.from_euler("z", dz[:, None]) * Rotation.from_quat(np.asarray(track.quaternions_xyzw))).as_quat()
    q[q[:, 3] < 0] *= -1.0
    return dataclasses.replace(track, quaternions_xyzw=q)


def make_static(track: Track) -> Track:
    """One world pose for the whole track: the median observed position and the yaw most states
    agree on (the per-frame 180-degree flips voted down)."""
    obs = np.asarray(track.observed)
    sel = obs if obs.any() else np.ones(len(obs), bool)
    pos = np.median(np.asarray(track.translations)[sel], axis=0)
    yaw = track_yaws(track)[sel]
    axis = np.angle(np.mean(np.exp(2j * yaw))) / 2.0  # the body axis, sign-free
    forward = np.cos(_wrap(yaw - axis)) >= 0
    yaw0 = axis if forward.sum() >= (~forward).sum() else _wrap(axis + np.pi)
    k = len(track.frame_indices)
    out = dataclasses.replace(track, translations=np.repeat(pos[None], k, axis=0), motion="static")
    return with_yaws(out, np.full(k, yaw0))


def _smoothing_matrix(t: np.ndarray, weights: np.ndarray, cfg: PlausibilityConfig, accel_sigma: float) -> sp.csr_matrix:
    """Sparse (K + K-2, K) design of the 1D smoother: weighted identity rows (positions / sigma) over
    second-difference rows (acceleration / sigma_a) for uneven time steps."""
    k = len(t)
    dt = np.maximum(np.diff(t), 1e-6)
    rows, cols, vals = [], [], []
    for i in range(1, k - 1):
        d1, d2 = dt[i - 1], dt[i]
        c = 2.0 / (d1 + d2) / accel_sigma
        rows += [i - 1] * 3
        cols += [i - 1, i, i + 1]
        vals += [c / d1, -c * (1 / d1 + 1 / d2), c / d2]
    acc = sp.csr_matrix((vals, (rows, cols)), shape=(max(k - 2, 0), k))
    return sp.vstack([sp.diags(weights / cfg.smooth_pos_sigma_m), acc]).tocsr()


def smooth_positions(track: Track, cfg: PlausibilityConfig, accel_sigma: float | None = None,
                     ranges: np.ndarray | None = None) -> np.ndarray:
    """(K, 3) robustly smoothed positions: least squares with a soft-L1 loss on the position
    residuals (an outlier costs linearly, so one frame's depth spike is absorbed) and a quadratic-
    then-linear acceleration prior of scale ``accel_sigma`` (m/s^2; default the config's first), each
    coordinate solved with its sparse Jacobian. With ``ranges`` ((K,) ground distances to the camera,
    m) a state's position noise is its monocular depth error, ``depth_sigma_frac`` of its range where
    more than ``smooth_pos_sigma_m``: a far state is held less tightly than a near one."""
    t = np.asarray(track.times_s, np.float64)
    z = np.asarray(track.translations, np.float64)
    if len(t) < 3:
        return z.copy()
    w = np.where(np.asarray(track.observed), 1.0, cfg.predicted_weight)
    if ranges is not None:
        w = w * cfg.smooth_pos_sigma_m / np.maximum(cfg.smooth_pos_sigma_m, cfg.depth_sigma_frac * np.asarray(ranges))
    A = _smoothing_matrix(t, w, cfg, cfg.smooth_accel_sigmas_mps2[0] if accel_sigma is None else accel_sigma)
    out = np.empty_like(z)
    for d in range(3):
        out[:, d] = soft_l1_solve(A, np.r_[w * z[:, d] / cfg.smooth_pos_sigma_m, np.zeros(len(t) - 2)], z[:, d])
    return out


def soft_l1_solve(A: sp.csr_matrix, b: np.ndarray, x0: np.ndarray, iterations: int = 30, tol: float = 1e-9) -> np.ndarray:
    """argmin_x sum rho((A x - b)_i^2), rho(s) = 2 (sqrt(1 + s) - 1) (scipy's 'soft_l1'), by iteratively
    reweighted least squares: each step a sparse direct solve with the weights rho'(r^2) =
    1 / sqrt(1 + r^2). A direct solve stays fast where short time steps make A ill-conditioned (an
    iterative trust-region solver stalls there)."""
    x = np.asarray(x0, np.float64).copy()
    At = A.T.tocsr()
    for _ in range(iterations):
        r = A @ x - b
        W = sp.diags(1.0 / np.sqrt(1.0 + r * r))
        x_new = spsolve((At @ W @ A).tocsc(), At @ (W @ b))
        if not np.all(np.isfinite(x_new)):
            break
        done = np.max(np.abs(x_new - x)) <= tol * (1.0 + np.max(np.abs(x)))
        x = x_new
        if done:
            break
    return x


def stays_near(track: Track, positions: np.ndarray, cfg: PlausibilityConfig, camera=None) -> bool:
    """True where ``positions`` ((K, 3), a repair of ``track``) move at most a
    ``smooth_max_moved_share`` of its observed states (and at least one) further than their
    tolerance from where they were observed: ``smooth_max_shift_m``, and along the camera's line of
    sight (``camera`` as in :func:`camera_ranges`) ``smooth_max_shift_frac`` of the state's range
    where more (monocular depth error grows with the range; the image fixes the bearing)."""
    obs = np.asarray(track.observed)
    moved = np.asarray(positions)[:, :2] - np.asarray(track.translations)[:, :2]
    cam = camera_positions(track, camera)
    if cam is None:
        along, across = np.linalg.norm(moved, axis=1), np.zeros(len(moved))
        tol = np.full(len(moved), cfg.smooth_max_shift_m)
    else:
        ray = np.asarray(track.translations)[:, :2] - cam
        rng = np.linalg.norm(ray, axis=1)
        ray = ray / np.maximum(rng, 1e-6)[:, None]
        along = np.abs(np.sum(moved * ray, axis=1))
        across = np.abs(moved[:, 0] * ray[:, 1] - moved[:, 1] * ray[:, 0])
        tol = np.maximum(cfg.smooth_max_shift_m, cfg.smooth_max_shift_frac * rng)
    far = (along > tol) | (across > cfg.smooth_max_shift_m)
    allowed = max(1, int(cfg.smooth_max_moved_share * int(obs.sum())))
    return int(np.sum(far[obs])) <= allowed


def camera_positions(track: Track, camera: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray | None:
    """(K, 2) ground position of the camera at each state's time, the camera given as (times (N,),
    ground positions (N, 2)) and interpolated; None without one."""
    if camera is None or len(camera[0]) == 0:
        return None
    ct, cxy = np.asarray(camera[0], np.float64), np.asarray(camera[1], np.float64)
    t = np.asarray(track.times_s, np.float64)
    return np.stack([np.interp(t, ct, cxy[:, 0]), np.interp(t, ct, cxy[:, 1])], axis=1)


def camera_ranges(track: Track, camera: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray | None:
    """(K,) ground distance (m) of each state from the camera at its time (:func:`camera_positions`);
    None without a camera."""
    c = camera_positions(track, camera)
    return None if c is None else np.linalg.norm(np.asarray(track.translations)[:, :2] - c, axis=1)


def face_travel(track: Track, cfg: PlausibilityConfig) -> tuple[Track, int, int]:
    """A moving track turned to face its direction of travel, its yaw rate limited to the speed's
    bound: (track, states turned round, states set to the direction of travel)."""
    k = len(track.frame_indices)
    yaw = track_yaws(track)
    if k < 2:
        return track, 0, 0
    t, xy = np.asarray(track.times_s), np.asarray(track.translations)[:, :2]
    dt = np.maximum(np.diff(t), 1e-6)
    vel = np.diff(xy, axis=0) / dt[:, None]
    # Velocity at each state: the mean of the steps either side.
    v_state = np.vstack([vel[:1], 0.5 * (vel[1:] + vel[:-1]), vel[-1:]]) if k > 2 else np.repeat(vel, 2, 0)
    speed = np.linalg.norm(v_state, axis=1)
    travel = np.arctan2(v_state[:, 1], v_state[:, 0])
    fast = speed >= cfg.slip_min_speed_mps
    turned = fast & (np.abs(_wrap(yaw - travel)) > np.pi / 2)
    yaw = np.where(turned, _wrap(yaw + np.pi), yaw)
    slipping = fast & (np.abs(_wrap(yaw - travel)) > np.radians(cfg.max_slip_deg))
    yaw = np.where(slipping, travel, yaw)
    if fast.any() and not fast.all():
        # A slow state keeps the orientation (not the sign) it has; the sign follows the nearest fast one.
        idx = np.flatnonzero(fast)
        near = idx[np.argmin(np.abs(np.arange(k)[:, None] - idx[None, :]), axis=1)]
        slow_turn = ~fast & (np.abs(_wrap(yaw - yaw[near])) > np.pi / 2)
        yaw = np.where(slow_turn, _wrap(yaw + np.pi), yaw)
        turned |= slow_turn
    yaw = limit_yaw_rate(np.unwrap(yaw), t, np.linalg.norm(vel, axis=1), cfg)
    return with_yaws(track, yaw), int(turned.sum()), int(slipping.sum())


def limit_yaw_rate(yaw: np.ndarray, t: np.ndarray, step_speed: np.ndarray, cfg: PlausibilityConfig) -> np.ndarray:
    """(K,) unwrapped yaw whose every step obeys the speed's yaw-rate bound: the mean of a forward and
    a backward rate-limited pass (each obeys the bound, so their mean does; together they do not lag)."""
    cap = cfg.max_yaw_rate(step_speed) * np.maximum(np.diff(t), 1e-6)
    fwd, bwd = yaw.copy(), yaw.copy()
    for i in range(1, len(yaw)):
        fwd[i] = fwd[i - 1] + np.clip(yaw[i] - fwd[i - 1], -cap[i - 1], cap[i - 1])
    for i in range(len(yaw) - 2, -1, -1):
        bwd[i] = bwd[i + 1] + np.clip(yaw[i] - bwd[i + 1], -cap[i], cap[i])
    return 0.5 * (fwd + bwd)


def take_states(track: Track, keep: np.ndarray) -> Track:
    """The track with only the states where ``keep`` (bool (K,)) holds."""
    keep = np.asarray(keep, bool)
    return dataclasses.replace(
        track, frame_indices=np.asarray(track.frame_indices)[keep], times_s=np.asarray(track.times_s)[keep],
        translations=np.asarray(track.translations)[keep], quaternions_xyzw=np.asarray(track.quaternions_xyzw)[keep],
        observed=np.asarray(track.observed)[keep])


@dataclass
class _Counts:
    smoothed: int = 0
    split: int = 0
    dropped: int = 0


def _long_enough(track: Track, cfg: PlausibilityConfig) -> bool:
    return len(track.frame_indices) >= cfg.min_track_states and bool(np.any(track.observed))


def smoothed_within(track: Track, cfg: PlausibilityConfig, camera=None) -> Track | None:
    """``track`` smoothed into the bounds with the weakest acceleration prior of
    ``smooth_accel_sigmas_mps2`` that does it while staying near the observations (:func:`stays_near`,
    ``camera`` as in :func:`camera_ranges`: each state held as tightly as its range allows); None
    where none does."""
    ranges = camera_ranges(track, camera)
    for sigma in cfg.smooth_accel_sigmas_mps2:
        smoothed = smooth_positions(track, cfg, sigma, ranges)
        if not stays_near(track, smoothed, cfg, camera):
            return None  # a stronger prior only moves the states further
        fixed, _, _ = face_travel(dataclasses.replace(track, translations=smoothed), cfg)
        if kinematic_figures(fixed, cfg).within(cfg):
            return fixed
    return None


def bounded_pieces(track: Track, cfg: PlausibilityConfig, counts: _Counts, smooth: bool = True,
                   camera=None) -> list[Track]:
    """``track`` as a list of tracks inside the bounds: itself, smoothed (``smooth``,
    :func:`smoothed_within`), or split at its worst step into parts that are each made plausible the
    same way; a part too short is dropped (the other kept). Split parts keep the track id (renumbered
    by the caller)."""
    figs = kinematic_figures(track, cfg)
    if figs.within(cfg):
        return [track]
    if smooth and track.motion == "moving" and len(track.frame_indices) >= 3:
        fixed = smoothed_within(track, cfg, camera)
        if fixed is not None:
            counts.smoothed += 1
            return [fixed]
        # The smoother spread the break over its neighbours: split where the data break, and let each
        # part be smoothed on its own.
    s = figs.worst_step
    if s < 0:  # heading figures only: re-aim the heading (it obeys the bounds by construction)
        fixed = face_travel(track, cfg)[0] if track.motion == "moving" else make_static(track)
        if kinematic_figures(fixed, cfg).within(cfg):
            return [fixed]
        counts.dropped += 1
        return []
    parts = [take_states(track, np.arange(len(track.frame_indices)) < s),
             take_states(track, np.arange(len(track.frame_indices)) >= s)]
    # A part too short to be a track is dropped alone: a jump near either end costs the few states
    # beyond it, not the whole track.
    kept = [p for p in parts if _long_enough(p, cfg)]
    counts.dropped += 1 if not kept else len(parts) - len(kept)  # a track, or one part of it
    counts.split += len(kept) == 2
    return [q for p in kept for q in bounded_pieces(p, cfg, counts, smooth, camera)]


# --------------------------------------------------------------------------------------------
# Overlap of vehicles
# --------------------------------------------------------------------------------------------


def _pose_table(track: Track) -> dict[int, int]:
    return {int(f): k for k, f in enumerate(track.frame_indices)}


def pair_overlaps(a: Track, b: Track, tolerance_m: float) -> list[tuple[int, int, float, np.ndarray]]:
    """Frames where the 3D boxes of ``a`` and ``b`` overlap: (state index in a, in b, depth m, unit
    ground axis from a to b) for each, footprints by :func:`core.geometry.footprint_penetration` and
    heights from each box's bottom."""
    ta, tb = _pose_table(a), _pose_table(b)
    common = sorted(set(ta) & set(tb))
    if not common:
        return []
    ya, yb = track_yaws(a), track_yaws(b)
    la, wa, ha = (float(v) for v in a.dimensions_lwh)
    lb, wb, hb = (float(v) for v in b.dimensions_lwh)
    out = []
    for f in common:
        i, j = ta[f], tb[f]
        pa, pb = np.asarray(a.translations[i]), np.asarray(b.translations[j])
        if np.hypot(*(pa[:2] - pb[:2])) > 0.5 * (np.hypot(la, wa) + np.hypot(lb, wb)):
            continue
        if pa[2] + ha <= pb[2] or pb[2] + hb <= pa[2]:
            continue
        depth, axis = footprint_penetration(footprint_corners(pa[:2], ya[i], la, wa),
                                            footprint_corners(pb[:2], yb[j], lb, wb))
        if depth > tolerance_m:
            out.append((i, j, depth, axis))
    return out


def push_track(track: Track, pushes: dict[int, np.ndarray], ramp_s: float, accel_budget_mps2: float = 3.0) -> Track:
    """``track`` moved along the ground by ``pushes`` (state index -> (2,) metres): a static track by
    its largest push as a whole, a moving one faded in and out either side of each pushed state by a
    raised cosine (where fades overlap, their weighted mean). The fade lasts ``ramp_s``, or
    longer where a push of A metres needs it: a raised cosine over T seconds peaks at pi^2 A / (2 T^2)
    of acceleration, kept under ``accel_budget_mps2``, so a push adds no jump of its own."""
    xyz = np.asarray(track.translations, np.float64).copy()
    vecs = list(pushes.values())
    if track.motion == "static":
        xyz[:, :2] += max(vecs, key=lambda v: float(np.linalg.norm(v)))
        return dataclasses.replace(track, translations=xyz)
    t = np.asarray(track.times_s)
    disp, weight = np.zeros((len(t), 2)), np.zeros(len(t))
    for k, v in pushes.items():
        span = max(ramp_s, float(np.sqrt(np.pi ** 2 * np.linalg.norm(v) / (2.0 * accel_budget_mps2))), 1e-6)
        w = np.where(np.abs(t - t[k]) < span, 0.5 * (1.0 + np.cos(np.pi * np.abs(t - t[k]) / span)), 0.0)
        disp += w[:, None] * v[None, :]
        weight += w
    # Where faded pushes meet, their weighted mean: continuous even where the separating axis turns
    # from one frame to the next (the largest of them would jump between directions).
    xyz[:, :2] += disp / np.maximum(weight, 1.0)[:, None]
    return dataclasses.replace(track, translations=xyz)


def _ranked_pairs(tracks: list[Track]):
    """Index pairs (weak, strong) of tracks whose boxes could meet, the less confident first."""
    for i in range(len(tracks)):
        for j in range(i + 1, len(tracks)):
            a, b = tracks[i], tracks[j]
            if a.frame_indices[-1] < b.frame_indices[0] or b.frame_indices[-1] < a.frame_indices[0]:
                continue
            yield (i, j) if (a.confidence, -a.track_id) < (b.confidence, -b.track_id) else (j, i)


def push_vector(strong: Track, weak: Track, i: int, j: int, depth: float, axis: np.ndarray, camera=None,
                margin_m: float = 0.05) -> np.ndarray:
    """(2,) ground push (metres) that moves state ``j`` of ``weak`` off state ``i`` of ``strong``: along
    the camera's line of sight to the weak vehicle, nearer or further whichever is shorter, where the
    camera is known and that push is at most twice the smallest one (a monocular position is
    uncertain mostly in depth, and a push along the ray keeps the vehicle where the image has it);
    else along the separating axis ``axis`` by ``depth``. ``margin_m`` is added."""
    if camera is not None and len(camera[0]):
        ct, cxy = np.asarray(camera[0], np.float64), np.asarray(camera[1], np.float64)
        t = float(weak.times_s[j])
        cam = np.array([np.interp(t, ct, cxy[:, 0]), np.interp(t, ct, cxy[:, 1])])
        ray = np.asarray(weak.translations[j][:2], np.float64) - cam
        if np.linalg.norm(ray) > 1e-6:
            ray /= np.linalg.norm(ray)
            fa = footprint_corners(strong.translations[i][:2], track_yaws(strong)[i], *strong.dimensions_lwh[:2])
            fb = footprint_corners(weak.translations[j][:2], track_yaws(weak)[j], *weak.dimensions_lwh[:2])
            far, near = footprint_push_along(fa, fb, ray), footprint_push_along(fa, fb, -ray)
            t_ray, sign = (far, 1.0) if far <= near else (near, -1.0)
            if t_ray <= 2.0 * depth + 1e-9:
                return sign * (t_ray + margin_m) * ray
    return (depth + margin_m) * np.asarray(axis, np.float64)


def _observed_share(track: Track, states: list[int]) -> float:
    return float(np.mean(np.asarray(track.observed)[states]))


def _push_shares(tracks: list[Track], weak: int, strong: int, hits, cfg: PlausibilityConfig, camera) -> tuple[float, float]:
    """(share of the separating push the weak vehicle takes, the strong one's): all of it where the
    strong one is parked or only predicted in the overlapping frames, else split by range where both
    were detected there: two detections are two vehicles, each placed by monocular depth whose error
    grows with the range, so the further one moves more (the two together move as far as one alone)."""
    a, b = tracks[strong], tracks[weak]
    if (a.motion == "static" or _observed_share(a, [h[0] for h in hits]) < cfg.shared_push_min_observed
            or _observed_share(b, [h[1] for h in hits]) < cfg.shared_push_min_observed):
        return 1.0, 0.0
    ra, rb = camera_ranges(a, camera), camera_ranges(b, camera)
    if ra is None or rb is None:
        return 0.5, 0.5
    fa, fb = float(np.mean(ra[[h[0] for h in hits]])), float(np.mean(rb[[h[1] for h in hits]]))
    s = fb / max(fa + fb, 1e-6)
    return s, 1.0 - s


def _push_limit(track: Track, states: list[int], cfg: PlausibilityConfig, camera) -> list[float]:
    ranges = camera_ranges(track, camera)
    return [cfg.max_push_m if ranges is None else max(cfg.max_push_m, cfg.max_push_frac * ranges[k]) for k in states]


def resolve_overlaps(tracks: list[Track], cfg: PlausibilityConfig, rounds: int = 3,
                     camera=None) -> tuple[list[Track], int, int]:
    """No two vehicles overlap: shallow overlaps push the vehicles apart (the less confident one, or
    the one with fewer detections in the overlapping frames, alone where the other is parked or only
    predicted there; both, each its share (:func:`_push_shares`), where both were detected; a few
    rounds, since one push can make another), deep or remaining ones drop the weaker vehicle's
    overlapping states. Shallow: each vehicle's part at most ``max_push_m``, or ``max_push_frac`` of
    its ground distance to the camera where more (``camera`` as in :func:`camera_ranges`: monocular
    depth errors grow with range). Returns (tracks, pairs pushed, states dropped); tracks left too
    short are removed."""
    tracks = list(tracks)
    pushed = dropped = 0
    for r in range(rounds + 1):
        changed = False
        for weak, strong in list(_ranked_pairs(tracks)):
            hits = pair_overlaps(tracks[strong], tracks[weak], cfg.overlap_tolerance_m)
            if not hits:
                continue
            if _observed_share(tracks[weak], [h[1] for h in hits]) > _observed_share(tracks[strong], [h[0] for h in hits]):
                # A detection outranks a prediction: the vehicle coasting through the overlap gives way.
                weak, strong = strong, weak
                hits = pair_overlaps(tracks[strong], tracks[weak], cfg.overlap_tolerance_m)
            changed = True
            pushes = {(i, j): push_vector(tracks[strong], tracks[weak], i, j, d, ax, camera) for i, j, d, ax in hits}
            sw, ss = _push_shares(tracks, weak, strong, hits, cfg, camera)
            fits = all(np.linalg.norm(sw * v) <= lim for v, lim in
                       zip(pushes.values(), _push_limit(tracks[weak], [h[1] for h in hits], cfg, camera)))
            fits &= all(np.linalg.norm(ss * v) <= lim for v, lim in
                        zip(pushes.values(), _push_limit(tracks[strong], [h[0] for h in hits], cfg, camera)))
            if r < rounds and fits:
                budget = 0.25 * cfg.max_accel_mps2
                tracks[weak] = push_track(tracks[weak], {j: sw * v for (_, j), v in pushes.items()}, cfg.push_ramp_s, budget)
                if ss > 0:
                    tracks[strong] = push_track(tracks[strong], {i: -ss * v for (i, _), v in pushes.items()},
                                                cfg.push_ramp_s, budget)
                pushed += 1
            else:
                keep = np.ones(len(tracks[weak].frame_indices), bool)
                keep[[j for _, j, _, _ in hits]] = False
                dropped += int((~keep).sum())
                tracks[weak] = take_states(tracks[weak], keep)
        tracks = [t for t in tracks if len(t.frame_indices) and np.any(t.observed)]
        if not changed:
            break
    return tracks, pushed, dropped


def count_overlaps(tracks: list[Track], cfg: PlausibilityConfig) -> int:
    """(vehicle, vehicle, frame) triples whose boxes overlap by more than the tolerance."""
    return sum(len(pair_overlaps(tracks[i], tracks[j], cfg.overlap_tolerance_m))
               for i, j in _ranked_pairs(tracks))


# --------------------------------------------------------------------------------------------
# Frame rate
# --------------------------------------------------------------------------------------------


def typical_speeds(tracks, camera_xy: np.ndarray | None = None, camera_t: np.ndarray | None = None) -> np.ndarray:
    """Each moving track's median step speed and, with the camera's ground positions (N, 2) and
    times (N,), the camera's (m/s): speeds a wrong frame rate scales all alike."""
    out = []
    for t in tracks:
        if t.motion == "moving" and len(t.frame_indices) >= 3:
            xy = np.asarray(t.translations)[:, :2]
            out.append(float(np.median(np.linalg.norm(np.diff(xy, axis=0), axis=1)
                                        / np.maximum(np.diff(np.asarray(t.times_s)), 1e-6))))
    if camera_xy is not None and camera_t is not None and len(camera_t) >= 3:
        cam = np.linalg.norm(np.diff(np.asarray(camera_xy), axis=0), axis=1) / np.maximum(np.diff(camera_t), 1e-6)
        out.append(float(np.median(cam)))
    return np.asarray(out, np.float64)


def suggest_frame_rate(speeds: np.ndarray, fps: float, cfg: PlausibilityConfig) -> float | None:
    """A lower frame rate at which the typical ``speeds`` (m/s, measured at ``fps``) become plausible
    (their ``rate_check_quantile`` at most ``max_speed_mps``), where they are not at ``fps``: the
    largest such candidate of ``rate_candidates`` (speeds scale with the assumed rate). None where
    ``fps`` is plausible or no candidate is."""
    if len(speeds) == 0 or fps <= 0:
        return None
    q = float(np.quantile(speeds, cfg.rate_check_quantile))
    if q <= cfg.max_speed_mps:
        return None
    ok = [r for r in cfg.rate_candidates if r < fps and q * r / fps <= cfg.max_speed_mps]
    return max(ok) if ok else None


# --------------------------------------------------------------------------------------------
# The export check
# --------------------------------------------------------------------------------------------


def _static_pass(tracks, cfg: PlausibilityConfig):
    """(tracks, static count, detected count, spreads): static tracks collapsed to one pose."""
    out, n_static, n_detected, spreads = [], 0, 0, []
    for t in tracks:
        detected = (t.motion == "moving" and cfg.detect_static and len(t.frame_indices) >= cfg.min_track_states
                    and net_speed(t) < cfg.static_max_speed_mps)
        if t.motion == "static" or detected:
            spreads.append(world_spread(t))
            out.append(make_static(t))
            n_static += 1
            n_detected += int(detected)
        else:
            out.append(t)
    return out, n_static, n_detected, spreads


def _heading_pass(tracks, cfg: PlausibilityConfig):
    """(tracks, states turned round, states set to the direction of travel) of the moving tracks."""
    out, turned, to_motion = [], 0, 0
    for t in tracks:
        if t.motion == "moving":
            t, a, b = face_travel(t, cfg)
            turned, to_motion = turned + a, to_motion + b
        out.append(t)
    return out, turned, to_motion


def _renumber(pieces: list[list[Track]], first_new_id: int = 0) -> list[Track]:
    """Flat tracks; the first part of a split keeps its id, later parts get new ids past the largest
    and from ``first_new_id`` on (so that no id of a dropped track comes back)."""
    next_id = max(first_new_id, max((t.track_id for ps in pieces for t in ps), default=0) + 1)
    out = []
    for ps in pieces:
        for n, t in enumerate(ps):
            if n:
                t = dataclasses.replace(t, track_id=next_id)
                next_id += 1
            out.append(t)
    return out


def _share(tracks, cfg: PlausibilityConfig) -> float | None:
    return float(np.mean([kinematic_figures(t, cfg).within(cfg) for t in tracks])) if tracks else None


def _rate_warning(tracks, cfg: PlausibilityConfig, fps, camera_xy, camera_t) -> tuple[float | None, list[str]]:
    if fps is None:
        return None, []
    speeds = typical_speeds(tracks, camera_xy, camera_t)
    rate = suggest_frame_rate(speeds, fps, cfg)
    if rate is None:
        return None, []
    q = float(np.quantile(speeds, cfg.rate_check_quantile))
    return rate, [(f"at {fps:g} frames/s the typical speeds ({cfg.rate_check_quantile:.0%} quantile {q:.1f} "
                   f"m/s of {len(speeds)} tracks and the camera together) exceed {cfg.max_speed_mps:g} m/s but are "
                   f"plausible at {rate:g} frames/s: is the container's frame rate wrong? pass --fps")]


def make_plausible(tracks, config: PlausibilityConfig, fps: float | None = None,
                   camera_xy: np.ndarray | None = None, camera_t: np.ndarray | None = None
                   ) -> tuple[tuple[Track, ...], PlausibilityReport]:
    """The export check of the module docstring: (plausible tracks in id order, report).

    ``fps``, with the camera's ground positions ``camera_xy`` (N, 2, metres) and times ``camera_t``
    (N,, seconds), enables the wrong-frame-rate warning. Disabled (``config.enabled`` False), the
    tracks come back unchanged and only the figures are measured. Deterministic.
    """
    tracks = list(tracks)
    cfg = config
    before = _share(tracks, cfg)
    rate, warnings = _rate_warning(tracks, cfg, fps, camera_xy, camera_t)
    if not cfg.enabled:
        return tuple(tracks), PlausibilityReport(
            len(tracks), len(tracks), before, before, 0, 0, 0, 0, 0, None, 0, 0, 0, 0,
            count_overlaps(tracks, cfg), fps, rate, tuple(warnings))
    out, n_static, n_detected, spreads = _static_pass(tracks, cfg)
    out, turned, to_motion = _heading_pass(out, cfg)
    counts = _Counts()
    first_new_id = max((t.track_id for t in tracks), default=0) + 1
    camera = None if camera_xy is None or camera_t is None else (camera_t, camera_xy)
    out = _renumber([bounded_pieces(t, cfg, counts, camera=camera) for t in out], first_new_id)
    out, pushed, dropped_states = resolve_overlaps(out, cfg, camera=camera)
    # What a push broke is smoothed again; the smoother may move it back into another, so a last
    # overlap pass only drops states, and what that breaks is split or dropped without smoothing.
    first_new_id = max([first_new_id - 1, *(t.track_id for t in out)]) + 1
    out = _renumber([bounded_pieces(t, cfg, counts, camera=camera) for t in out], first_new_id)
    out, _, more_dropped = resolve_overlaps(out, cfg, rounds=0)
    dropped_states += more_dropped
    first_new_id = max([first_new_id - 1, *(t.track_id for t in out)]) + 1
    out = _renumber([bounded_pieces(t, cfg, counts, smooth=False) for t in out], first_new_id)
    out = sorted(out, key=lambda t: t.track_id)
    if counts.split or counts.dropped:
        warnings.insert(0, f"{counts.split} tracks split and {counts.dropped} dropped: outside the motion bounds "
                           f"({cfg.max_speed_mps:g} m/s, {cfg.max_accel_mps2:g} m/s^2) even after smoothing")
    report = PlausibilityReport(
        tracks_in=len(tracks), tracks_out=len(out), within_bounds_before=before, within_bounds_after=_share(out, cfg),
        smoothed=counts.smoothed, split=counts.split, dropped=counts.dropped, static_tracks=n_static,
        static_detected=n_detected, static_spread_median_m=float(np.median(spreads)) if spreads else None,
        headings_turned=turned, headings_to_motion=to_motion, overlaps_pushed=pushed,
        overlap_states_dropped=dropped_states, overlaps_left=count_overlaps(out, cfg), fps=fps,
        suggested_fps=rate, warnings=tuple(warnings))
    return tuple(out), report


def format_plausibility(r: dict) -> str:
    """One line of a :class:`PlausibilityReport`'s dict for the end of a capture run."""
    def f(v, spec=".2f"):
        return "n/a" if v is None else format(v, spec)

    return (f"tracks within the motion bounds {f(r['within_bounds_before'])} as tracked, "
            f"{f(r['within_bounds_after'])} exported ({r['tracks_in']} -> {r['tracks_out']} tracks: "
            f"{r['smoothed']} smoothed, {r['split']} split, {r['dropped']} dropped); {r['static_tracks']} static "
            f"(median world spread {f(r['static_spread_median_m'])} m before one pose); headings turned round "
            f"{r['headings_turned']}, set to the motion {r['headings_to_motion']}; overlaps pushed apart "
            f"{r['overlaps_pushed']}, states dropped {r['overlap_states_dropped']}, left {r['overlaps_left']}")
