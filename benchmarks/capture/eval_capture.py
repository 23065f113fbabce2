"""``permo eval capture``: the whole capture (perceive -> ego-motion -> tracking) scored against the
ground truth of a ``permo synth video`` clip: MOTA, IDF1 (py-motmetrics), HOTA, and the world-frame
trajectory error of vehicles near the camera.

What is compared, and how:

* **Prediction**: the captured scene's tracks as KITTI tracking rows in each frame's camera frame,
  placed with the capture's *own* camera poses (exactly what ``permo-capture --out x.txt`` writes).
* **Evaluated ground truth** ("care"): vehicles of the clip's labels within ``max_range`` (BEV
  distance in the camera's x-z plane), with a full 2D box at least 25 px tall (KITTI's minimum),
  truncation <= 0.5 and at least 20 % of their in-image pixels visible. The other labelled vehicles
  are ignore regions: per frame, predictions are assigned (one-to-one, as many pairs within the
  match threshold as possible, then the least BEV distance) to all labelled vehicles; one assigned
  to an ignored vehicle is dropped (neither hit nor false positive), and so is an unassigned one
  farther than ``max_range`` (outside the evaluated region). Everything else is scored by :func:`benchmarks.tracking.metrics.evaluate` (BEV centre distance,
  match within 2 m).
* **World-frame trajectory error**: the capture's world frame is on the ground below its first
  camera centre, the clip's ground-truth world is the simulator's. They are aligned by the first
  camera pose alone, ``T_gtworld_from_capworld = T_gt_world_from_cam[f0] @ inv(T_cap_world_from_cam[f0])``
  (no fitted similarity transform: a wrong scale, drift or heading of the ego-motion shows up in
  full). For every MOTA match whose ground truth is within ``max_range`` of the camera, the 3D
  distance between the track's world position (moved by that transform) and the true one enters
  the RMS. The same matches in the camera frame (``traj_rms_cam_m``) leave the ego-motion out; the
  per-frame fits before tracking (``fit_rms_cam_m``) leave the tracker out too, so the three numbers
  say where an error comes from.

The command line (``permo eval capture``) is :mod:`permo_cli.evaluation.capture`.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from core.errors import InputError
from core.fsio import user_cache_root
from core.log import get_logger

if TYPE_CHECKING:
    from scenes.config import CaptureConfig

log = get_logger(__name__)

MIN_BOX_HEIGHT_PX = 25.0
"""Evaluated vehicles have a full 2D box at least this tall (KITTI's moderate/hard minimum)."""
MAX_TRUNCATION = 0.5
"""Evaluated vehicles have at most this fraction of their box outside the image (KITTI hard)."""
MAX_OCCLUSION = 0.8
"""Evaluated vehicles have at least 1 - this of their in-image pixels visible."""


# --------------------------------------------------------------------------------------------
# Ground truth of a synthetic clip
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GtVehicle:
    """One labelled vehicle in one frame."""

    row: object
    """Its :class:`perceive.formats.kitti_tracking.KittiTrackingRow` (camera frame)."""
    world_xyz: np.ndarray
    """(3,) bottom centre in the clip's ground-truth world frame, metres."""
    care: bool
    """Evaluated (see the module docstring) rather than an ignore region."""


@dataclass(frozen=True)
class ClipTruth:
    clip: Path
    camera: object
    """:class:`core.types.CameraIntrinsics` of the clip."""
    height_m: float
    pitch_deg: float
    ego_motion: bool
    T_world_from_cam: np.ndarray
    """(N, 4, 4) ground-truth camera poses, one per frame."""
    vehicles: dict[int, list[GtVehicle]]
    """Frame index -> labelled vehicles."""


def load_clip_truth(clip: str | os.PathLike, max_range_m: float = 30.0) -> ClipTruth:
    """The ground truth of a ``permo synth video`` folder (manifest, poses.txt, labels/*.json)."""
    from core.types import CameraIntrinsics
    from perceive.formats.kitti_tracking import KittiTrackingRow, read_poses

    clip = Path(clip)
    try:
        man = json.loads((clip / "manifest.json").read_text())
        c = man["camera"]
        cam = CameraIntrinsics(fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"], width=c["width"], height=c["height"])
        if man.get("kind") != "video":
            raise KeyError("kind is not 'video'")
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise InputError(f"{clip} is not a `permo synth video` clip ({e})") from None
    poses = read_poses(clip / "poses.txt")
    label_files = sorted((clip / "labels").glob("*.json"))
    if not label_files or not (clip / "video.mp4").is_file():
        raise InputError(f"{clip}: no labels/*.json or video.mp4 (an unfinished clip? run `permo synth video` again)")
    vehicles: dict[int, list[GtVehicle]] = {}
    for lf in label_files:
        try:
            doc = json.loads(lf.read_text())
            f = int(doc["frame"])
            out = []
            for vj, tid in zip(doc["vehicles"], doc["track_ids"]):
                k = vj["kitti"]
                row = KittiTrackingRow(frame=f, track_id=int(tid), type=vj["kitti_type"],
                                       truncated=float(vj["truncation"]), occluded=int(k["occluded"]),
                                       alpha=float(k["alpha"]), bbox_xyxy=np.array(vj["box2d_full_xyxy"], float),
                                       dims_hwl=np.array(k["dimensions_hwl"], float),
                                       location=np.array(k["location"], float), rotation_y=float(k["rotation_y"]))
                box_h = float(vj["box2d_full_xyxy"][3] - vj["box2d_full_xyxy"][1])
                care = (math.hypot(row.location[0], row.location[2]) <= max_range_m and box_h >= MIN_BOX_HEIGHT_PX
                        and float(vj["truncation"]) <= MAX_TRUNCATION and float(vj["occlusion"]) <= MAX_OCCLUSION)
                out.append(GtVehicle(row, np.asarray(vj["T_world_from_vehicle"], float)[:3, 3], care))
        except (OSError, KeyError, ValueError, TypeError) as e:
            raise InputError(f"{lf}: not a synthetic label file ({e})") from None
        vehicles[f] = out
    if len(poses) < max(vehicles) + 1:
        raise InputError(f"{clip}/poses.txt has {len(poses)} poses for {max(vehicles) + 1} frames")
    return ClipTruth(clip, cam, float(c.get("height_m", 1.65)), float(c.get("pitch_deg", 0.0)),
                     bool(man.get("ego_motion", False)), poses, vehicles)


# --------------------------------------------------------------------------------------------
# Scoring a captured scene
# --------------------------------------------------------------------------------------------


def _bev(loc: np.ndarray) -> np.ndarray:
    return np.asarray(loc, float)[[0, 2]]


def split_predictions(truth: ClipTruth, pred_rows, threshold_m: float, max_range_m: float):
    """(care ground-truth rows, kept prediction rows, number of predictions dropped as ignored)."""
    from scenes.scene_math import gated_matches

    by_frame: dict[int, list] = {}
    for r in pred_rows:
        by_frame.setdefault(r.frame, []).append(r)
    gt_rows, kept, dropped = [], [], 0
    for f in sorted(set(truth.vehicles) | set(by_frame)):
        g = truth.vehicles.get(f, [])
        p = by_frame.get(f, [])
        gt_rows += [v.row for v in g if v.care]
        assigned = {}
        if g and p:
            d = np.linalg.norm(np.array([_bev(v.row.location) for v in g])[:, None]
                               - np.array([_bev(r.location) for r in p])[None], axis=2)
            for gi, pi in gated_matches(d, d <= threshold_m):
                assigned[pi] = g[gi]
        for pi, r in enumerate(p):
            v = assigned.get(pi)
            if (v is not None and not v.care) or (v is None and np.linalg.norm(_bev(r.location)) > max_range_m):
                dropped += 1
            else:
                kept.append(r)
    return gt_rows, kept, dropped


def _rms(e) -> float | None:
    e = np.asarray(e, float)
    return float(np.sqrt(np.mean(e ** 2))) if len(e) else None


def world_alignment(truth: ClipTruth, scene) -> np.ndarray:
    """(4, 4) ``T_gtworld_from_capworld`` from the first captured frame's camera poses (no fit)."""
    from core.geometry import invert_T

    f0 = int(scene.frame_indices[0])
    return truth.T_world_from_cam[f0] @ invert_T(scene.T_world_from_cam[0])


def score_capture(truth: ClipTruth, scene, fits_by_frame: dict[int, list[np.ndarray]] | None = None,
                  threshold_m: float = 2.0, max_range_m: float = 30.0,
                  inits_by_frame: dict[int, list[np.ndarray]] | None = None) -> dict:
    """Every number of ``permo eval capture`` for one captured scene (see the module docstring).

    ``fits_by_frame``: frame index -> per-frame fitted vehicle positions in the camera frame, (3,)
    each, before tracking (optional; gives ``fit_*``); ``inits_by_frame``: the same for the initial
    positions the fit started from (gives ``init_*``)."""
    from benchmarks.tracking.metrics import evaluate
    from scenes.kitti_tracking import kitti_rows

    pred = kitti_rows(scene)
    gt_rows, kept, dropped = split_predictions(truth, pred, threshold_m, max_range_m)
    if not gt_rows:
        raise InputError(f"{truth.clip}: no labelled vehicle within {max_range_m:g} m to evaluate")
    matches: list = []
    m = evaluate(gt_rows, kept, similarity="bev", threshold=threshold_m, max_range_m=max_range_m,
                 matches_out=matches)

    A = world_alignment(truth, scene)
    gt_world = {(f, v.row.track_id): v for f, vs in truth.vehicles.items() for v in vs}
    track_pos = {}
    for t in scene.tracks:
        for f, p in zip(t.frame_indices, t.translations):
            track_pos[(int(f), t.track_id)] = A[:3, :3] @ p + A[:3, 3]
    err_w, err_bev = [], []
    for f, gid, pid in matches:
        v = gt_world[(f, gid)]
        if np.linalg.norm(_bev(v.row.location)) > max_range_m:
            continue
        d = track_pos[(f, pid)] - v.world_xyz
        err_w.append(float(np.linalg.norm(d)))
        err_bev.append(float(np.linalg.norm(d[:2])))

    # Camera drift: capture's camera centres (aligned) against the true ones.
    cam_err = [float(np.linalg.norm((A @ T)[:3, 3] - truth.T_world_from_cam[int(f)][:3, 3]))
               for f, T in zip(scene.frame_indices, scene.T_world_from_cam)]
    out = {
        "frames": len(scene.frame_indices),
        "mota": m.mota, "idf1": m.idf1, "hota": m.hota, "deta": m.deta, "assa": m.assa, "loca": m.loca,
        "num_switches": m.num_switches, "num_false_positives": m.num_false_positives, "num_misses": m.num_misses,
        "num_gt": m.num_gt, "num_gt_tracks": m.num_gt_tracks, "num_pred_tracks": m.num_pred_tracks,
        "pred_rows_ignored": dropped,
        "traj_rms_world_m": _rms(err_w), "traj_median_world_m": float(np.median(err_w)) if err_w else None,
        "traj_rms_world_bev_m": _rms(err_bev), "traj_count": len(err_w),
        "traj_rms_cam_m": None if not math.isfinite(m.traj_rms_m) else m.traj_rms_m,
        "camera_rms_m": _rms(cam_err), "camera_final_m": cam_err[-1] if cam_err else None,
        "threshold_m": threshold_m, "max_range_m": max_range_m,
    }
    if fits_by_frame is not None:
        out.update(score_fits(truth, fits_by_frame, threshold_m))
    if inits_by_frame is not None:
        out.update({k.replace("fit_", "init_"): v for k, v in score_fits(truth, inits_by_frame, threshold_m).items()
                    if k != "fits_per_frame"})
    return out


def score_fits(truth: ClipTruth, fits_by_frame: dict[int, list[np.ndarray]], threshold_m: float) -> dict:
    """Per-frame fits (before tracking) against the evaluated vehicles, camera frame: recall within
    the match threshold, and the RMS position error of those matches."""
    from scenes.scene_math import gated_matches

    err, n_care, n_fit = [], 0, 0
    for f, vs in truth.vehicles.items():
        care = [v for v in vs if v.care]
        n_care += len(care)
        fits = fits_by_frame.get(f, [])
        n_fit += len(fits)
        if not care or not fits:
            continue
        g = np.array([v.row.location for v in care])
        p = np.array(fits)
        d = np.linalg.norm(g[:, None, [0, 2]] - p[None, :, [0, 2]], axis=2)
        for gi, pi in gated_matches(d, d <= threshold_m):
            err.append(float(np.linalg.norm(g[gi] - p[pi])))
    return {"fit_recall": len(err) / n_care if n_care else None, "fit_rms_cam_m": _rms(err),
            "fits_per_frame": n_fit / max(1, len(truth.vehicles))}


# --------------------------------------------------------------------------------------------
# Running a capture on a clip
# --------------------------------------------------------------------------------------------


class FitRecorder:
    """Stands in for the capture's rerun logger: keeps each frame's fitted positions (camera frame)
    and nothing else (no images), so evaluation can score the fits before tracking."""

    def __init__(self, keep_observations: bool = False) -> None:
        self.fits: dict[int, list[np.ndarray]] = {}
        self.inits: dict[int, list[np.ndarray]] = {}
        """The dense stage's initial positions (before the pose fit) of the same vehicles."""
        self.observations: list[tuple[int, float, np.ndarray, list]] | None = [] if keep_observations else None
        """With ``keep_observations``: (frame, time, T_world_from_cam, tracker observations) per frame,
        to re-run the tracker alone with other settings (:func:`retrack`)."""

    def log_frame(self, frame, res, states, T_wc) -> None:
        if self.observations is not None:
            from tracking.types import observations_from_perception

            self.observations.append((int(frame.index), float(frame.time_s), np.asarray(T_wc).copy(),
                                      observations_from_perception(res.perception, T_wc)))
        self.fits[int(frame.index)] = [np.asarray(v.fit.T_cam_from_vehicle)[:3, 3].copy()
                                       for v in res.perception.vehicles]
        self.inits[int(frame.index)] = [np.asarray(d.position_cam, float).copy() for d in res.dense
                                        if d.position_cam is not None]

    def log_tracks(self, scene) -> None:
        pass


def retrack(rec: FitRecorder, scene, config):
    """``scene`` with its tracks replaced by the tracker's on the recorded observations, run with
    ``config`` (:class:`tracking.config.TrackerConfig`): tunes the tracker without perceiving again
    (exact only where the capture does not feed tracks back into the fitting)."""
    import dataclasses

    from benchmarks.tracking.scenario import box_mesh
    from tracking.finalize import finalize
    from tracking.tracker import Tracker

    if rec.observations is None:
        raise ValueError("the recorder kept no observations (FitRecorder(keep_observations=True))")
    tr = Tracker(config)
    for f, t, _, obs in rec.observations:
        tr.update(obs, f, t)
    return dataclasses.replace(scene, tracks=finalize(tr, box_mesh))


def capture_clip(truth: ClipTruth, cfg: CaptureConfig, max_frames: int | None = None,
                 keep_observations: bool = False, labels: str | None = None, estimate_camera: bool = False):
    """Run :func:`scenes.capture.capture` with ``cfg`` on a clip's video with its intrinsics and camera
    height; returns (CaptureResult, FitRecorder). The camera of ``cfg`` is replaced by the clip's
    height (pitch held level, as the capture of the clip always was), or with ``estimate_camera`` left
    to the capture's calibration (height, pitch and roll estimated, as ``permo-capture`` does on a
    video without ``--camera-height``); the gt detector reads the clip's ``label_2`` boxes unless
    ``labels`` names others.

    The configuration of ``permo eval capture`` (:func:`permo_cli.evaluation.capture.capture_config_from_args`)
    has no metric size prior by default, as in ``permo eval fit``: the synthetic vehicles come from the
    CAD library, whose sizes the shape prior already holds, and the KITTI prior that ``permo-capture``
    uses on real video pulls them to real cars' sizes (about 1.6 m wide against up to 2.2 m here),
    which moves the fits closer by up to 2 m at 17 m."""
    import dataclasses

    from core.frames import FrameReader
    from perceive.config import CameraConfig
    from perceive.detect import GtBoxes
    from scenes.capture import capture

    reader = FrameReader(truth.clip / "video.mp4", max_frames=max_frames)
    w, h = reader.info.width, reader.info.height
    # H.264 needs even sizes: the encoder pads an odd side by one black row/column at the bottom/right,
    # which leaves the pixel coordinates (and so the intrinsics) unchanged.
    if not (w - truth.camera.width in (0, 1) and h - truth.camera.height in (0, 1)):
        raise InputError(f"{truth.clip}/video.mp4 is {w}x{h}, the labels are for "
                         f"{truth.camera.width}x{truth.camera.height}")
    cam = dataclasses.replace(truth.camera, width=w, height=h)
    camera = (CameraConfig(height_m=None, pitch_rad=None) if estimate_camera
              else CameraConfig(height_m=truth.height_m, pitch_rad=0.0))
    cfg = dataclasses.replace(cfg, camera=camera)
    rec = FitRecorder(keep_observations)
    if labels is None and isinstance(cfg.perceive.detect, GtBoxes):
        labels = str(truth.clip / "label_2")
    result = capture(reader, cam, cfg, rerun_logger=rec, labels=labels)
    return result, rec


def score_camera_height(truth: ClipTruth, camera_ground: dict) -> dict:
    """The camera height and pitch the capture used against the clip's rig: ``camera_height`` of the
    report (error in percent of the true height; the pitch in degrees, down positive)."""
    h = float(camera_ground["height_m"])
    est = camera_ground.get("estimate") or {}
    return {"truth_m": truth.height_m, "used_m": h, "source": camera_ground.get("height_source"),
            "error_m": h - truth.height_m, "error_pct": 100.0 * (h - truth.height_m) / truth.height_m,
            "std_m": est.get("height_std_m"), "pitch_deg": math.degrees(float(camera_ground["pitch_rad"])),
            "pitch_truth_deg": truth.pitch_deg, "pitch_source": camera_ground.get("pitch_source")}


def cached_synthetic_clip(frames: int, seed: int, ego_motion: bool, workers: int = 2) -> Path:
    """A ``permo synth video`` clip in the user cache, keyed by its parameters and the generator's
    source (made once; resumable)."""
    from synth import generator_fingerprint
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip

    d = user_cache_root() / "clips" / f"kitti_f{frames}_s{seed}_{'ego' if ego_motion else 'static'}_{generator_fingerprint()}"
    if not (d / "video.mp4").is_file():
        log.info("rendering synthetic clip into %s (once)", d)
        make_clip(d, VideoConfig(camera_rig("kitti"), seed, frames, 10.0, ego_motion), workers=workers)
    return d


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EvalCaptureJob:
    """``permo eval capture``: the clip, the capture's configuration and the scoring."""

    config: CaptureConfig
    """The capture (its camera is set from the clip)."""
    clip: str | None
    """A ``permo synth video`` folder; or ``synthetic``."""
    synthetic: bool
    """Render (once, cached) a clip of ``frames`` frames from ``seed``."""
    frames: int
    """Synthetic clip length."""
    seed: int
    """Synthetic clip seed."""
    ego_motion: bool
    """Synthetic clip: the camera drives along its lane."""
    max_frames: int | None
    """Capture only the first N frames."""
    detector: str
    """Detector name (recorded in the report)."""
    camera_motion: str
    """Recorded in the report."""
    fit: str
    """Fitting preset name (recorded)."""
    size_prior: str
    """Size prior name (recorded)."""
    tracker_preset: str
    """Tracker preset name (recorded)."""
    threshold: float
    """BEV match distance, metres."""
    max_range: float
    """Scored range, metres."""
    dump: str | None
    """Folder for gt.txt and pred.txt of what was scored."""
    camera_height: str = "truth"
    """``truth``: the clip's rig height and a level pitch are given to the capture; ``estimate``: the
    capture's calibration estimates them (and the report scores that estimate)."""


def run(job: EvalCaptureJob) -> dict:
    """``permo eval capture``: capture the clip of ``job`` with ``job.config`` (the camera: the clip's) and score it."""
    from benchmarks.lanes.eval_lanes import capture_lane_score

    if bool(job.clip) == bool(job.synthetic):
        raise InputError("give --clip DIR (a `permo synth video` folder) or --synthetic, not both" if job.clip
                         else "give --clip DIR (a `permo synth video` folder) or --synthetic")
    if job.threshold <= 0 or job.max_range <= 0:
        raise InputError("--threshold and --max-range must be positive")
    if job.max_frames is not None and job.max_frames < 2:
        raise InputError("--max-frames must be at least 2")
    if job.synthetic:
        if job.frames < 2:
            raise InputError("--frames must be at least 2")
        clip = cached_synthetic_clip(job.frames, job.seed, job.ego_motion)
    else:
        clip = Path(job.clip)
        if not clip.is_dir():
            raise InputError(f"--clip {clip} is not a folder")
    truth = load_clip_truth(clip, job.max_range)
    if job.camera_height not in ("truth", "estimate"):
        raise InputError(f"--camera-height must be truth or estimate, got {job.camera_height!r}")
    result, rec = capture_clip(truth, job.config, job.max_frames, estimate_camera=job.camera_height == "estimate")
    rep = score_capture(truth, result.scene, rec.fits, job.threshold, job.max_range, rec.inits)
    rep = {"clip": str(clip), "ego_motion": truth.ego_motion, "detector": job.detector,
           "camera_motion": job.camera_motion, "fit": job.fit, "size_prior": job.size_prior,
           "tracker_preset": job.tracker_preset, **rep,
           "ms_per_frame": result.timings_ms.get("frame"), "refit_ms_per_frame": result.timings_ms.get("refit"),
           "static_tracks": result.stats.get("static_tracks"), "label_free": result.quality,
           "camera_height": score_camera_height(truth, result.camera_ground),
           "lanes": capture_lane_score(clip, result.scene)}
    if job.dump:
        from perceive.formats.kitti_tracking import write_kitti_tracking
        from scenes.kitti_tracking import kitti_rows

        gt_rows, kept, _ = split_predictions(truth, kitti_rows(result.scene), job.threshold, job.max_range)
        d = Path(job.dump)
        d.mkdir(parents=True, exist_ok=True)
        write_kitti_tracking(d / "gt.txt", gt_rows)
        write_kitti_tracking(d / "pred.txt", kept)
    return rep


def _f(v, spec=".3f", unit="") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:{spec}}{unit}"


def format_report(rep: dict, job: EvalCaptureJob | None = None) -> str:
    return "\n".join([
        (f"{rep['clip']}: {rep['frames']} frames, {'moving' if rep['ego_motion'] else 'static'} camera, "
        f"detector {rep['detector']}, camera motion {rep['camera_motion']}"),
        (f"MOTA {_f(rep['mota'], '.4f')}  IDF1 {_f(rep['idf1'], '.4f')}  HOTA {_f(rep['hota'], '.4f')} "
        f"(DetA {_f(rep['deta'], '.4f')}, AssA {_f(rep['assa'], '.4f')})"),
        (f"ID switches {rep['num_switches']}  false positives {rep['num_false_positives']}  misses {rep['num_misses']}  "
        f"objects {rep['num_gt']}  GT tracks {rep['num_gt_tracks']}  predicted tracks {rep['num_pred_tracks']}"),
        (f"trajectory RMS within {rep['max_range_m']:g} m: world {_f(rep['traj_rms_world_m'], '.3f', ' m')} "
        f"(BEV {_f(rep['traj_rms_world_bev_m'], '.3f', ' m')}, {rep['traj_count']} matches), camera frame "
        f"{_f(rep['traj_rms_cam_m'], '.3f', ' m')}; per-frame fits {_f(rep.get('fit_rms_cam_m'), '.3f', ' m')} "
        f"(recall {_f(rep.get('fit_recall'), '.3f')}), their initial positions {_f(rep.get('init_rms_cam_m'), '.3f', ' m')} "
        f"(recall {_f(rep.get('init_recall'), '.3f')})"),
        (f"camera position error RMS {_f(rep['camera_rms_m'], '.3f', ' m')}, last frame "
        f"{_f(rep['camera_final_m'], '.3f', ' m')}"),
        *([] if not rep.get("camera_height") else [format_camera_height(rep["camera_height"])]),
        *([] if not rep.get("label_free") else [format_label_free(rep["label_free"])]),
    ])


def format_camera_height(c: dict) -> str:
    return (f"camera height {_f(c['used_m'], '.3f', ' m')} ({c['source']}; truth {_f(c['truth_m'], '.3f', ' m')}, "
            f"error {_f(c['error_pct'], '+.1f', ' %')}, +- {_f(c['std_m'], '.3f', ' m')}), pitch "
            f"{_f(c['pitch_deg'], '.2f', ' deg')} ({c['pitch_source']}; truth {_f(c['pitch_truth_deg'], '.2f', ' deg')})")


def format_label_free(q: dict) -> str:
    """The label-free plausibility figures of a capture (what any video gets), to read beside the
    supervised ones: a label-free figure that moves with them can be trusted where no labels are."""
    p = q.get("plausibility") or {}
    return (f"label-free: tracks within the motion bounds {_f(p.get('within_bounds_before'), '.2f')} as tracked, "
            f"{_f(p.get('within_bounds_after'), '.2f')} exported ({p.get('split', 0)} split, {p.get('dropped', 0)} "
            f"dropped); static vehicles' median world spread {_f(p.get('static_spread_median_m'), '.2f', ' m')} "
            f"({p.get('static_tracks', 0)} static); {_f(q.get('tracks_per_vehicle'), '.2f')} tracks per vehicle seen; "
            f"re-projection IoU {_f(q.get('reprojection_iou'), '.3f')}; coverage {_f(q.get('coverage'), '.3f')}")
