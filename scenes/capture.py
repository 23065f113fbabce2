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

from core.frames import FrameReader, iter_frames
from core.fsio import write_text_atomic
from core.log import get_logger, progress
from core.types import CameraIntrinsics, TrafficScene
from perceive.config import DEFAULT_CAMERA_HEIGHT_M
from perceive.pipeline import Perceiver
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


def estimate_camera_ground(perceiver: Perceiver, frames, cfg: CaptureConfig, frame_ids=None):
    """Calibration pass: fit the first ``cfg.calibration_frames`` frames without the ground prior and
    estimate the ground plane from the vehicles. Returns (estimate or None, the consumed frames with
    their dense results, for reuse by the main pass)."""
    from perceive.fitting.ground import estimate_ground, observations_from_fits

    buffered, obs = [], []
    est = None
    cam = cfg.camera

    def confident(e) -> bool:
        return e is not None and e.height_std_m <= cfg.calibration_target_std_m

    for frame in frames:
        dense, times = perceiver.detect_dense(frame)
        buffered.append((frame, dense, times))
        res = perceiver.fit_dense(frame, dense, ground=None, texture=False)
        obs += observations_from_fits([v.fit for v in res.perception.vehicles], frame.index)
        n = len(buffered)
        if n >= cfg.calibration_frames and (n - cfg.calibration_frames) % 5 == 0:
            # A handful of vehicles can leave the plane badly determined (the bootstrap spread says
            # so): look at more frames rather than trust it.
            est = estimate_ground(obs, cam.height_m, cam.pitch_rad, cam.roll_rad)
            if confident(est) or n >= max(cfg.calibration_max_frames, cfg.calibration_frames):
                break
    else:
        est = estimate_ground(obs, cam.height_m, cam.pitch_rad, cam.roll_rad)
    vp = None
    if cam.pitch_rad is None and cfg.horizon_from_lanes and buffered:
        est, vp = _pitch_from_lanes(buffered, obs, est, cfg)
    if est is not None and not confident(est):
        log.warning("the camera height estimate is uncertain (+- %.2f m from %d vehicles in %d frames)",
                    est.height_std_m, len(obs), len(buffered))
    return est, buffered, len(obs), vp


def _pitch_from_lanes(buffered, obs, est, cfg: CaptureConfig):
    """(ground estimate, vanishing point dict or None): the vehicles' estimate redone with the pitch of
    the road's vanishing point, where the calibration frames agree on one."""
    import math

    from perceive.fitting.ground import estimate_ground
    from scenes.horizon import video_vanishing_point

    cam = buffered[0][0].camera
    vp = video_vanishing_point([np.asarray(f.image) for f, _, _ in buffered], cam.size)
    if vp is None or vp["frames"] < 3 or vp["spread_v_px"] is None or vp["spread_v_px"] > 3.0:
        if vp is not None:
            vp["used"] = False
        return est, vp
    vp["pitch_rad"] = math.atan2(cam.cy - vp["v"], cam.fy)
    vp["fy"] = cam.fy
    redo = estimate_ground(obs, cfg.camera.height_m, vp["pitch_rad"], cfg.camera.roll_rad)
    vp["used"] = redo is not None
    if redo is None:
        return est, vp
    if est is not None:
        vp["vehicles_pitch_rad"] = est.pitch_rad
    return redo, vp


def resolve_camera_ground(cfg: CaptureConfig, est, n_obs: int, n_frames: int, vp: dict | None = None) -> dict:
    """Height, pitch and roll to use, with where each came from (logged: the user should know)."""
    import math

    from core.road import pitch_words

    camera = cfg.camera
    out = {"height_m": camera.height_m, "pitch_rad": camera.pitch_rad, "roll_rad": camera.roll_rad or 0.0,
           "height_source": "given", "pitch_source": "given"}
    if not camera.estimated:
        return out
    ok = est is not None and 0.3 <= est.height_m <= 6.0
    if ok:
        out["estimate"] = est.as_dict()
        if camera.height_m is None:
            out.update(height_m=est.height_m, height_source="estimated")
        if camera.pitch_rad is None:
            out.update(pitch_rad=est.pitch_rad, roll_rad=est.roll_rad,
                       pitch_source="lane vanishing point" if vp and vp.get("used") else "estimated")
        # A pitch held at the vanishing point's has the spread of the point's row, not the fit's (0).
        pitch_std = (math.atan2(vp["spread_v_px"], vp["fy"]) if vp and vp.get("used")
                     else est.pitch_std_rad)
        log.info("camera over the road, from %d vehicles in %d frames (%d inliers): height %.2f +- %.2f m, "
                 "%s, roll %.2f +- %.2f deg", est.vehicles, est.frames, est.inliers,
                 out["height_m"], est.height_std_m, pitch_words(out["pitch_rad"], pitch_std),
                 math.degrees(out["roll_rad"]), math.degrees(est.roll_std_rad))
    else:
        why = (f"only {n_obs} usable vehicles in the first {n_frames} frames" if est is None
               else f"the estimate ({est.height_m:.2f} m) is implausible")
        if camera.height_m is None:
            out.update(height_m=DEFAULT_CAMERA_HEIGHT_M, height_source="default")
        if camera.pitch_rad is None:
            if vp and vp.get("pitch_rad") is not None:
                out.update(pitch_rad=vp["pitch_rad"], pitch_source="lane vanishing point")
            else:
                out.update(pitch_rad=0.0, pitch_source="default")
        log.warning("cannot estimate the camera height/pitch (%s); assuming %.2f m and %.1f deg: pass "
                    "--camera-height and --camera-pitch", why, out["height_m"], math.degrees(out["pitch_rad"]))
        if est is not None:
            out["rejected_estimate"] = est.as_dict()
    if vp is not None:
        out["vanishing_point"] = vp
        if vp.get("used") or out["pitch_source"] == "lane vanishing point":
            log.info("pitch from the road's vanishing point (%.1f, %.1f) in %d frames (+- %.1f px)%s",
                     vp["u"], vp["v"], vp["frames"], vp["spread_v_px"],
                     "" if "vehicles_pitch_rad" not in vp else
                     f"; the vehicles alone gave {pitch_words(vp['vehicles_pitch_rad'])}")
    return out


class StageTimer:
    """Milliseconds per frame of each named stage, over the frames of a run."""

    def __init__(self) -> None:
        self.ms: dict[str, list[float]] = {}

    def add(self, times_ms: dict[str, float]) -> None:
        for k, v in times_ms.items():
            self.ms.setdefault(k, []).append(v)

    def medians(self) -> dict[str, float]:
        return {k: float(np.median(v)) for k, v in self.ms.items()}


class CaptureSession:
    """One capture run in stages: :meth:`calibrate` (the camera over the road), :meth:`step` for each
    frame (perception, ego-motion, tracking, best texture views), :meth:`finish` (tracks, scene,
    timings, quality). :func:`capture` runs them over a whole stream."""

    def __init__(self, reader: FrameReader, cam: CameraIntrinsics, cfg: CaptureConfig, rerun_logger=None,
                 labels=None, perceiver: Perceiver | None = None) -> None:
        from tracking.tracker import Tracker

        self.reader, self.cam, self.cfg, self.rerun_logger = reader, cam, cfg, rerun_logger
        self.perceiver = perceiver if perceiver is not None else Perceiver(cfg.perceive, labels=labels)
        self.tracker = Tracker(cfg.tracker)
        self.timer = StageTimer()
        self.textures: dict[int, object] = {}  # record key -> fused texture of an ended track
        self.dims_by_track: dict[int, np.ndarray] = {}
        self.n_prior = self.n_fits = self.n_searched = 0
        self.poses: list[np.ndarray] = []
        self.indices: list[int] = []
        self.times: list[float] = []
        self.seen, self.seen_cam = [], cam  # confident detections and masks of every frame, for the quality figures
        self.horizon_every = max(1, len(reader) // 12)
        self.horizon_vps = []  # (frame index, the road's vanishing point) of sampled frames: the horizon check
        self.ego = self.views = None
        self.ground_info: dict = {}

    def calibrate(self, frames) -> list:
        """Camera height, pitch and roll over the road (given, or estimated from the first frames of
        ``frames``); sets up the ground plane, ego-motion and texture views. Returns the frames it
        consumed, with their detection and dense results, for :meth:`step` to reuse."""
        from core.road import camera_pose, ground_plane
        from tracking.ego_motion import EgoMotion

        cfg = self.cfg
        buffered = []
        t_cal = time.perf_counter()
        est, n_obs, vp = None, 0, None
        if cfg.camera.estimated:
            est, buffered, n_obs, vp = estimate_camera_ground(self.perceiver, frames, cfg)
        self.ground_info = resolve_camera_ground(cfg, est, n_obs, len(buffered), vp)
        self.ground_info["calibration_ms"] = (time.perf_counter() - t_cal) * 1e3 if buffered else 0.0
        h, pitch, roll = (self.ground_info[k] for k in ("height_m", "pitch_rad", "roll_rad"))
        self.plane = ground_plane(h, pitch, roll)
        self.T_wc = camera_pose(h, pitch, roll)
        if cfg.camera_motion == "estimate":
            self.ego = EgoMotion(self.cam, h, pitch)
            # EgoMotion knows height and pitch only; give it the rolled start pose and ground normal too.
            self.ego.T_world_from_cam = self.T_wc.copy()
            self.ego.n_down_cam = -self.T_wc[2, :3].copy()
        if cfg.perceive.texture and cfg.texture_views is not None and self.perceiver.texturer is not None:
            from scenes.best_views import BestViews

            self.views = BestViews(cfg.texture_views, self.perceiver.model.template)
        return buffered

    def step(self, frame, dense=None, dtimes=None) -> None:
        """One frame through perception, ego-motion, tracking and the texture views (``dense``,
        ``dtimes``: its detection and dense results where :meth:`calibrate` already made them)."""
        from perceive.dense_maps import instance_map_from_dense
        from scenes.horizon import road_segments, vanishing_point
        from scenes.quality import frame_detections
        from tracking.ego_motion import vehicle_box_mask
        from tracking.types import observations_from_perception

        t0 = time.perf_counter()
        # A calibration frame's detection and dense results are reused; its frame time still counts them.
        reused_ms = 0.0 if dense is None else dtimes.get("detect", 0.0) + dtimes.get("dense", 0.0)
        if dense is None:
            dense, dtimes = self.perceiver.detect_dense(frame)
        if self.cfg.track_search and self.perceiver.detector.name != "gt":
            dense = list(dense) + self._search_missed(frame, dense)
        self.seen.append(frame_detections(frame.index, dense))
        self.seen_cam = frame.camera
        if len(self.indices) % self.horizon_every == 0:
            self.horizon_vps.append((frame.index, vanishing_point(road_segments(np.asarray(frame.image)),
                                                                  frame.camera.size)))
        priors = self._track_priors(frame, dense) if self.cfg.track_priors else None
        res = self.perceiver.fit_dense(frame, list(dense), self.plane, priors,
                                       texture=self.cfg.perceive.texture and self.cfg.texture_views is None,
                                       times=dtimes)
        t_ego = time.perf_counter()
        inst = (instance_map_from_dense(list(res.dense), frame.camera)
                if (self.ego is not None or self.views) else None)
        if self.ego is not None:
            # Every detection box (grown) is kept from the odometry, not only the reconstructed masks:
            # a detected but unreconstructed, or a moving, vehicle would otherwise feed it.
            boxes = [d.detection.box_xyxy for d in dense] + [d.detection.box_xyxy for d in res.dense]
            self.T_wc = self.ego.update(np.asarray(frame.image),
                                        (inst > 0) | vehicle_box_mask(inst.shape, boxes, self.ego.cfg.box_dilate))
        T_wc = self.T_wc
        res = dataclasses.replace(res, perception=dataclasses.replace(res.perception, T_world_from_cam=T_wc))
        self.poses.append(T_wc)
        t1 = time.perf_counter()
        states = self.tracker.update(observations_from_perception(res.perception, T_wc), frame.index, frame.time_s)
        t2 = time.perf_counter()
        fits = [v.fit for v in res.perception.vehicles]
        self.n_fits += len(fits)
        for st in states:
            if st.observation_index is not None:
                self.dims_by_track[st.track_id] = np.asarray(fits[st.observation_index].dimensions_lwh, np.float64)
        tex_ms = self._offer_views(frame, fits, inst) if self.views is not None else res.timings_ms.get("texture", 0.0)
        t3 = time.perf_counter()
        self.timer.add({**res.timings_ms, "texture": tex_ms, "ego_motion": (t1 - t_ego) * 1e3,
                        "track": (t2 - t1) * 1e3, "frame": (t3 - t0) * 1e3 + reused_ms})
        self.indices.append(frame.index)
        self.times.append(frame.time_s)
        if self.rerun_logger is not None:
            self.rerun_logger.log_frame(frame, res, states, T_wc)

    def _predicted(self, frame) -> tuple[list, list, list]:
        """The confirmed tracks predicted to this frame, in the predicted camera frame: their poses
        (camera <- vehicle), last fitted dimensions and position sigmas (metres)."""
        from core.geometry import invert_T
        from scenes.track_priors import predicted_camera_pose

        T_pred = predicted_camera_pose(self.poses) if self.ego is not None else self.T_wc
        states = [s for s in self.tracker.predict(frame.index, frame.time_s) if s.track_id in self.dims_by_track]
        if not states or T_pred is None:
            return [], [], []
        T_cw = invert_T(T_pred)
        return ([T_cw @ s.T_world_from_vehicle for s in states], [self.dims_by_track[s.track_id] for s in states],
                [max(0.5, 2.0 * s.position_std) for s in states])

    def _search_missed(self, frame, dense) -> list:
        """Dense results of the vehicles found by the track-guided search where a track predicts one
        that no detection overlaps."""
        from perceive.detect.search import search_predicted
        from scenes.track_priors import projected_box

        poses, dims, _ = self._predicted(frame)
        boxes = [b for b in (projected_box(T, d, frame.camera) for T, d in zip(poses, dims)) if b is not None]
        p = self.perceiver
        found = search_predicted(np.asarray(frame.image), boxes, p.detector, [d.detection for d in dense],
                                 dense_head=p.dense_head)
        self.n_searched += len(found)
        extra = p.dense_head.predict(np.asarray(frame.image), found) if found else []
        return [d for d in extra if int(d.mask.sum()) >= p.cfg.min_mask_cells]

    def _track_priors(self, frame, dense):
        """Pose priors of the detections that match a confirmed track's predicted box (or None)."""
        from scenes.track_priors import match_priors

        poses, dims, sigmas = self._predicted(frame)
        if not (poses and dense):
            return None
        priors = match_priors(poses, dims, sigmas, [d.box_xyxy for d in dense], frame.camera)
        self.n_prior += sum(p is not None for p in priors)
        return priors

    def _offer_views(self, frame, fits, inst) -> float:
        """Offer this frame's observed tracks to the best views; texture the tracks that ended.
        Returns the texture milliseconds spent."""
        views, records = self.views, self.tracker.records
        before = views.texture_ms
        cands = [(r.key, r.history[-1].observation_index) for r in records
                 if r.alive and r.history[-1].frame_index == frame.index and r.history[-1].observation is not None]
        if cands:
            views.offer_frame(np.asarray(frame.image), frame.camera, fits, inst, cands, frame.index)
        # Tracks that ended: complete their texture now and free their views (bounded memory).
        live = {r.key for r in records if r.alive}
        confirmed = {r.key for r in records if r.confirmed}
        for key in views.pending():
            if key not in live:
                if key in confirmed:
                    self.textures[key] = views.texture(key)
                else:
                    views.drop(key)
        return views.texture_ms - before

    def finish(self) -> CaptureResult:
        """Tracks from the tracker's history, the scene, per-stage timings and the quality figures."""
        from perceive.texture import fuse_textures
        from scenes.horizon import horizon_check
        from scenes.quality import quality_figures
        from tracking.finalize import finalize

        if not self.indices:
            from core.errors import InputError

            raise InputError(f"{self.reader.path}: no frame could be used")
        views = self.views
        tracks = finalize(self.tracker, self.perceiver.model.mesh, fuse_textures)
        tail_ms = 0.0
        if views is not None:
            before = views.texture_ms
            by_key = {r.key: r for r in self.tracker.confirmed}
            for key in views.pending():
                if key in by_key:
                    self.textures[key] = views.texture(key)
            tail_ms = views.texture_ms - before
            tex_by_id = {by_key[k].track_id: t for k, t in self.textures.items() if k in by_key}
            tracks = tuple(dataclasses.replace(t, texture=tex_by_id.get(t.track_id, t.texture)) for t in tracks)
        scene = TrafficScene(fps=self.reader.info.fps, frame_indices=np.asarray(self.indices), camera=self.cam,
                             T_world_from_cam=np.stack(self.poses), tracks=tracks, source=str(self.reader.path))
        if self.rerun_logger is not None:
            self.rerun_logger.log_tracks(scene)
        med = self.timer.medians()
        stats = {"fits_from_track_prior": self.n_prior, "fits": self.n_fits,
                 "found_by_track_search": self.n_searched}
        if views is not None:
            # Texture work happens when tracks end, not every frame: report its mean per frame.
            med["texture"] = float((np.sum(self.timer.ms["texture"]) + tail_ms) / len(self.indices))
            stats.update(texture_views_per_track=self.cfg.texture_views, textured_views=views.textured_views,
                         texture_completions=views.completions, texture_total_ms=views.texture_ms)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        t_q = time.perf_counter()
        quality = quality_figures(scene, self.seen, self.seen_cam)
        quality["horizon"] = horizon_check(scene, self.horizon_vps, self.seen_cam)
        quality["ms"] = (time.perf_counter() - t_q) * 1e3
        return CaptureResult(scene=scene, frames=len(self.indices), timings_ms=med, peak_rss_mb=peak,
                             quality=quality, camera_ground=self.ground_info, stats=stats)


def capture(reader: FrameReader, cam: CameraIntrinsics, cfg: CaptureConfig, rerun_logger=None,
            labels=None, perceiver: Perceiver | None = None) -> CaptureResult:
    """Run perception and tracking over a stream and build the traffic scene. ``perceiver``: an
    already loaded one for ``cfg.perceive`` (and ``labels``), reused across videos by batch workers;
    it keeps no state between frames or videos."""
    import itertools

    session = CaptureSession(reader, cam, cfg, rerun_logger, labels, perceiver)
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
               "confidence": t.confidence} for t in result.scene.tracks]
    rep = {"frames": result.frames, "fps": result.scene.fps, "tracks": tracks,
           "timings_ms_per_frame_median": result.timings_ms, "peak_rss_mb": result.peak_rss_mb,
           "camera_ground": result.camera_ground, "stats": result.stats, "quality": result.quality,
           "python": platform.python_version(), "versions": versions, "hashes": hashes,
           "resolved": resolved_config(cfg), "presets": presets, "arguments": args}
    return json.dumps(rep, indent=2, default=str) + "\n"


def write_report(path, *a, **k) -> None:
    write_text_atomic(path, report_json(*a, **k))
