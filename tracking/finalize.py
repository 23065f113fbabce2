"""Turn a tracker's histories into frozen :class:`core.types.Track` objects: RTS smoothing,
heading from motion, trimming of the predicted tail, one fused shape, type and texture per track."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np

from core.types import Track, VehicleMesh
from core.vehicle_class import TEMPLATE_CLASS
from tracking.config import TrackerConfig
from tracking.fusion import (
    TextureFuser,
    fuse_dimensions,
    fuse_shape,
    fuse_texture,
    majority_template,
    majority_type,
)
from tracking.heading import blend_heading, blend_weights, speed_and_std
from tracking.smoothing import rts_smooth
from tracking.tracker import Tracker, TrackRecord

MeshFn = Callable[..., VehicleMesh]
"""``mesh_fn(shape_coeffs) -> VehicleMesh`` for the car template (the vehicle model's ``model.mesh``);
a track fitted with a heavy template calls ``mesh_fn(shape_coeffs, template)``
(``perceive.vehicle_model.heavy.template_mesh`` answers both)."""

DEFAULT_DIMS_LWH = np.array([4.5, 1.8, 1.5], dtype=np.float32)
DEFAULT_TYPE = "notchback"


def yaw_to_quaternions(yaw: np.ndarray) -> np.ndarray:
    """(K, 4) xyzw quaternions of rotations by ``yaw`` about world Z; signs are kept continuous
    along the sequence (q and -q are the same rotation) so that interpolation between samples is
    short. Roll and pitch are zero."""
    yaw = np.asarray(yaw, dtype=np.float64)
    q = np.zeros((len(yaw), 4))
    q[:, 2] = np.sin(yaw / 2.0)
    q[:, 3] = np.cos(yaw / 2.0)
    if len(q):
        if q[0, 3] < 0:
            q[0] = -q[0]
        for k in range(1, len(q)):
            if q[k] @ q[k - 1] < 0:
                q[k] = -q[k]
    return q


def smoothed_states(record: TrackRecord, smooth: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(K, 8) states and (K, 8, 8) covariances of a record's history (RTS-smoothed or filtered)."""
    h = record.history
    x_post = np.stack([s.x_post for s in h])
    P_post = np.stack([s.P_post for s in h])
    if not smooth or len(h) < 2:
        return x_post, P_post
    x_prior = np.stack([s.x_prior for s in h])
    P_prior = np.stack([s.P_prior for s in h])
    F = np.stack([np.eye(8) if s.F is None else s.F for s in h])
    return rts_smooth(x_post, P_post, x_prior, P_prior, F)


def _kept_steps(observed: np.ndarray, max_gap_fill: int) -> np.ndarray:
    """Indices of the steps to output: every observed step, every predicted step after the last
    observation (the caller has already cut the tail it does not want), and predicted steps inside
    gaps of at most ``max_gap_fill`` frames between two observations."""
    keep = observed.copy()
    obs = np.flatnonzero(observed)
    keep[obs[-1] + 1:] = True
    for a, b in itertools.pairwise(obs):
        if 1 < b - a <= max_gap_fill + 1:
            keep[a + 1:b] = True
    return np.flatnonzero(keep)


def online_steps(record: TrackRecord, min_hits: int, min_track_score: float, coast_frames: int = 0) -> np.ndarray:
    """Indices of the steps a causal tracker reports: from the step that confirmed the track (its
    ``min_hits``-th observation) on, where the mean confidence so far reaches ``min_track_score``,
    observed ones and predicted ones at most ``coast_frames`` misses after an observation. Each
    decision uses only the steps up to its own."""
    observed = np.array([s.observation is not None for s in record.history])
    conf = np.array([s.observation.confidence if s.observation is not None else 0.0 for s in record.history])
    hits = np.cumsum(observed)
    score = np.cumsum(conf) / np.maximum(hits, 1)
    misses = np.zeros(len(observed), int)
    for k in range(1, len(observed)):
        misses[k] = 0 if observed[k] else misses[k - 1] + 1
    return np.flatnonzero((misses <= coast_frames) & (hits >= min_hits) & (score >= min_track_score - 1e-12))


def _output_steps(record: TrackRecord, cfg: TrackerConfig) -> tuple[np.ndarray, np.ndarray, list]:
    """(K, 8) states, (K, 8, 8) covariances and the K history steps of a record's output."""
    h = record.history
    if cfg.online:
        sel = online_steps(record, cfg.min_hits, cfg.min_track_score, cfg.online_coast_frames)
        if not len(sel):
            return np.zeros((0, 8)), np.zeros((0, 8, 8)), []
        return (np.stack([h[k].x_reported for k in sel]).reshape(-1, 8),
                np.stack([h[k].P_post for k in sel]).reshape(-1, 8, 8), [h[k] for k in sel])
    last_obs = max(k for k, s in enumerate(h) if s.observation is not None)
    keep = len(h) if cfg.keep_predicted_tail else last_obs + 1
    xs, Ps = smoothed_states(record, cfg.smooth)
    sel = _kept_steps(np.array([s.observation is not None for s in h[:keep]]), cfg.max_gap_fill)
    return xs[sel], Ps[sel], [h[k] for k in sel]


def finalize_record(record: TrackRecord, tracker: Tracker, mesh_fn: MeshFn,
                    texture_fuser: TextureFuser | None = None) -> Track | None:
    """One Track from one confirmed record (None where ``online`` reports none of its steps)."""
    cfg = tracker.config
    xs, Ps, h = _output_steps(record, cfg)
    if not h:
        return None

    if cfg.heading_from_motion:
        sp = np.array([speed_and_std(x, P) for x, P in zip(xs, Ps)]).reshape(-1, 2)
        yaw = blend_heading(xs[:, 3], xs[:, 4:6], blend_weights(sp[:, 0], sp[:, 1], cfg))
    else:
        yaw = xs[:, 3]

    obs = [s.observation for s in h if s.observation is not None]
    conf = np.array([o.confidence for o in obs])
    template = majority_template(obs)
    # Coefficients of different templates live in different shape spaces: only the track's count.
    same = [o for o in obs if o.template == template]
    with_shape = [(o.shape_coeffs, o.confidence) for o in same if o.shape_coeffs is not None]
    with_dims = [(o.dimensions_lwh, o.confidence) for o in same if o.dimensions_lwh is not None]
    shape = (fuse_shape([s for s, _ in with_shape], [c for _, c in with_shape]) if with_shape
             else np.zeros(0, np.float32))
    dims = (fuse_dimensions([d for d, _ in with_dims], [c for _, c in with_dims]) if with_dims
            else DEFAULT_DIMS_LWH)
    typed = [o for o in obs if o.vehicle_type is not None or o.type_probs is not None]
    vtype = (majority_type([o.vehicle_type for o in typed], [o.confidence for o in typed],
                           [o.type_probs for o in typed]) if typed else DEFAULT_TYPE)
    texture = fuse_texture([o.texture for o in obs], conf, texture_fuser)
    return Track(
        track_id=record.track_id, frame_indices=np.array([s.frame_index for s in h]),
        times_s=np.array([s.time_s for s in h]), translations=xs[:, :3].copy(),
        quaternions_xyzw=yaw_to_quaternions(yaw), observed=np.array([s.observation is not None for s in h]),
        vehicle_type=vtype, shape_coeffs=shape, dimensions_lwh=dims,
        mesh=mesh_fn(shape) if template == "car" else mesh_fn(shape, template), texture=texture,
        confidence=float(np.clip(conf.mean(), 0.0, 1.0)), vehicle_class=TEMPLATE_CLASS.get(template),
        template=template)


def finalize(tracker: Tracker, mesh_fn: MeshFn, texture_fuser: TextureFuser | None = None) -> tuple[Track, ...]:
    """Frozen tracks (ID order) of every confirmed track of ``tracker``, ended or still alive, whose
    score reaches ``min_track_score`` (with ``online``: whose score so far reaches it at some frame)."""
    return finalize_records(tracker.confirmed, tracker, mesh_fn, texture_fuser)


def finalize_records(records: list[TrackRecord], tracker: Tracker, mesh_fn: MeshFn,
                     texture_fuser: TextureFuser | None = None) -> tuple[Track, ...]:
    """:func:`finalize` of some of ``tracker``'s confirmed records (ID order): all of them, or a group
    whose re-identification is settled (:func:`tracking.reid.settled_groups`)."""
    from tracking.reid import stitch

    cfg = tracker.config
    records = list(records) if cfg.online else stitch(list(records), cfg)
    tracks = (finalize_record(r, tracker, mesh_fn, texture_fuser) for r in records)
    return tuple(t for t in tracks if t is not None and (cfg.online or t.confidence >= cfg.min_track_score - 1e-12))


def track_perceptions(frames, mesh_fn: MeshFn, config=None, texture_fuser: TextureFuser | None = None,
                      T_world_from_cam=None) -> tuple[Track, ...]:
    """Track a stream of :class:`core.types.FramePerception` and finalize: the whole tracking
    stage in one call. ``T_world_from_cam``: None (each frame's own pose), one (4, 4) pose for a
    static camera, or a mapping frame index -> (4, 4)."""
    from collections.abc import Mapping

    from tracking.config import DEFAULT
    from tracking.types import observations_from_perception

    tracker = Tracker(DEFAULT if config is None else config)
    for fp in frames:
        T = T_world_from_cam[fp.frame_index] if isinstance(T_world_from_cam, Mapping) else T_world_from_cam
        tracker.update(observations_from_perception(fp, T), fp.frame_index, fp.time_s)
    return finalize(tracker, mesh_fn, texture_fuser)
