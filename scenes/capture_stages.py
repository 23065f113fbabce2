"""The stages of a capture, each with typed inputs and outputs, and the observers of a run.

    calibrate  frames -> :class:`Calibration` (camera height, pitch, roll over the road; ground plane)
    perceive   frame -> :class:`perceive.pipeline.FrameResult` (:class:`PerceiveStage`)
    motion     frame, detections -> T_world_from_cam (4, 4) (:class:`CameraMotionStage`)
    track      frame perception, pose -> track states (:class:`TrackStage`); each finished track frozen,
               refitted and textured (:class:`scenes.finished_tracks.FinishedTracks`)
    texture    best views of each track -> fused textures (:class:`TextureStage`)
    refine     every track, :class:`RefineContext` -> tracks (:data:`RefineFn`; default :func:`identity_refine`)
    export     scene -> files (:func:`scenes.capture_run.write_outputs`: it needs the job's paths)

The lanes seen in the video (:class:`LaneObserver`, :mod:`perceive.lanes`) are gathered beside the
stages, like the quality evidence, and go into the scene for its road.

:class:`scenes.capture.CaptureSession` chains them; side concerns (timing, quality evidence, rerun
logging) are :class:`CaptureObserver` objects it calls once per frame and once at the end, never code
inside a stage.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from core.log import get_logger
from core.types import CameraIntrinsics, Frame, GroundPlane, Track, TrafficScene
from perceive.config import DEFAULT_CAMERA_HEIGHT_M
from scenes.config import CaptureConfig
from tracking.config import EGO_DEFAULT, EgoMotionConfig

if TYPE_CHECKING:  # the stages are light to import: the command line checks its input before any model loads
    from perceive.pipeline import FrameResult, Perceiver

log = get_logger(__name__)


@dataclass(frozen=True)
class Calibration:
    """Output of the calibrate stage: the camera over the road for the whole run."""

    ground: dict
    """Height (m), pitch and roll (rad) used, where each came from, the estimate with its uncertainty
    and ``calibration_ms`` (report.json's ``camera_ground``)."""
    plane: GroundPlane
    """The road plane in the first camera's frame."""
    T_world_from_cam: np.ndarray
    """(4, 4) pose of the first camera in the world frame (on the ground below it, Z up)."""
    buffered: tuple = ()
    """The frames the estimate consumed, each (Frame, dense results, their timings in ms), for the
    per-frame stages to reuse rather than detect again."""


def estimate_camera_ground(perceiver: Perceiver, frames, cfg: CaptureConfig, frame_ids=None):
    """Calibration pass: fit the first ``cfg.calibration_frames`` frames without the ground prior and
    estimate the ground plane from the vehicles. Returns (estimate or None, the consumed frames with
    their dense results, for reuse by the main pass)."""
    from perceive.detect import GtBoxes
    from perceive.fitting.ground import estimate_ground, observations_from_fits

    buffered, obs = [], []
    est = None
    cam = cfg.camera
    chain = _BoxChain()
    # The anchored road point (perceive.fitting.ground.anchored_contact) trusts the detection box's bottom
    # row: right for exact boxes, but a learned detector's box bottom is looser than the fitted vehicle's
    # own bottom (measured with the shipped detector: KITTI frames, pooled height error +0.5% from the
    # fitted bottom centre against -3.2% anchored; the demo clip -1.2% against -8%).
    exact_boxes = isinstance(cfg.perceive.detect, GtBoxes)

    def confident(e) -> bool:
        return e is not None and e.height_std_m <= cfg.calibration_target_std_m

    for frame in frames:
        dense, times = perceiver.detect_dense(frame)
        buffered.append((frame, dense, times))
        res = perceiver.fit_dense(frame, dense, ground=None, texture=False)
        fits = [v.fit for v in res.perception.vehicles]
        obs += observations_from_fits(fits, frame.index, camera=frame.camera if exact_boxes else None,
                                      vehicle_ids=chain.ids(fits))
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


class _BoxChain:
    """Which vehicle each fit of the calibration frames is: boxes overlapping the previous frame's
    (IoU >= ``min_iou``, one-to-one) keep its vehicle's number, the others get new ones. Calibration
    runs before the tracker; these numbers only tie one vehicle's frames to one size factor in
    :func:`perceive.fitting.ground.estimate_ground` (a wrong link costs one factor, not a track)."""

    def __init__(self, min_iou: float = 0.5) -> None:
        self.min_iou = min_iou
        self.boxes = np.zeros((0, 4))
        self.numbers: list[int] = []
        self.next = 0

    def ids(self, fits: list) -> list[int]:
        from core.geometry import box_iou
        from scenes.scene_math import gated_matches

        boxes = np.array([f.detection.box_xyxy if f.detection is not None else np.full(4, np.nan) for f in fits],
                         np.float64).reshape(-1, 4)
        out = [-1] * len(fits)
        if len(boxes) and len(self.boxes):
            iou = np.nan_to_num(box_iou(boxes, self.boxes))
            for i, j in gated_matches(1.0 - iou, iou >= self.min_iou):
                out[i] = self.numbers[j]
        for i in range(len(out)):
            if out[i] < 0:
                out[i], self.next = self.next, self.next + 1
        self.boxes, self.numbers = boxes, out
        return out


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


def calibrate(perceiver: Perceiver, frames: Iterable[Frame], cfg: CaptureConfig) -> Calibration:
    """The calibrate stage: the camera height, pitch and roll given in ``cfg.camera``, or estimated from
    the vehicles (and the road's vanishing point) in the first frames of ``frames``."""
    from core.road import camera_pose, ground_plane

    buffered = []
    t_cal = time.perf_counter()
    est, n_obs, vp = None, 0, None
    if cfg.camera.estimated:
        est, buffered, n_obs, vp = estimate_camera_ground(perceiver, frames, cfg)
    ground = resolve_camera_ground(cfg, est, n_obs, len(buffered), vp)
    ground["calibration_ms"] = (time.perf_counter() - t_cal) * 1e3 if buffered else 0.0
    h, pitch, roll = (ground[k] for k in ("height_m", "pitch_rad", "roll_rad"))
    return Calibration(ground=ground, plane=ground_plane(h, pitch, roll), T_world_from_cam=camera_pose(h, pitch, roll),
                       buffered=tuple(buffered))


class PerceiveStage:
    """Single-frame perception: detection and dense results, then the fit of each vehicle on the road
    (with track priors where given)."""

    def __init__(self, perceiver: Perceiver, cfg: CaptureConfig) -> None:
        self.perceiver = perceiver
        # Per-frame texture only where the best-views texture stage is off.
        self.texture = cfg.perceive.texture and cfg.texture_views is None
        self.n_searched = 0
        """Vehicles found so far by the track-guided search."""

    def detect(self, frame: Frame) -> tuple[list, dict]:
        """(dense results of every detection, their timings in ms)."""
        return self.perceiver.detect_dense(frame)

    def search(self, frame: Frame, dense: list, predicted_boxes: list) -> list:
        """``dense`` plus the dense results of the vehicles the track-guided search finds where a
        predicted box (image pixels) has no detection (:func:`perceive.detect.search.search_predicted`).
        The ``gt`` detector's boxes are the labels: nothing to search."""
        from perceive.detect.search import search_predicted

        p = self.perceiver
        if not predicted_boxes or p.detector.name == "gt":
            return list(dense)
        image = np.asarray(frame.image)
        found = search_predicted(image, predicted_boxes, p.detector, [d.detection for d in dense],
                                 dense_head=p.dense_head)
        extra = [d for d in (p.dense_head.predict(image, found) if found else [])
                 if int(d.mask.sum()) >= p.cfg.min_mask_cells]
        self.n_searched += len(extra)
        return list(dense) + extra

    def fit(self, frame: Frame, dense: list, plane: GroundPlane, priors, times: dict) -> FrameResult:
        """The vehicles of ``dense`` fitted on ``plane`` (``priors``: per detection, or None)."""
        return self.perceiver.fit_dense(frame, list(dense), plane, priors, texture=self.texture, times=times)


class CameraMotionStage:
    """The camera pose of each frame: the calibrated one throughout for a static camera, visual
    odometry on the background (:class:`tracking.ego_motion.EgoMotion`) otherwise."""

    def __init__(self, cam: CameraIntrinsics, calibration: Calibration, camera_motion: str,
                 ego: EgoMotionConfig = EGO_DEFAULT) -> None:
        from tracking.ego_motion import EgoMotion

        self.T_wc = calibration.T_world_from_cam
        g = calibration.ground
        self.ego = (EgoMotion(cam, g["height_m"], g["pitch_rad"], cfg=ego, T_world_from_cam=self.T_wc)
                    if camera_motion == "estimate" else None)
        self.poses: list[np.ndarray] = []
        """T_world_from_cam (4, 4) of every frame so far."""

    @property
    def moving(self) -> bool:
        """Whether the pose is estimated per frame (the odometry then needs the vehicle masks)."""
        return self.ego is not None

    def predicted(self) -> np.ndarray | None:
        """The next frame's pose as predicted from the poses so far (constant velocity)."""
        from scenes.track_priors import predicted_camera_pose

        return predicted_camera_pose(self.poses) if self.ego is not None else self.T_wc

    def update(self, frame: Frame, inst: np.ndarray | None, boxes: list) -> np.ndarray:
        """This frame's T_world_from_cam (4, 4). ``inst``: (H, W) instance map of the reconstructed
        vehicles, ``boxes``: every detection box (x0, y0, x1, y1) px; both kept out of the odometry."""
        from tracking.ego_motion import vehicle_box_mask

        if self.ego is not None:
            # Every detection box (grown) is kept from the odometry, not only the reconstructed masks:
            # a detected but unreconstructed, or a moving, vehicle would otherwise feed it.
            self.T_wc = self.ego.update(np.asarray(frame.image),
                                        (inst > 0) | vehicle_box_mask(inst.shape, boxes, self.ego.cfg.box_dilate),
                                        time_s=frame.time_s)
        self.poses.append(self.T_wc)
        return self.T_wc


class TrackStage:
    """Multi-object tracking in the world frame (SORT-like ``update(observations) -> states``), with
    the last fitted dimensions of each track for the pose priors of the next frames."""

    def __init__(self, cfg: CaptureConfig) -> None:
        from tracking.tracker import Tracker

        self.tracker = Tracker(cfg.tracker)
        self.dims_by_track: dict[int, np.ndarray] = {}
        self.n_prior = 0
        """Detections fitted from a track's predicted pose so far."""

    def priors(self, frame: Frame, dense: list, T_pred: np.ndarray | None):
        """Pose priors of the detections that match a confirmed track's predicted box (or None).
        ``T_pred``: the predicted camera pose (4, 4) of this frame."""
        from core.geometry import invert_T
        from scenes.track_priors import match_priors

        states = [s for s in self.tracker.predict(frame.index, frame.time_s) if s.track_id in self.dims_by_track]
        if not (states and dense and T_pred is not None):
            return None
        T_cw = invert_T(T_pred)
        priors = match_priors([T_cw @ s.T_world_from_vehicle for s in states],
                              [self.dims_by_track[s.track_id] for s in states],
                              [max(0.5, 2.0 * s.position_std) for s in states],
                              [d.box_xyxy for d in dense], frame.camera)
        self.n_prior += sum(p is not None for p in priors)
        return priors

    def predicted_boxes(self, frame: Frame, T_pred: np.ndarray | None) -> list[np.ndarray]:
        """(4,) image boxes (x1, y1, x2, y2) px of the confirmed tracks predicted to this frame (their
        last fitted 3D boxes seen from the predicted camera pose ``T_pred``), those in view."""
        from core.geometry import invert_T
        from scenes.track_priors import projected_box

        states = [s for s in self.tracker.predict(frame.index, frame.time_s) if s.track_id in self.dims_by_track]
        if not states or T_pred is None:
            return []
        T_cw = invert_T(T_pred)
        boxes = (projected_box(T_cw @ s.T_world_from_vehicle, self.dims_by_track[s.track_id], frame.camera)
                 for s in states)
        return [b for b in boxes if b is not None]

    def update(self, result: FrameResult, frame: Frame, T_wc: np.ndarray) -> tuple:
        """Track states after this frame's perception (``result``, posed at ``T_wc``)."""
        from tracking.types import observations_from_perception

        states = self.tracker.update(observations_from_perception(result.perception, T_wc), frame.index, frame.time_s)
        fits = [v.fit for v in result.perception.vehicles]
        for st in states:
            if st.observation_index is not None:
                self.dims_by_track[st.track_id] = np.asarray(fits[st.observation_index].dimensions_lwh, np.float64)
        return tuple(states)


class TextureStage:
    """Texture of each track from its ``n`` best views (:class:`scenes.best_views.BestViews`), fused
    when the track ends (bounded memory)."""

    def __init__(self, n_views: int, template) -> None:
        from scenes.best_views import BestViews

        self.views = BestViews(n_views, template)
        self.n_views = n_views
        self.textures: dict[int, object] = {}
        """Tracker record key -> fused texture of an ended track."""

    def offer(self, frame: Frame, fits: list, inst: np.ndarray, records) -> float:
        """Offer this frame's observed tracks as views; texture the tracks that ended. Returns the
        texture milliseconds spent."""
        views = self.views
        before = views.texture_ms
        cands = [(r.key, r.history[-1].observation_index) for r in records
                 if r.alive and r.history[-1].frame_index == frame.index and r.history[-1].observation is not None]
        if cands:
            views.offer_frame(np.asarray(frame.image), frame.camera, fits, inst, cands, frame.index)
        live = {r.key for r in records if r.alive}
        confirmed = {r.key for r in records if r.confirmed}
        for key in views.pending():
            if key not in live:
                if key in confirmed:
                    self.textures[key] = views.texture(key)
                else:
                    views.drop(key)
        return views.texture_ms - before

    def attach(self, tracks: tuple[Track, ...], confirmed) -> tuple[tuple[Track, ...], float]:
        """``tracks`` with the textures of their records (``confirmed``: the tracker's confirmed
        records the tracks were made from), the views still pending fused now; the textures attached
        are forgotten here. Returns (tracks, milliseconds spent)."""
        import dataclasses

        views = self.views
        before = views.texture_ms
        by_key = {r.key: r for r in confirmed}
        for key in views.pending():
            if key in by_key:
                self.textures[key] = views.texture(key)
        tex_by_id = {by_key[k].track_id: self.textures.pop(k) for k in list(self.textures) if k in by_key}
        tracks = tuple(dataclasses.replace(t, texture=tex_by_id.get(t.track_id, t.texture)) for t in tracks)
        return tracks, views.texture_ms - before

    def stats(self) -> dict:
        """Counters for report.json's ``stats``."""
        v = self.views
        return {"texture_views_per_track": self.n_views, "textured_views": v.textured_views,
                "texture_completions": v.completions, "texture_total_ms": v.texture_ms,
                "texture_cpu_ms": v.texture_cpu_ms}


@dataclass(frozen=True)
class RefineContext:
    """What a refine stage may use besides the tracks: the capture's camera, its poses and the road."""

    camera: CameraIntrinsics
    frame_indices: np.ndarray
    """(N,) source frame index of each captured frame."""
    T_world_from_cam: np.ndarray
    """(N, 4, 4) camera pose of each captured frame in the world frame."""
    fps: float
    plane: GroundPlane
    """The road plane in the first camera's frame."""
    camera_ground: dict = field(default_factory=dict)
    """The calibration: height, pitch, roll, their sources and uncertainty."""


RefineFn = Callable[[tuple[Track, ...], RefineContext], tuple[Track, ...]]
"""The refine stage: every track of the capture (tracked, refitted, textured: each of these happens
as the track finishes, :mod:`scenes.finished_tracks`) -> tracks before the export check and export.
A scene-wide step that needs all tracks at once plugs in here."""


def identity_refine(tracks: tuple[Track, ...], context: RefineContext) -> tuple[Track, ...]:
    """The default refine stage: the tracks as tracking left them."""
    return tracks


@dataclass(frozen=True)
class FrameOutcome:
    """What one frame went through, handed to every observer."""

    frame: Frame
    dense: tuple
    """Dense results of every detection of the frame (before fitting)."""
    result: FrameResult
    """Perception of the frame, posed at ``T_world_from_cam``."""
    states: tuple
    """Track states after this frame (:class:`tracking.tracker.TrackState`)."""
    T_world_from_cam: np.ndarray
    """(4, 4) camera pose of the frame."""
    timings_ms: dict
    """Milliseconds per stage for this frame (``frame``: the whole step)."""


class CaptureObserver(Protocol):
    """A side concern of a capture (timing, quality evidence, logging), called by the session."""

    def on_frame(self, outcome: FrameOutcome) -> None:
        """After each frame."""

    def on_finish(self, scene: TrafficScene) -> None:
        """Once, with the finished scene."""


class TimingObserver:
    """Milliseconds per frame of each named stage, over the frames of a run."""

    def __init__(self) -> None:
        self.ms: dict[str, list[float]] = {}

    def on_frame(self, outcome: FrameOutcome) -> None:
        """Record this frame's stage times."""
        for k, v in outcome.timings_ms.items():
            self.ms.setdefault(k, []).append(v)

    def on_finish(self, scene: TrafficScene) -> None:
        """Nothing to do at the end: :meth:`medians` summarises."""

    def medians(self) -> dict[str, float]:
        """Median milliseconds per frame of each stage."""
        return {k: float(np.median(v)) for k, v in self.ms.items()}


class QualityObserver:
    """Label-free quality evidence: confident detections of every frame and the road's vanishing point
    of sampled frames; at the end :attr:`figures` (:func:`scenes.quality.quality_figures` and the
    horizon check)."""

    def __init__(self, cam: CameraIntrinsics, horizon_every: int) -> None:
        self.seen, self.seen_cam = [], cam
        self.horizon_every = max(1, horizon_every)
        self.horizon_vps = []  # (frame index, the road's vanishing point)
        self.n = 0
        self.figures: dict = {}

    def on_frame(self, outcome: FrameOutcome) -> None:
        """Keep the frame's confident detections; sample the horizon every ``horizon_every`` frames."""
        from scenes.horizon import road_segments, vanishing_point
        from scenes.quality import frame_detections

        frame = outcome.frame
        self.seen.append(frame_detections(frame.index, list(outcome.dense)))
        self.seen_cam = frame.camera
        if self.n % self.horizon_every == 0:
            self.horizon_vps.append((frame.index, vanishing_point(road_segments(np.asarray(frame.image)),
                                                                  frame.camera.size)))
        self.n += 1

    def on_finish(self, scene: TrafficScene) -> None:
        """The quality figures of the finished scene."""
        from scenes.horizon import horizon_check
        from scenes.quality import quality_figures

        t_q = time.perf_counter()
        quality = quality_figures(scene, self.seen, self.seen_cam)
        quality["horizon"] = horizon_check(scene, self.horizon_vps, self.seen_cam)
        quality["ms"] = (time.perf_counter() - t_q) * 1e3
        self.figures = quality


class LaneObserver:
    """Lane-line evidence (:class:`perceive.lanes.LaneAccumulator`) of every ``every``-th frame, with
    every detection's box kept out; :meth:`estimate` at the end. Every frame is warped with the
    calibrated road plane, the first frame's (the camera rides rigidly over a flat road, so the plane
    in its frame holds while it drives and turns): lateral distances move about 14% per degree of
    the plane's pitch, and the odometry's per-frame pitch (0.1-0.2 degrees of noise on the dashcam
    clip) and z (a 7% drift on a synthetic clip) made the widths worse, not better."""

    def __init__(self, every: int = 2) -> None:
        from perceive.lanes import LaneAccumulator

        self.acc = LaneAccumulator()
        self.every = max(1, every)
        self.n = 0
        self.ms = 0.0
        """Milliseconds spent so far."""
        self.plane: GroundPlane | None = None
        """The road plane in the camera frame (the first frame's), set by the first frame."""

    def on_frame(self, outcome: FrameOutcome) -> None:
        """Examine the frame's road band (every ``every``-th frame)."""
        from core.road import ground_plane_from_pose

        if self.plane is None:
            self.plane = ground_plane_from_pose(np.asarray(outcome.T_world_from_cam))
        if self.n % self.every == 0:
            t0 = time.perf_counter()
            frame = outcome.frame
            self.acc.add(np.asarray(frame.image), frame.camera, self.plane, [d.detection.box_xyxy for d in outcome.dense])
            self.ms += (time.perf_counter() - t0) * 1e3
        self.n += 1

    def on_finish(self, scene: TrafficScene) -> None:
        """Nothing to do at the end: the session asks :meth:`estimate` before the scene is built."""

    def estimate(self):
        """The lanes seen (:class:`core.types.LaneEstimate`), or None where no lane lines were found;
        logged either way."""
        est = self.acc.estimate()
        if est is None:
            log.info("no lane lines found in %d frames: the road gets the default lane width", len(self.acc.profiles))
        else:
            log.info("lane lines: %.2f m lanes, %d left and %d right of the camera's, in %d of %d frames "
                     "(confidence %.2f)", est.width_m, est.lanes_left, est.lanes_right, est.frames_with_lines,
                     est.frames, est.confidence)
        return est


class RerunObserver:
    """Forwards a run to a rerun-style logger (``log_frame(frame, result, states, T_wc)``,
    ``log_tracks(scene)``, e.g. :class:`scenes.viz_rerun.RerunLogger`)."""

    def __init__(self, logger) -> None:
        self.logger = logger

    def on_frame(self, outcome: FrameOutcome) -> None:
        """Log the frame."""
        self.logger.log_frame(outcome.frame, outcome.result, list(outcome.states), outcome.T_world_from_cam)

    def on_finish(self, scene: TrafficScene) -> None:
        """Log the finished tracks."""
        self.logger.log_tracks(scene)
