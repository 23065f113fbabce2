"""Scene editing: remove, keep, move, retime, swap, insert and mirror vehicles of a captured scene.

Every operation is a pure function ``TrafficScene -> TrafficScene`` (the input is never changed);
:class:`EditableScene` chains them and checks each edit for new collisions::

    from scenes.edit import EditableScene
    ed = EditableScene(scene).remove(3).move(5, lateral_m=3.5).retime(2, speed_scale=0.5)
    ed.export("edited.usd")

Conventions
-----------
* Targets: a track id, a list of ids, or a :class:`Selection` (vehicle type, distance to the camera,
  time range). ``insert`` and ``mirror`` take none.
* Road frame: a vehicle's own direction of travel on the ground (the x axis of its pose projected on
  the ground plane); *lateral* is to its left (+) or right (-), *longitudinal* forward (+). On a
  straight road that is the road's frame; on a curve the moved vehicle keeps a parallel path.
* Times are seconds on the scene's clock (``frame_index / fps``). Retimed, inserted and frozen
  tracks are resampled at the scene's frames (translation linear, rotation slerp).
* Overlap: two vehicles overlap at a frame when their 3D boxes (the bounds of their meshes, posed)
  intersect. An edit that creates an overlap that was not there before raises :class:`OverlapError`
  naming the tracks and frames, unless ``allow_overlap``.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.spatial.transform import Rotation, Slerp

from core.errors import InputError
from core.log import get_logger
from core.types import VEHICLE_TYPES, Track, TrafficScene, VehicleTexture

log = get_logger(__name__)

MIN_SPEED_FOR_YAW = 0.5
"""m/s: below this a lane change does not turn the vehicle (its heading would be noise)."""


class OverlapError(InputError):
    """An edit would make vehicles intersect."""


# ------------------------------------------------------------------------------------------------
# Targets
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Selection:
    """Tracks chosen by properties; every given criterion must hold."""

    type: str | None = None
    """Vehicle type (one of VEHICLE_TYPES)."""
    min_distance_m: float | None = None
    """The track's closest approach to the camera centre (on the ground, same frame) is at least this."""
    max_distance_m: float | None = None
    """The track comes at least this close to the camera centre, metres."""
    from_s: float | None = None
    """The track is present at some time >= from_s (seconds)."""
    to_s: float | None = None
    """The track is present at some time <= to_s (seconds)."""

    def __post_init__(self) -> None:
        if self.type is not None and self.type not in VEHICLE_TYPES:
            raise InputError(f"select: unknown vehicle type {self.type!r}; use one of {', '.join(VEHICLE_TYPES)}")


Target = int | Sequence[int] | Selection


def _times(scene: TrafficScene, frames: np.ndarray) -> np.ndarray:
    return np.asarray(frames, dtype=np.float64) / float(scene.fps)


def track_ids(scene: TrafficScene) -> list[int]:
    return [t.track_id for t in scene.tracks]


def _camera_xy(scene: TrafficScene, frames: np.ndarray) -> np.ndarray:
    idx = np.searchsorted(scene.frame_indices, frames)
    idx = np.clip(idx, 0, len(scene.frame_indices) - 1)
    return np.asarray(scene.T_world_from_cam)[idx, :2, 3]


def closest_approach_m(scene: TrafficScene, track: Track) -> float:
    """The track's smallest ground distance to the camera over its frames, metres (what
    ``Selection.min_distance_m`` / ``max_distance_m`` compare)."""
    return float(np.linalg.norm(track.translations[:, :2] - _camera_xy(scene, track.frame_indices), axis=1).min())


@dataclass(frozen=True)
class TrackSummary:
    """One line of ``permo scene info``: what an edit file needs to name a track."""

    track_id: int
    vehicle_type: str
    motion: str
    """Track.motion: 'static' or 'moving'."""
    from_s: float
    """First time with a state, seconds."""
    to_s: float
    """Last time with a state, seconds."""
    frames: int
    """Frames with a state."""
    observed: int
    """Frames with a detection."""
    closest_m: float
    """Closest ground distance to the camera, metres."""
    length_m: float
    """Vehicle length, metres."""


def track_summaries(scene: TrafficScene) -> list[TrackSummary]:
    """Every non-empty track of the scene, in scene order."""
    out = []
    for t in scene.tracks:
        if not len(t.frame_indices):
            continue
        times = _times(scene, t.frame_indices)
        out.append(TrackSummary(t.track_id, t.vehicle_type, t.motion, float(times[0]), float(times[-1]),
                                len(t.frame_indices), int(np.count_nonzero(t.observed)),
                                closest_approach_m(scene, t), float(t.dimensions_lwh[0])))
    return out


def select(scene: TrafficScene, target: Target) -> list[int]:
    """Track ids a target names, in scene order; InputError for ids not in the scene."""
    if isinstance(target, Selection):
        out = []
        for t in scene.tracks:
            if not len(t.frame_indices):
                continue
            if target.type is not None and t.vehicle_type != target.type:
                continue
            times = _times(scene, t.frame_indices)
            if target.from_s is not None and times[-1] < target.from_s:
                continue
            if target.to_s is not None and times[0] > target.to_s:
                continue
            if target.min_distance_m is not None or target.max_distance_m is not None:
                d = closest_approach_m(scene, t)
                if target.min_distance_m is not None and d < target.min_distance_m:
                    continue
                if target.max_distance_m is not None and d > target.max_distance_m:
                    continue
            out.append(t.track_id)
        return out
    ids = [int(target)] if isinstance(target, (int, np.integer)) else [int(i) for i in target]
    have = set(track_ids(scene))
    missing = [i for i in ids if i not in have]
    if missing:
        raise InputError(f"no track {', '.join(map(str, missing))} in the scene (tracks: "
                         f"{', '.join(map(str, sorted(have))) or 'none'})")
    return [t for t in track_ids(scene) if t in set(ids)]


def _track(scene: TrafficScene, track_id: int) -> Track:
    select(scene, track_id)
    return next(t for t in scene.tracks if t.track_id == track_id)


def _replace_tracks(scene: TrafficScene, new: dict[int, Track | None]) -> TrafficScene:
    tracks = []
    for t in scene.tracks:
        if t.track_id in new:
            if new[t.track_id] is not None:
                tracks.append(new[t.track_id])
        else:
            tracks.append(t)
    return replace(scene, tracks=tuple(tracks))


# ------------------------------------------------------------------------------------------------
# Resampling and the road frame
# ------------------------------------------------------------------------------------------------


def pose_at(track: Track, times_s: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """((M, 3) translations, (M, 4) xyzw quaternions) of a track at times inside its life (clamped
    to it): translation linear, rotation slerp between the neighbouring samples."""
    tt = _track_times(track, fps)
    q = np.clip(np.asarray(times_s, dtype=np.float64), tt[0], tt[-1])
    if len(tt) == 1:
        return np.repeat(track.translations[:1], len(q), 0), np.repeat(track.quaternions_xyzw[:1], len(q), 0)
    trans = np.stack([np.interp(q, tt, track.translations[:, k]) for k in range(3)], axis=1)
    rot = Slerp(tt, Rotation.from_quat(track.quaternions_xyzw))(q)
    return trans, rot.as_quat()


def _track_times(track: Track, fps: float) -> np.ndarray:
    # The exporters key every pose on its frame index (time code); the clock here must be the same.
    return np.asarray(track.frame_indices, dtype=np.float64) / float(fps)


def _retrack(track: Track, frames: np.ndarray, fps: float, trans: np.ndarray, quats: np.ndarray,
             observed: np.ndarray | None = None, **changes) -> Track:
    frames = np.asarray(frames, dtype=np.int64)
    obs = np.zeros(len(frames), dtype=bool) if observed is None else np.asarray(observed, dtype=bool)
    return replace(track, frame_indices=frames, times_s=frames / float(fps), translations=np.asarray(trans, np.float64),
                   quaternions_xyzw=_one_hemisphere(np.asarray(quats, np.float64)), observed=obs, **changes)


def _one_hemisphere(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q


def road_axes(quaternions_xyzw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((K, 3) forward, (K, 3) left) unit vectors on the ground of each pose (see the module doc)."""
    fwd = Rotation.from_quat(quaternions_xyzw).as_matrix()[:, :, 0].copy()
    fwd[:, 2] = 0.0
    n = np.linalg.norm(fwd, axis=1, keepdims=True)
    fwd = np.where(n > 1e-9, fwd / np.maximum(n, 1e-12), np.array([1.0, 0.0, 0.0]))
    left = np.stack([-fwd[:, 1], fwd[:, 0], np.zeros(len(fwd))], axis=1)
    return fwd, left


def smoothstep(x: np.ndarray) -> np.ndarray:
    """Quintic 0 -> 1 on [0, 1] with zero velocity and acceleration at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


# ------------------------------------------------------------------------------------------------
# Operations (pure)
# ------------------------------------------------------------------------------------------------


def remove(scene: TrafficScene, target: Target) -> TrafficScene:
    """The scene without the targeted tracks."""
    return _replace_tracks(scene, {i: None for i in select(scene, target)})


def keep_only(scene: TrafficScene, target: Target) -> TrafficScene:
    """The scene with only the targeted tracks."""
    keep = set(select(scene, target))
    return _replace_tracks(scene, {i: None for i in track_ids(scene) if i not in keep})


def offset_track(track: Track, fps: float, lateral_m: float = 0.0, longitudinal_m: float = 0.0,
                 from_s: float | None = None, to_s: float | None = None) -> Track:
    """A track shifted in its road frame; with ``from_s``/``to_s`` the shift ramps in smoothly
    between the two times (a lane change, the vehicle turning along its new path)."""
    if not len(track.frame_indices):
        return track
    t = _track_times(track, fps)
    if (from_s is None) != (to_s is None):
        raise InputError("move: give both from_s and to_s for a smooth change, or neither for a constant offset")
    if from_s is None:
        w = np.ones_like(t)
    else:
        if not to_s > from_s:
            raise InputError(f"move: to_s ({to_s}) must be after from_s ({from_s})")
        w = smoothstep((t - from_s) / (to_s - from_s))
    fwd, left = road_axes(track.quaternions_xyzw)
    trans = track.translations + (w * lateral_m)[:, None] * left + (w * longitudinal_m)[:, None] * fwd
    quats = track.quaternions_xyzw
    if from_s is not None and len(t) > 1 and lateral_m:
        # Heading follows the new path: a lateral velocity v_lat at forward speed v turns it by atan(v_lat / v).
        speed = np.einsum("ij,ij->i", np.gradient(track.translations, t, axis=0), fwd)
        v_lat = np.gradient(w * lateral_m, t)
        dyaw = np.where(np.abs(speed) >= MIN_SPEED_FOR_YAW, np.arctan2(v_lat, np.abs(speed)) * np.sign(speed), 0.0)
        quats = (Rotation.from_euler("z", dyaw[:, None]) * Rotation.from_quat(quats)).as_quat()
    return replace(track, translations=trans, quaternions_xyzw=_one_hemisphere(np.array(quats)))


def move(scene: TrafficScene, target: Target, lateral_m: float = 0.0, longitudinal_m: float = 0.0,
         from_s: float | None = None, to_s: float | None = None) -> TrafficScene:
    """Targeted tracks shifted in their road frame (:func:`offset_track`)."""
    new = {}
    for i in select(scene, target):
        new[i] = offset_track(_track(scene, i), scene.fps, lateral_m, longitudinal_m, from_s, to_s)
    return _replace_tracks(scene, new)


def retime_track(track: Track, scene: TrafficScene, speed_scale: float = 1.0, time_offset_s: float = 0.0,
                 freeze: bool | float | None = None, reverse: bool = False) -> Track:
    """A track on the same path with another timing, resampled at the scene's frames.

    ``reverse`` drives the path the other way (turned round to face its travel), ``speed_scale``
    plays it that many times faster from its first time, ``time_offset_s`` shifts it later (+);
    they compose in that order. ``freeze``: parked for the whole clip at its pose at that time
    (``True``: its first pose). Frames whose time falls outside the clip are dropped.
    """
    fps = scene.fps
    t = _track_times(track, fps)
    if not len(t):
        return track
    scene_frames = np.asarray(scene.frame_indices)
    if freeze is not None and freeze is not False:
        if speed_scale != 1.0 or time_offset_s or reverse:
            raise InputError("retime: freeze cannot be combined with speed_scale, time_offset_s or reverse")
        at = t[0] if freeze is True else float(freeze)
        if not t[0] - 1e-9 <= at <= t[-1] + 1e-9:
            raise InputError(f"retime: freeze time {at} s lies outside track {track.track_id} "
                             f"({t[0]:.3f}-{t[-1]:.3f} s)")
        tr, q = pose_at(track, np.array([at]), fps)
        n = len(scene_frames)
        return _retrack(track, scene_frames, fps, np.repeat(tr, n, 0), np.repeat(q, n, 0))
    if not speed_scale > 0:
        raise InputError(f"retime: speed_scale must be positive, got {speed_scale}")
    # new time = a * source time + b (affine in every option), so one resampling does all of them
    t0, t1 = t[0], t[-1]
    a, b = 1.0, 0.0
    if reverse:
        a, b = -1.0, t0 + t1
    a, b = a / speed_scale, t0 + (b - t0) / speed_scale
    b += time_offset_s
    lo, hi = sorted((a * t0 + b, a * t1 + b))
    st = _times(scene, scene_frames)
    keep = (st >= lo - 1e-9) & (st <= hi + 1e-9)
    if not keep.any():
        raise InputError(f"retime: track {track.track_id} would leave the clip entirely")
    frames = scene_frames[keep]
    src = (st[keep] - b) / a
    tr, q = pose_at(track, src, fps)
    if reverse:
        q = (Rotation.from_quat(q) * Rotation.from_euler("z", np.pi)).as_quat()
    nearest = np.clip(np.searchsorted(t, src), 0, len(t) - 1)
    return _retrack(track, frames, fps, tr, q, observed=np.asarray(track.observed)[nearest] & np.isclose(t[nearest], src))


def retime(scene: TrafficScene, target: Target, speed_scale: float = 1.0, time_offset_s: float = 0.0,
           freeze: bool | float | None = None, reverse: bool = False) -> TrafficScene:
    """Targeted tracks retimed (:func:`retime_track`)."""
    new = {i: retime_track(_track(scene, i), scene, speed_scale, time_offset_s, freeze, reverse)
           for i in select(scene, target)}
    return _replace_tracks(scene, new)


# ------------------------------------------------------------------------------------------------
# Assets: captured ones or model vehicles from the deformable model
# ------------------------------------------------------------------------------------------------

COLOURS: dict[str, tuple[int, int, int]] = {
    "white": (235, 235, 232), "black": (20, 20, 22), "grey": (120, 122, 126), "gray": (120, 122, 126),
    "silver": (185, 188, 192), "red": (150, 20, 24), "blue": (25, 45, 110), "lightblue": (40, 110, 160),
    "green": (60, 90, 60), "yellow": (230, 200, 40), "orange": (200, 90, 20), "brown": (80, 50, 35),
    "beige": (170, 150, 110), "maroon": (90, 20, 40),
}
"""Paint colours (sRGB) by name, the common car colours of the synthetic appearance model."""


def parse_colour(colour) -> tuple[int, int, int]:
    """A colour name of :data:`COLOURS`, ``#rrggbb`` or ``[r, g, b]`` (0-255) -> sRGB triple."""
    if isinstance(colour, str):
        c = colour.strip().lower()
        if c in COLOURS:
            return COLOURS[c]
        if c.startswith("#") and len(c) == 7:
            try:
                return tuple(int(c[i:i + 2], 16) for i in (1, 3, 5))
            except ValueError:
                pass
        raise InputError(f"unknown colour {colour!r}; use a name ({', '.join(sorted(COLOURS))}), #rrggbb or [r, g, b]")
    if (isinstance(colour, (list, tuple)) and len(colour) == 3
            and all(isinstance(v, (int, float)) and 0 <= v <= 255 for v in colour)):
        return tuple(round(v) for v in colour)
    raise InputError(f"bad colour {colour!r}; use a name, #rrggbb or [r, g, b] with values 0-255")


@dataclass(frozen=True)
class VehicleAsset:
    """What a track looks like, independent of where it drives."""

    vehicle_type: str
    shape_coeffs: np.ndarray
    dimensions_lwh: np.ndarray
    mesh: object
    texture: VehicleTexture | None


def asset_of(track: Track) -> VehicleAsset:
    return VehicleAsset(track.vehicle_type, track.shape_coeffs, track.dimensions_lwh, track.mesh, track.texture)


def model_asset(vehicle_type: str, colour="grey", model=None) -> VehicleAsset:
    """The deformable model's mean vehicle of a type, its prior atlas repainted in ``colour``."""
    from perceive.vehicle_model.model import load_default_model
    from synth.appearance import VehicleAppearance, recolour_atlas, srgb_to_linear

    if vehicle_type not in VEHICLE_TYPES:
        raise InputError(f"unknown vehicle type {vehicle_type!r}; use one of {', '.join(VEHICLE_TYPES)}")
    rgb = parse_colour(colour)
    model = load_default_model() if model is None else model
    coeffs = model.type_mean_coeffs(vehicle_type)
    verts = model.vertices(coeffs)
    mesh = dataclasses.replace(model.template.mesh, vertices=verts)
    paint = tuple(float(c) for c in srgb_to_linear(np.array(rgb)))
    app = VehicleAppearance(paint=paint, metallic=0.3, gloss=0.6, glass_tint=(0.03, 0.035, 0.04),
                            headlights_on=False, brake_lights_on=False, tyre_shade=0.04, rim=(0.4, 0.4, 0.4), dirt=0.0)
    atlas = recolour_atlas(np.asarray(model.template.prior_atlas), np.asarray(model.template.atlas_part), app)
    h, w = atlas.shape[:2]
    # every texel comes from the prior (source 4), none was observed
    tex = VehicleTexture(atlas=atlas, confidence=np.zeros((h, w), np.float32), source=np.full((h, w), 4, np.uint8))
    return VehicleAsset(vehicle_type, coeffs, model.dimensions(verts), mesh, tex)


def with_asset(track: Track, asset: VehicleAsset) -> Track:
    return replace(track, vehicle_type=asset.vehicle_type, shape_coeffs=asset.shape_coeffs,
                   dimensions_lwh=asset.dimensions_lwh, mesh=asset.mesh, texture=asset.texture)


def swap(scene: TrafficScene, target: Target, with_track: int | None = None, type: str | None = None,
         colour=None) -> TrafficScene:
    """Targeted tracks with another look: captured track ``with_track``'s asset, or a model vehicle
    of ``type`` in ``colour``; the poses stay."""
    if (with_track is None) == (type is None):
        raise InputError("swap: give either with_track or type (with an optional colour)")
    if with_track is not None and colour is not None:
        raise InputError("swap: colour goes with type, not with with_track")
    asset = asset_of(_track(scene, with_track)) if with_track is not None else model_asset(type, colour or "grey")
    return _replace_tracks(scene, {i: with_asset(_track(scene, i), asset) for i in select(scene, target)})


def next_track_id(scene: TrafficScene) -> int:
    return max(track_ids(scene), default=0) + 1


def track_from_waypoints(track_id: int, scene: TrafficScene, waypoints, asset: VehicleAsset) -> Track:
    """A track through ``[[t, x, y, yaw], ...]`` (seconds, world metres, radians) on the ground,
    interpolated at the scene's frames between the first and last time (monotone cubic: no overshoot)."""
    w = np.asarray(waypoints, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 4 or len(w) < 2 or not np.all(np.isfinite(w)):
        raise InputError("insert: waypoints must be at least two finite [t, x, y, yaw] rows")
    if np.any(np.diff(w[:, 0]) <= 0):
        raise InputError("insert: waypoint times must increase")
    st = _times(scene, scene.frame_indices)
    keep = (st >= w[0, 0] - 1e-9) & (st <= w[-1, 0] + 1e-9)
    if not keep.any():
        raise InputError(f"insert: waypoint times {w[0, 0]}-{w[-1, 0]} s lie outside the clip "
                         f"({st[0]:.3f}-{st[-1]:.3f} s)")
    t = st[keep]
    interp = (lambda y: PchipInterpolator(w[:, 0], y)(t)) if len(w) > 2 else (lambda y: np.interp(t, w[:, 0], y))
    x, y, yaw = interp(w[:, 1]), interp(w[:, 2]), interp(np.unwrap(w[:, 3]))
    trans = np.stack([x, y, np.full_like(x, scene.ground_z)], axis=1)
    frames = np.asarray(scene.frame_indices)[keep]
    return Track(track_id=track_id, frame_indices=frames, times_s=frames / float(scene.fps), translations=trans,
                 quaternions_xyzw=Rotation.from_euler("z", yaw[:, None]).as_quat(), observed=np.zeros(len(frames), bool),
                 vehicle_type=asset.vehicle_type, shape_coeffs=asset.shape_coeffs,
                 dimensions_lwh=asset.dimensions_lwh, mesh=asset.mesh, texture=asset.texture, confidence=1.0)


def insert(scene: TrafficScene, type: str | None = None, colour=None, asset: int | None = None,
           copy_of: int | None = None, lateral_m: float = 0.0, longitudinal_m: float = 0.0,
           time_offset_s: float = 0.0, waypoints=None, id: int | None = None) -> TrafficScene:
    """A new vehicle: a copy of track ``copy_of``'s trajectory (shifted in its road frame and/or in
    time) or one through ``waypoints``. It looks like a model vehicle of ``type``/``colour``, the
    captured track ``asset``, or (copies only, neither given) the copied track."""
    if (copy_of is None) == (waypoints is None):
        raise InputError("insert: give either copy_of (with optional offsets) or waypoints")
    if type is not None and asset is not None:
        raise InputError("insert: give type (and colour) or asset, not both")
    if colour is not None and type is None:
        raise InputError("insert: colour goes with type")
    if waypoints is not None and (lateral_m or longitudinal_m or time_offset_s):
        raise InputError("insert: lateral_m, longitudinal_m and time_offset_s apply to copy_of only")
    new_id = next_track_id(scene) if id is None else int(id)
    if new_id in track_ids(scene):
        raise InputError(f"insert: track id {new_id} is taken")
    if new_id < 1:
        raise InputError(f"insert: track ids start at 1, got {new_id}")
    if type is not None:
        look = model_asset(type, colour or "grey")
    elif asset is not None:
        look = asset_of(_track(scene, asset))
    elif copy_of is not None:
        look = asset_of(_track(scene, copy_of))
    else:
        raise InputError("insert: waypoints need a type (and colour) or an asset track")
    if waypoints is not None:
        track = track_from_waypoints(new_id, scene, waypoints, look)
    else:
        src = _track(scene, copy_of)
        track = offset_track(replace(src, track_id=new_id), scene.fps, lateral_m, longitudinal_m)
        if time_offset_s:
            track = retime_track(track, scene, time_offset_s=time_offset_s)
        track = with_asset(replace(track, observed=np.zeros(len(track.frame_indices), bool)), look)
    return replace(scene, tracks=(*scene.tracks, track))


_M = np.diag([1.0, -1.0, 1.0])  # world y -> -y
_FLIP_X = np.diag([-1.0, 1.0, 1.0])
_FLIP_Y = np.diag([1.0, -1.0, 1.0])


def mirror(scene: TrafficScene) -> TrafficScene:
    """The whole scene mirrored left/right (world y -> -y, the first camera's left becomes its right):
    right-hand traffic becomes left-hand. Vehicles keep their meshes (mirrored pose, same handedness);
    the camera is mirrored too, so it sees the mirror image of the original view."""
    def mirror_rot(R: np.ndarray, flip: np.ndarray) -> np.ndarray:
        return _M @ R @ flip  # a reflection on each side keeps a proper rotation

    T = np.array(scene.T_world_from_cam)
    T[:, :3, :3] = mirror_rot(T[:, :3, :3], _FLIP_X)
    T[:, :3, 3] = T[:, :3, 3] @ _M
    cam = scene.camera
    cam = replace(cam, cx=(cam.width - 1) - cam.cx)
    tracks = []
    for t in scene.tracks:
        if not len(t.frame_indices):
            tracks.append(t)
            continue
        R = mirror_rot(Rotation.from_quat(t.quaternions_xyzw).as_matrix(), _FLIP_Y)
        tracks.append(replace(t, translations=t.translations @ _M,
                              quaternions_xyzw=_one_hemisphere(Rotation.from_matrix(R).as_quat())))
    return replace(scene, T_world_from_cam=T, camera=cam, tracks=tuple(tracks))


# ------------------------------------------------------------------------------------------------
# Overlap of 3D boxes
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Overlap:
    """Two vehicles whose 3D boxes intersect."""

    track_a: int
    track_b: int
    frames: tuple[int, ...]
    """Frame indices where they intersect, increasing."""

    def describe(self) -> str:
        return f"tracks {self.track_a} and {self.track_b} overlap at frames {frame_ranges(self.frames)}"


def frame_ranges(frames: Iterable[int]) -> str:
    """'3-7, 10, 12-13' of a sorted frame list."""
    fr = list(frames)
    parts, i = [], 0
    while i < len(fr):
        j = i
        while j + 1 < len(fr) and fr[j + 1] == fr[j] + 1:
            j += 1
        parts.append(str(fr[i]) if i == j else f"{fr[i]}-{fr[j]}")
        i = j + 1
    return ", ".join(parts)


def _box_local(track: Track) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(track.mesh.vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    return (lo + hi) / 2, (hi - lo) / 2


def boxes_intersect(cA, RA, hA, cB, RB, hB, tol: float = 1e-6) -> np.ndarray:
    """(N,) bool: do oriented boxes A and B (centres (N, 3), rotations (N, 3, 3) whose columns are
    the box axes, half extents (3,)) intersect? Separating-axis test on the 15 candidate axes;
    touching (penetration below ``tol`` metres) is not intersecting."""
    axes = [RA[:, :, i] for i in range(3)] + [RB[:, :, i] for i in range(3)]
    axes += [np.cross(RA[:, :, i], RB[:, :, j]) for i in range(3) for j in range(3)]
    d = cB - cA
    separated = np.zeros(len(cA), dtype=bool)
    for L in axes:
        n = np.linalg.norm(L, axis=1)
        ok = n > 1e-9  # parallel edges give no axis
        L = L / np.maximum(n, 1e-12)[:, None]
        ra = sum(hA[i] * np.abs(np.einsum("ij,ij->i", L, RA[:, :, i])) for i in range(3))
        rb = sum(hB[i] * np.abs(np.einsum("ij,ij->i", L, RB[:, :, i])) for i in range(3))
        separated |= ok & (np.abs(np.einsum("ij,ij->i", L, d)) >= ra + rb - tol)
    return ~separated


def pair_overlap_frames(a: Track, b: Track) -> np.ndarray:
    """Frame indices where both tracks have a state and their boxes intersect."""
    common, ia, ib = np.intersect1d(a.frame_indices, b.frame_indices, return_indices=True)
    if not len(common):
        return common
    ca, ha = _box_local(a)
    cb, hb = _box_local(b)
    RA = Rotation.from_quat(a.quaternions_xyzw[ia]).as_matrix()
    RB = Rotation.from_quat(b.quaternions_xyzw[ib]).as_matrix()
    pa = a.translations[ia] + RA @ ca
    pb = b.translations[ib] + RB @ cb
    near = np.linalg.norm(pa - pb, axis=1) <= np.linalg.norm(ha) + np.linalg.norm(hb)
    hit = np.zeros(len(common), dtype=bool)
    if near.any():
        hit[near] = boxes_intersect(pa[near], RA[near], ha, pb[near], RB[near], hb)
    return common[hit]


def overlaps(scene: TrafficScene, only: Iterable[int] | None = None) -> list[Overlap]:
    """Every pair of tracks whose boxes intersect at some frame (pairs with a track of ``only``)."""
    only = None if only is None else set(only)
    tr = [t for t in scene.tracks if len(t.frame_indices)]
    out = []
    for i in range(len(tr)):
        for j in range(i + 1, len(tr)):
            if only is not None and tr[i].track_id not in only and tr[j].track_id not in only:
                continue
            f = pair_overlap_frames(tr[i], tr[j])
            if len(f):
                a, b = sorted((tr[i].track_id, tr[j].track_id))
                out.append(Overlap(a, b, tuple(int(x) for x in f)))
    return out


def new_overlaps(before: TrafficScene, after: TrafficScene) -> list[Overlap]:
    """Overlaps of ``after`` (pair and frame) that ``before`` did not have; only pairs with a track
    that the edit changed or added are examined (captured scenes may hold overlaps of their own)."""
    old = {t.track_id: t for t in before.tracks}
    changed = [t.track_id for t in after.tracks if old.get(t.track_id) is not t]
    if not changed:
        return []
    prev = {(o.track_a, o.track_b): set(o.frames) for o in overlaps(before, changed)}
    out = []
    for o in overlaps(after, changed):
        fresh = tuple(f for f in o.frames if f not in prev.get((o.track_a, o.track_b), set()))
        if fresh:
            out.append(Overlap(o.track_a, o.track_b, fresh))
    return out


# ------------------------------------------------------------------------------------------------
# The chaining API and the edit-file runner
# ------------------------------------------------------------------------------------------------

OPERATIONS = {"remove": remove, "keep_only": keep_only, "move": move, "retime": retime, "swap": swap,
              "insert": insert, "mirror": mirror}
"""Operation name -> pure function (first argument the scene; targeted ones take the target second)."""
TARGETED = ("remove", "keep_only", "move", "retime", "swap")


class EditableScene:
    """A scene with the editing operations as methods; each returns a new EditableScene (the
    original is unchanged) after checking the edit for new overlaps.

    ``overlaps`` lists the (label, Overlap) of every allowed overlap so far.
    """

    def __init__(self, scene: TrafficScene, allow_overlap: bool = False, _overlaps: tuple = ()):
        self.scene = scene
        self.allow_overlap = allow_overlap
        self.overlaps: tuple[tuple[str, Overlap], ...] = tuple(_overlaps)

    def __repr__(self) -> str:
        return f"EditableScene({len(self.scene.tracks)} tracks: {track_ids(self.scene)})"

    @property
    def track_ids(self) -> list[int]:
        return track_ids(self.scene)

    def track(self, track_id: int) -> Track:
        return _track(self.scene, track_id)

    def _then(self, label: str, new: TrafficScene) -> EditableScene:
        found = new_overlaps(self.scene, new)
        if found and not self.allow_overlap:
            raise OverlapError(f"{label}: " + "; ".join(o.describe() for o in found)
                               + " (allow_overlap / --allow-overlap keeps it)")
        for o in found:
            log.warning("%s: %s (allowed)", label, o.describe())
        return EditableScene(new, self.allow_overlap, (*self.overlaps, *((label, o) for o in found)))

    def apply(self, op: str, label: str | None = None, **fields) -> EditableScene:
        """One operation by name (what an edit file holds)."""
        if op not in OPERATIONS:
            raise InputError(f"unknown edit op {op!r}; use one of {', '.join(OPERATIONS)}")
        label = label or op
        try:
            if op in TARGETED:
                if fields.get("target") is None:
                    raise InputError("give a track id, a list of ids or a Selection")
                target = fields.pop("target")
                return self._then(label, OPERATIONS[op](self.scene, target, **fields))
            return self._then(label, OPERATIONS[op](self.scene, **fields))
        except OverlapError:
            raise
        except InputError as e:
            msg = str(e)
            raise InputError(msg if msg.startswith(label) else f"{label}: {msg}") from None

    def remove(self, target: Target) -> EditableScene:
        return self.apply("remove", target=target)

    def keep_only(self, target: Target) -> EditableScene:
        return self.apply("keep_only", target=target)

    def move(self, target: Target, lateral_m: float = 0.0, longitudinal_m: float = 0.0,
             from_s: float | None = None, to_s: float | None = None) -> EditableScene:
        return self.apply("move", target=target, lateral_m=lateral_m, longitudinal_m=longitudinal_m,
                          from_s=from_s, to_s=to_s)

    def retime(self, target: Target, speed_scale: float = 1.0, time_offset_s: float = 0.0,
               freeze: bool | float | None = None, reverse: bool = False) -> EditableScene:
        return self.apply("retime", target=target, speed_scale=speed_scale, time_offset_s=time_offset_s,
                          freeze=freeze, reverse=reverse)

    def swap(self, target: Target, with_track: int | None = None, type: str | None = None,
             colour=None) -> EditableScene:
        return self.apply("swap", target=target, with_track=with_track, type=type, colour=colour)

    def insert(self, **fields) -> EditableScene:
        """See :func:`insert` for the fields."""
        return self.apply("insert", **fields)

    def mirror(self) -> EditableScene:
        return self.apply("mirror")

    def export(self, out_path: str | os.PathLike, **kw) -> list:
        """:func:`scenes.export.export_scene` of the edited scene."""
        from scenes.export import export_scene

        return export_scene(self.scene, out_path, **kw)


def apply_edits(scene: TrafficScene, edits, allow_overlap: bool = False) -> EditableScene:
    """Apply parsed edits (:func:`scenes.edit_file.parse_edits`) in order."""
    ed = EditableScene(scene, allow_overlap=allow_overlap)
    for e in edits:
        ed = ed.apply(e.op, label=e.label, **e.kwargs())
    return ed
