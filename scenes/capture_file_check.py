"""The validation layer of a capture, at the file boundary: every field of a ``.permo.json`` object (its
types, shapes, and every number finite and in range) and the same numeric rules for a scene read back
from a USD file, before anything is built from it.

A capture file is data someone may have edited by hand or crafted; without these checks a NaN pose
reaches the USD writer, a zero quaternion reaches scipy, a track id of -1 becomes an illegal USD prim
path and a non-rigid camera matrix an SVD that does not converge. Each problem is one
:class:`~core.errors.InputError` naming the file, the track and the field.
"""

from __future__ import annotations

import numpy as np

from core.errors import InputError
from core.types import LANE_WIDTH_RANGE_M, VEHICLE_TYPES, TrafficScene
from core.validate import check_array, check_number, is_number

MAX_FPS = 1000.0
"""Highest frame rate of a capture (high-speed cameras stop well below)."""
MAX_COORD_M = 1e5
"""Largest |coordinate| of a vehicle or camera position: 100 km from the first camera is no street scene."""
MAX_TIME_S = 1e7
"""Largest |time| of a track state (about 116 days of video)."""
MAX_DIMENSION_M = 50.0
"""Longest vehicle side (the longest road trains are about 50 m)."""
MAX_SHAPE_COEFF = 100.0
"""Largest |shape coefficient| in standard deviations (fits stay within a few)."""
MAX_TRACK_ID = 2**31 - 1
"""Largest track id (USD stores ids as int)."""
MAX_FRAME = 2**31 - 1
"""Largest frame index."""
MAX_LANE_OFFSET_M = 50.0
"""Largest |lateral offset| of a lane line from the camera (the measurement reaches 12 m)."""
MAX_LANES_SEEN = 20
"""Most lanes seen on one side of the camera's."""
RIGID_TOL = 1e-4
"""How far a camera rotation may be from orthonormal (the file stores 17 significant digits)."""


def _list(v, where: str) -> list:
    if not isinstance(v, list):
        raise InputError(f"{where} must be a list, got {type(v).__name__}")
    return v


def _dict(v, where: str) -> dict:
    if not isinstance(v, dict):
        raise InputError(f"{where} must be an object, got {type(v).__name__}")
    return v


def _field(d: dict, key: str, where: str):
    if key not in d:
        raise InputError(f"{where} has no {key!r}")
    return d[key]


def check_frames(frames, where: str) -> np.ndarray:
    """Frame indices: whole numbers in [0, MAX_FRAME], strictly increasing."""
    if not all(is_number(f) and float(f).is_integer() for f in frames):
        raise InputError(f"{where} must be whole numbers")
    arr = check_array(frames, where, (None,), 0, MAX_FRAME).astype(np.int64)
    if np.any(np.diff(arr) <= 0):
        raise InputError(f"{where} must be strictly increasing")
    return arr


def check_camera_poses(T: np.ndarray, where: str) -> None:
    """(N, 4, 4) rigid camera poses: a rotation (orthonormal, det +1), a translation within MAX_COORD_M and
    the bottom row 0 0 0 1."""
    check_array(T, where, (None, 4, 4))
    check_array(T[:, :3, 3], f"{where} translation", (None, 3), -MAX_COORD_M, MAX_COORD_M)
    R = T[:, :3, :3]
    off = np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max(axis=(1, 2)) if len(T) else np.zeros(0)
    bad = np.flatnonzero((off > RIGID_TOL) | (np.linalg.det(R) < 0)
                         | (np.abs(T[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) > RIGID_TOL))
    if bad.size:
        raise InputError(f"{where}: pose {bad[0]} is not a rigid transform (rotation and translation)")


def check_track_values(where: str, track_id, frames, times_s, translations, quaternions, dimensions, shape,
                       confidence) -> None:
    """The numeric rules of one track, shared by the capture-file and the USD readers."""
    check_number(track_id, f"{where} track_id", 0, MAX_TRACK_ID, integer=True)
    k = len(check_frames(frames, f"{where} frames"))
    check_array(times_s, f"{where} times_s", (k,), -MAX_TIME_S, MAX_TIME_S)
    check_array(translations, f"{where} translations", (k, 3), -MAX_COORD_M, MAX_COORD_M)
    q = check_array(quaternions, f"{where} quaternions_xyzw", (k, 4), -1e3, 1e3)
    if k and np.linalg.norm(q, axis=1).min() < 1e-6:
        raise InputError(f"{where} quaternions_xyzw: a quaternion of length 0 is no rotation")
    check_array(dimensions, f"{where} dimensions_lwh", (3,), 1e-3, MAX_DIMENSION_M)
    check_array(shape, f"{where} shape_coeffs", (None,), -MAX_SHAPE_COEFF, MAX_SHAPE_COEFF)
    check_number(confidence, f"{where} confidence", 0.0, 1.0)


def _check_track(td, i: int, where: str, seen: set[int]) -> None:
    tw = f"{where}: tracks[{i}]"
    td = _dict(td, tw)
    fields = {k: _field(td, k, tw) for k in ("track_id", "type", "frames", "times_s", "observed", "translations",
                                            "quaternions_xyzw", "dimensions_lwh", "shape_coeffs", "confidence")}
    tid = fields["track_id"]
    if not isinstance(tid, int) or isinstance(tid, bool):
        raise InputError(f"{tw} track_id must be an integer, got {tid!r}")
    tw = f"{where}: track {tid}"
    if tid in seen:
        raise InputError(f"{tw}: track id {tid} is used twice")
    seen.add(tid)
    if fields["type"] not in VEHICLE_TYPES:
        raise InputError(f"{tw} type {fields['type']!r} is not one of {', '.join(VEHICLE_TYPES)}")
    observed = _list(fields["observed"], f"{tw} observed")
    if not all(isinstance(o, bool) for o in observed):
        raise InputError(f"{tw} observed must be a list of true/false")
    for key in ("frames", "times_s", "translations", "quaternions_xyzw", "dimensions_lwh", "shape_coeffs"):
        _list(fields[key], f"{tw} {key}")
    if len(observed) != len(fields["frames"]):
        raise InputError(f"{tw} observed has {len(observed)} values for {len(fields['frames'])} frames")
    check_track_values(tw, tid, fields["frames"], fields["times_s"], fields["translations"],
                       fields["quaternions_xyzw"], fields["dimensions_lwh"], fields["shape_coeffs"],
                       fields["confidence"])
    assets = td.get("assets")
    if assets is not None and not (isinstance(assets, dict) and all(v is None or isinstance(v, str)
                                                                    for v in assets.values())):
        raise InputError(f"{tw} assets must be an object of file names (or null)")


def check_capture_dict(d, where: str, fmt: str) -> None:
    """Every field of a capture file's JSON object (format ``fmt``), before a scene is built from it."""
    d = _dict(d, where)
    if d.get("format") != fmt:
        raise InputError(f"{where}: format {d.get('format')!r} is not {fmt!r}")
    check_number(_field(d, "fps", where), f"{where}: fps", 1e-3, MAX_FPS)
    check_number(d.get("ground_z", 0.0), f"{where}: ground_z", -MAX_COORD_M, MAX_COORD_M)
    if not isinstance(d.get("source", ""), str):
        raise InputError(f"{where}: source must be a string")
    cam = _dict(_field(d, "camera", where), f"{where}: camera")
    ci = _dict(_field(cam, "intrinsics", f"{where}: camera"), f"{where}: camera intrinsics")
    check_intrinsics_dict(ci, f"{where}: camera intrinsics")
    frames = check_frames(_list(_field(cam, "frames", f"{where}: camera"), f"{where}: camera frames"),
                          f"{where}: camera frames")
    if len(frames) == 0:
        raise InputError(f"{where}: camera frames is empty")
    T = check_array(_list(_field(cam, "T_world_from_cam", f"{where}: camera"), f"{where}: camera T_world_from_cam"),
                    f"{where}: camera T_world_from_cam", (len(frames), 16))
    check_camera_poses(T.reshape(-1, 4, 4), f"{where}: camera T_world_from_cam")
    seen: set[int] = set()
    for i, td in enumerate(_list(_field(d, "tracks", where), f"{where}: tracks")):
        _check_track(td, i, where, seen)
    check_source_check(d.get("source_check"), where)
    check_lanes_dict(d.get("lanes"), f"{where}: lanes")


def check_lanes_dict(ld, where: str) -> None:
    """The optional ``lanes`` (a :class:`core.types.LaneEstimate`): the width in the lane-width range
    (2.0-5.5 m), line offsets finite, increasing and within range, counts and confidence in range."""
    if ld is None:
        return
    ld = _dict(ld, where)
    check_number(_field(ld, "width_m", where), f"{where} width_m", *LANE_WIDTH_RANGE_M)
    lines = check_array(_list(_field(ld, "line_offsets_m", where), f"{where} line_offsets_m"),
                        f"{where} line_offsets_m", (None,), -MAX_LANE_OFFSET_M, MAX_LANE_OFFSET_M)
    if len(lines) < 2 or np.any(np.diff(lines) <= 0):
        raise InputError(f"{where} line_offsets_m must hold at least two increasing offsets")
    check_array(_list(_field(ld, "line_support", where), f"{where} line_support"), f"{where} line_support",
                (len(lines),), 0.0, 1.0)
    check_array(_list(_field(ld, "camera_lane_m", where), f"{where} camera_lane_m"), f"{where} camera_lane_m",
                (2,), -MAX_LANE_OFFSET_M, MAX_LANE_OFFSET_M)
    for key in ("lanes_left", "lanes_right"):
        check_number(_field(ld, key, where), f"{where} {key}", 0, MAX_LANES_SEEN, integer=True)
    frames = check_number(_field(ld, "frames", where), f"{where} frames", 1, MAX_FRAME, integer=True)
    check_number(_field(ld, "frames_with_lines", where), f"{where} frames_with_lines", 0, frames, integer=True)
    check_number(_field(ld, "confidence", where), f"{where} confidence", 0.0, 1.0)


def check_source_check(sc, where: str) -> None:
    """The optional ``source_check`` (:func:`core.frames.source_signature`): counts and a thumbnail."""
    if sc is None:
        return
    from core.frames import THUMBNAIL_SIZE

    sc = _dict(sc, f"{where}: source_check")
    check_number(_field(sc, "frame_count", f"{where}: source_check"), f"{where}: source_check frame_count", 0,
                 1e9, integer=True)
    check_number(_field(sc, "frame", f"{where}: source_check"), f"{where}: source_check frame", 0, 1e9, integer=True)
    if sc.get("thumbnail") is not None:
        check_array(_list(sc["thumbnail"], f"{where}: source_check thumbnail"), f"{where}: source_check thumbnail",
                    (THUMBNAIL_SIZE * THUMBNAIL_SIZE,), 0.0, 255.0)


def check_intrinsics_dict(ci: dict, where: str) -> None:
    """A capture's camera intrinsics through the one set of camera rules (:func:`core.camera.checked_intrinsics`)."""
    from core.camera import checked_intrinsics

    vals = {k: _field(ci, k, where) for k in ("fx", "fy", "cx", "cy", "width", "height")}
    for k, v in vals.items():
        check_number(v, f"{where} {k}", integer=k in ("width", "height"))
    dist = ci.get("dist")
    if dist is not None:
        dist = tuple(check_array(_list(dist, f"{where} dist"), f"{where} dist", (None,)).tolist())
    checked_intrinsics(float(vals["fx"]), float(vals["fy"]), float(vals["cx"]), float(vals["cy"]),
                       int(vals["width"]), int(vals["height"]), dist, where)


def check_scene(scene: TrafficScene, where: str) -> None:
    """The numeric rules of :func:`check_capture_dict` on a scene read from another format (USD)."""
    c = scene.camera
    check_number(scene.fps, f"{where}: fps", 1e-3, MAX_FPS)
    check_number(scene.ground_z, f"{where}: ground_z", -MAX_COORD_M, MAX_COORD_M)
    check_intrinsics_dict({"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "width": c.width, "height": c.height,
                           "dist": list(c.dist) if c.dist else None}, f"{where}: camera intrinsics")
    check_frames(scene.frame_indices.tolist(), f"{where}: camera frames")
    check_camera_poses(np.asarray(scene.T_world_from_cam, np.float64), f"{where}: camera poses")
    seen: set[int] = set()
    for t in scene.tracks:
        tw = f"{where}: track {t.track_id}"
        if t.track_id in seen:
            raise InputError(f"{tw}: track id {t.track_id} is used twice")
        seen.add(t.track_id)
        check_track_values(tw, int(t.track_id), t.frame_indices.tolist(), t.times_s, t.translations,
                           t.quaternions_xyzw, t.dimensions_lwh, t.shape_coeffs, float(t.confidence))
