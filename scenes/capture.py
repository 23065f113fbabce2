"""The main job: frames -> perception -> ego-motion -> tracking -> traffic scene -> exporters.

The world frame sits on the ground below the first camera centre, X along its forward direction
projected on the ground, Z up. The camera either stands still (``camera_motion='static'``) or its
motion is estimated from the background (``'estimate'``, :mod:`tracking.ego_motion`).
"""

from __future__ import annotations

import dataclasses
import json
import platform
import resource
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from perceive.frames import FrameReader, iter_frames
from perceive.fsio import write_text_atomic
from perceive.log import get_logger, progress
from perceive.pipeline import PerceiveConfig, Perceiver
from perceive.types import CameraIntrinsics, TrafficScene

log = get_logger(__name__)

@dataclass(frozen=True)
class CaptureConfig:
    """Settings of one capture run."""

    perceive: PerceiveConfig
    """Single-frame perception settings."""
    camera_height_m: float = 1.65
    """Camera height over the ground, metres (world origin is below the camera)."""
    tracker_preset: str = "default"
    """Tracker preset name (tracking.config.PRESETS)."""
    camera_motion: str = "estimate"
    """'estimate' (visual odometry on the background) or 'static'."""


@dataclass(frozen=True)
class CaptureResult:
    scene: TrafficScene
    frames: int
    timings_ms: dict[str, float]
    """Median per-stage milliseconds per frame."""
    peak_rss_mb: float


def capture(reader: FrameReader, cam: CameraIntrinsics, cfg: CaptureConfig, rerun_logger=None,
            labels=None) -> CaptureResult:
    """Run perception and tracking over a stream and build the traffic scene."""
    from tracking.config import PRESETS as TRACKER_PRESETS
    from tracking.finalize import finalize
    from tracking.tracker import Tracker
    from tracking.types import observations_from_perception

    from perceive.dense_maps import instance_map_from_dense
    from tracking.ego_motion import EgoMotion, static_camera_pose

    if cfg.camera_motion not in ("estimate", "static"):
        raise ValueError(f"camera_motion must be 'estimate' or 'static', got {cfg.camera_motion!r}")
    perceiver = Perceiver(cfg.perceive, labels=labels)
    tracker = Tracker(TRACKER_PRESETS[cfg.tracker_preset])
    T_wc = static_camera_pose(cfg.camera_height_m, cfg.perceive.camera_pitch_rad)
    ego = EgoMotion(cam, cfg.camera_height_m, cfg.perceive.camera_pitch_rad) if cfg.camera_motion == "estimate" else None
    poses = []
    stage_ms: dict[str, list[float]] = {}
    indices = []
    times = []
    fps_seen = reader.info.fps
    bar = progress(iter_frames(reader, cam), total=len(reader), desc="capture", unit="frame")
    for frame in bar:
        t0 = time.perf_counter()
        res = perceiver.perceive(frame)
        t_ego = time.perf_counter()
        if ego is not None:
            T_wc = ego.update(np.asarray(frame.image), instance_map_from_dense(list(res.dense), frame.camera) > 0)
        res = dataclasses.replace(res, perception=dataclasses.replace(res.perception, T_world_from_cam=T_wc))
        poses.append(T_wc)
        t1 = time.perf_counter()
        states = tracker.update(observations_from_perception(res.perception, T_wc), frame.index, frame.time_s)
        t2 = time.perf_counter()
        for k, v in {**res.timings_ms, "ego_motion": (t1 - t_ego) * 1e3, "track": (t2 - t1) * 1e3,
                     "frame": (t2 - t0) * 1e3}.items():
            stage_ms.setdefault(k, []).append(v)
        indices.append(frame.index)
        times.append(frame.time_s)
        if rerun_logger is not None:
            rerun_logger.log_frame(frame, res, states, T_wc)
    if not indices:
        from perceive.errors import InputError

        raise InputError(f"{reader.path}: no frame could be used")
    try:
        from perceive.texture import fuse_textures
    except ImportError:
        fuse_textures = None
    tracks = finalize(tracker, perceiver.model.mesh, fuse_textures)
    scene = TrafficScene(fps=fps_seen,
                         frame_indices=np.asarray(indices), camera=cam,
                         T_world_from_cam=np.stack(poses), tracks=tracks,
                         source=str(reader.path))
    if rerun_logger is not None:
        rerun_logger.log_tracks(scene)
    med = {k: float(np.median(v)) for k, v in stage_ms.items()}
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return CaptureResult(scene=scene, frames=len(indices), timings_ms=med, peak_rss_mb=peak)


def report_json(result: CaptureResult, cfg: CaptureConfig, args: dict, weights_path: str | None) -> str:
    """The run report: frames, tracks, per-stage timings, peak memory, versions, hashes, configuration."""
    import importlib.metadata as md

    from perceive.network.weights import sha256_file

    versions = {}
    for pkg in ("numpy", "scipy", "opencv-python-headless", "torch", "usd-core", "rerun-sdk", "trimesh"):
        try:
            versions[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            versions[pkg] = None
    hashes = {}
    if weights_path and Path(weights_path).is_file():
        hashes["dense_weights"] = sha256_file(weights_path)
    tracks = [{"track_id": t.track_id, "type": t.vehicle_type, "frames": [int(t.frame_indices[0]), int(t.frame_indices[-1])],
               "observed_frames": int(t.observed.sum()), "dimensions_lwh": [float(v) for v in t.dimensions_lwh],
               "mean_distance_m": float(np.mean(np.linalg.norm(t.translations[:, :2], axis=1))),
               "confidence": t.confidence} for t in result.scene.tracks]
    rep = {"frames": result.frames, "fps": result.scene.fps, "tracks": tracks,
           "timings_ms_per_frame_median": result.timings_ms, "peak_rss_mb": result.peak_rss_mb,
           "python": platform.python_version(), "versions": versions, "hashes": hashes,
           "config": asdict(cfg), "arguments": args}
    return json.dumps(rep, indent=2, default=str) + "\n"


def write_report(path, *a, **k) -> None:
    write_text_atomic(path, report_json(*a, **k))
