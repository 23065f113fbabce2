"""The main job: frames -> calibrate -> perceive -> camera motion -> track -> refine -> texture -> scene
(the stages: :mod:`scenes.capture_stages`); the exporters write the scene.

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
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from core.frames import FrameReader, iter_frames
from core.fsio import write_text_atomic
from core.log import get_logger, progress
from core.types import CameraIntrinsics, TrafficScene
from perceive.pipeline import Perceiver
from scenes.capture_stages import CaptureObserver, FrameOutcome, RefineFn, identity_refine
from scenes.config import CaptureConfig

log = get_logger(__name__)

@dataclass(frozen=True)
class CaptureResult:
    scene: TrafficScene
    frames: int
    timings_ms: dict[str, float]
    """Median per-stage milliseconds per frame (texture from best views: the mean, since that work
    happens when tracks end)."""
    peak_rss_mb: float
    camera_ground: dict = dataclasses.field(default_factory=dict)
    """Camera height/pitch/roll used, where each came from, and the estimate with its uncertainty."""
    stats: dict = dataclasses.field(default_factory=dict)
    """Counters: frames fitted from a track prior, views textured, ..."""
    quality: dict = dataclasses.field(default_factory=dict)
    """Label-free quality figures (scenes.quality.quality_figures): coverage, track lengths, ..."""


class CaptureSession:
    """One capture run over the stages of :mod:`scenes.capture_stages`: :meth:`calibrate` (the camera
    over the road), :meth:`step` for each frame (perceive, camera motion, track, texture views),
    :meth:`finish` (tracks, refine, textures, scene). Timing, quality evidence and logging are
    observers it calls. :func:`capture` runs it over a whole stream."""

    def __init__(self, reader: FrameReader, cam: CameraIntrinsics, cfg: CaptureConfig, labels=None,
                 perceiver: Perceiver | None = None, observers: Sequence[CaptureObserver] = (),
                 refine: RefineFn = identity_refine) -> None:
        from scenes.capture_stages import (
            LaneObserver,
            PerceiveStage,
            QualityObserver,
            TimingObserver,
            TrackStage,
        )

        self.reader, self.cam, self.cfg, self.refine = reader, cam, cfg, refine
        self.perceiver = perceiver if perceiver is not None else Perceiver(cfg.perceive, labels=labels)
        self.perceive = PerceiveStage(self.perceiver, cfg)
        self.track = TrackStage(cfg)
        self.timing = TimingObserver()
        self.quality = QualityObserver(cam, len(reader) // 12)
        self.lanes = LaneObserver()
        self.observers: tuple[CaptureObserver, ...] = (self.timing, self.quality, self.lanes, *observers)
        self.n_fits = 0
        self.indices: list[int] = []
        self.evidence: dict[int, list] = {}  # frame index -> what each fit saw, for the track-level refit
        self.calibration = self.motion = self.texture = self.finished = None

    def calibrate(self, frames) -> list:
        """The calibrate stage over the first frames of ``frames`` (where the camera is to be
        estimated); sets up camera motion and texture views. Returns the frames it consumed, with
        their detection and dense results, for :meth:`step` to reuse."""
        from scenes.capture_stages import CameraMotionStage, TextureStage, calibrate

        cfg = self.cfg
        self.calibration = calibrate(self.perceiver, frames, cfg)
        self.motion = CameraMotionStage(self.cam, self.calibration, cfg.camera_motion, cfg.ego)
        if cfg.perceive.texture and cfg.texture_views is not None and self.perceiver.makes_textures:
            self.texture = TextureStage(cfg.texture_views, self.perceiver.model.template)
        self.finished = self._finished_tracks()
        return list(self.calibration.buffered)

    def _finished_tracks(self):
        """Where tracks go when they finish (:mod:`scenes.finished_tracks`): finalized, refitted and
        textured there, and dropped from the tracker."""
        from perceive.texture import texture_fuser
        from scenes.finished_tracks import FinishedTracks
        from tracking.refit import DEFAULT as REFIT

        # The perceiver's mesh function takes the track's template (car, or a heavy vehicle's).
        return FinishedTracks(self.track.tracker, self.perceiver.mesh, texture_fuser(self.perceiver.model.template),
                              self.evidence if self.cfg.refit else None, REFIT, self.texture)

    def step(self, frame, dense=None, dtimes=None) -> FrameOutcome:
        """One frame through perceive, camera motion, track and texture views (``dense``, ``dtimes``:
        its detection and dense results where :meth:`calibrate` already made them)."""
        from perceive.dense_maps import instance_map_from_dense
        from scenes.capture_stages import FrameOutcome

        t0 = time.perf_counter()
        # A calibration frame's detection and dense results are reused; its frame time still counts them.
        reused_ms = 0.0 if dense is None else dtimes.get("detect", 0.0) + dtimes.get("dense", 0.0)
        if dense is None:
            dense, dtimes = self.perceive.detect(frame)
        if self.cfg.track_search:
            dense = self.perceive.search(frame, dense, self.track.predicted_boxes(frame, self.motion.predicted()))
        priors = self.track.priors(frame, dense, self.motion.predicted()) if self.cfg.track_priors else None
        res = self.perceive.fit(frame, dense, self.calibration.plane, priors, dtimes)
        t_ego = time.perf_counter()
        inst = (instance_map_from_dense(list(res.dense), frame.camera)
                if (self.motion.moving or self.texture) else None)
        T_wc = self.motion.update(frame, inst, [d.detection.box_xyxy for d in dense]
                                  + [d.detection.box_xyxy for d in res.dense])
        res = dataclasses.replace(res, perception=dataclasses.replace(res.perception, T_world_from_cam=T_wc))
        if self.cfg.refit:
            from scenes.track_refit import frame_evidence

            self.evidence[frame.index] = frame_evidence(res.perception, self.calibration.plane)
        t1 = time.perf_counter()
        states = self.track.update(res, frame, T_wc)
        t2 = time.perf_counter()
        fits = [v.fit for v in res.perception.vehicles]
        self.n_fits += len(fits)
        tex_ms = (self.texture.offer(frame, fits, inst, self.track.tracker.records) if self.texture is not None
                  else res.timings_ms.get("texture", 0.0))
        t3 = time.perf_counter()
        self.finished.collect(frame.time_s)
        self.indices.append(frame.index)
        outcome = FrameOutcome(frame=frame, dense=tuple(dense), result=res, states=states, T_world_from_cam=T_wc,
                               timings_ms={**res.timings_ms, "texture": tex_ms, "ego_motion": (t1 - t_ego) * 1e3,
                                           "track": (t2 - t1) * 1e3, "frame": (t3 - t0) * 1e3 + reused_ms})
        for obs in self.observers:
            obs.on_frame(outcome)
        return outcome

    def finish(self) -> CaptureResult:
        """The tracks (finished during the run, and those open at the end), refined; the scene, timings
        and quality."""
        from scenes.capture_stages import RefineContext
        from scenes.plausible import plausible_scene

        if not self.indices:
            from core.errors import InputError

            raise InputError(f"{self.reader.path}: no frame could be used")
        poses, cal = np.stack(self.motion.poses), self.calibration
        tracks = self.finished.close()
        tracks = self.refine(tracks, RefineContext(camera=self.cam, frame_indices=np.asarray(self.indices),
                                                   T_world_from_cam=poses, fps=self.reader.info.fps,
                                                   plane=cal.plane, camera_ground=cal.ground))
        refit_ms, tail_ms = self.finished.refit_ms, self.finished.texture_ms
        scene = TrafficScene(fps=self.reader.info.fps, frame_indices=np.asarray(self.indices), camera=self.cam,
                             T_world_from_cam=poses, tracks=tracks, source=str(self.reader.path),
                             lanes=self.lanes.estimate())
        scene, plausibility = plausible_scene(scene, self.cfg.plausibility)
        med = self.timing.medians()
        stats = {"fits_from_track_prior": self.track.n_prior, "fits": self.n_fits,
                 "found_by_track_search": self.perceive.n_searched, "lanes_total_ms": self.lanes.ms}
        if self.cfg.refit:
            # The refit runs once, when the tracks are done: its time spread over the frames, like texture's,
            # and counted in the frame time so that frames per second include it.
            med["refit"] = refit_ms / len(self.indices)
            med["frame"] = med.get("frame", 0.0) + med["refit"]
            stats.update(refit_total_ms=refit_ms, static_tracks=sum(t.motion == "static" for t in tracks))
        if self.texture is not None:
            # Texture work happens when tracks end, not every frame: report its mean per frame.
            med["texture"] = float((np.sum(self.timing.ms["texture"]) + tail_ms) / len(self.indices))
            stats.update(self.texture.stats())
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        for obs in self.observers:
            obs.on_finish(scene)
        return CaptureResult(scene=scene, frames=len(self.indices), timings_ms=med, peak_rss_mb=peak,
                             quality={**self.quality.figures, "plausibility": plausibility},
                             camera_ground=cal.ground, stats=stats)


def capture(reader: FrameReader, cam: CameraIntrinsics, cfg: CaptureConfig, rerun_logger=None,
            labels=None, perceiver: Perceiver | None = None, observers: Sequence[CaptureObserver] = (),
            refine: RefineFn = identity_refine) -> CaptureResult:
    """Run perception and tracking over a stream and build the traffic scene. ``perceiver``: an
    already loaded one for ``cfg.perceive`` (and ``labels``), reused across videos by batch workers;
    it keeps no state between frames or videos. ``rerun_logger``: logged to as an observer
    (:class:`scenes.capture_stages.RerunObserver`), after ``observers``; ``refine``: the refine stage."""
    import itertools

    from scenes.capture_stages import RerunObserver

    extra = (*observers, RerunObserver(rerun_logger)) if rerun_logger is not None else tuple(observers)
    session = CaptureSession(reader, cam, cfg, labels, perceiver, extra, refine)
    bar = iter(progress(iter_frames(reader, cam), total=len(reader), desc="capture", unit="frame"))
    buffered = session.calibrate(bar)
    for frame, dense, dtimes in itertools.chain(buffered, ((f, None, None) for f in bar)):
        session.step(frame, dense, dtimes)
    return session.finish()


def resolved_config(cfg: CaptureConfig) -> dict:
    """The configuration tree as the run used it, every value (not only the names of the presets it came
    from): ``report.json``'s ``resolved``."""
    return asdict(cfg)


def report_json(result: CaptureResult, cfg: CaptureConfig, args: dict, weights_path: str | None,
                presets: dict[str, str | None] | None = None) -> str:
    """The run report: frames, tracks, per-stage timings, peak memory, versions, hashes, configuration
    (``resolved``: the values of the whole tree; ``presets``: the names the values were resolved from,
    as provenance, where the command line chose them; ``arguments``: the command line)."""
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
               "confidence": t.confidence, "motion": t.motion} for t in result.scene.tracks]
    from scenes.road_network import lane_choice

    rep = {"frames": result.frames, "fps": result.scene.fps, "tracks": tracks, "road_lanes": lane_choice(result.scene),
           "timings_ms_per_frame_median": result.timings_ms, "peak_rss_mb": result.peak_rss_mb,
           "camera_ground": result.camera_ground, "stats": result.stats, "quality": result.quality,
           "python": platform.python_version(), "versions": versions, "hashes": hashes,
           "resolved": resolved_config(cfg), "presets": presets, "arguments": args}
    return json.dumps(rep, indent=2, default=str) + "\n"


def write_report(path, *a, **k) -> None:
    write_text_atomic(path, report_json(*a, **k))
