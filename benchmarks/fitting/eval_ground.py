"""``permo eval ground``: the camera height and pitch estimated from the vehicles of KITTI object frames
against each frame's LiDAR road plane (``planes/*.txt``).

Every frame is detected, run through the dense head and fitted without the ground prior, as the
calibrate stage of ``permo-capture`` does (:func:`scenes.capture_stages.estimate_camera_ground`);
the vehicles' road points (:func:`perceive.fitting.ground.observations_from_fits`) are then scored
three ways:

* **pooled**: one estimate over all frames (the frames are of one rig, as the frames of a clip are),
  height, pitch and roll free, against the mean of the frames' plane heights;
* **per vehicle**: each road point's height over its own frame's true plane (``-n . p``, the true
  normal n) over that plane's distance, i.e. the factor by which this one vehicle would scale the
  camera height; the median and the spread (median absolute deviation) of these factors;
* **per frame**: the height from one frame alone along the plane's normal (the median of its road
  points' ``-n . p``; frames with at least one vehicle), against that frame's plane.

The truth is KITTI's own road plane fitted to the LiDAR points of the frame (it varies from 1.47 to
1.76 m over the ten frames of the test data: the road is not flat), not the rig's nominal 1.65 m.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.log import get_logger, progress

log = get_logger(__name__)


@dataclass(frozen=True)
class EvalGroundJob:
    """``permo eval ground``: the KITTI folder, the perception and the road point used."""

    kitti: str
    """A KITTI object folder (``training/`` or its parent) with image_2, calib, label_2 and planes."""
    detector: str = "ssd-mobilenet"
    """Detector name; ``gt`` reads the folder's label_2 boxes."""
    size_prior: str = "kitti"
    """Metric size prior of the fits: ``kitti`` (what permo-capture uses on real video), ``model`` or ``none``."""
    contact: str = "anchored"
    """Road point of a vehicle: ``anchored`` (on the box's bottom row, the default of the capture) or
    ``centre`` (the fitted box's bottom centre, the earlier estimate)."""


def _frame_truth(root: Path, name: str) -> tuple[np.ndarray, float]:
    """(normal (3,), height m) of one frame's LiDAR road plane in the camera-2 frame."""
    from benchmarks.fitting.ablation import read_kitti_plane
    from core.camera import load_kitti_calib

    offset = load_kitti_calib(root / "calib" / f"{name}.txt").t_cam2_from_rect
    n, d = read_kitti_plane(root / "planes" / f"{name}.txt", offset)
    return np.asarray(n, np.float64), float(d)


def collect(job: EvalGroundJob) -> tuple[list, dict[int, tuple[np.ndarray, float]], list[str]]:
    """(road observations of every frame, frame number -> true plane (normal, height), frame names)."""
    from benchmarks.fitting.ablation import check_kitti_root, load_kitti_frames
    from perceive.config import NetworkConfig, PerceiveConfig
    from perceive.detect import detect_settings
    from perceive.fitting.config import fit_config
    from perceive.fitting.ground import observations_from_fits
    from perceive.pipeline import Perceiver

    root, names = check_kitti_root(Path(job.kitti), planes=True)
    size = None if job.size_prior == "none" else job.size_prior
    pcfg = PerceiveConfig(detect=detect_settings(job.detector), fit=fit_config("lm", size),
                          network=NetworkConfig(), texture=False)
    perceiver = Perceiver(pcfg, labels=str(root / "label_2") if job.detector == "gt" else None)
    frames = load_kitti_frames(root, names, perceiver)
    obs, truth = [], {}
    for k, f in enumerate(progress(frames, desc="fit", unit="frame")):
        truth[k] = _frame_truth(root, f.name)
        res = perceiver.fit_dense(f.frame, list(f.dense), ground=None, texture=False)
        camera = f.frame.camera if job.contact == "anchored" else None
        obs += observations_from_fits([v.fit for v in res.perception.vehicles], k, camera=camera)
    return obs, truth, names


def score(obs: list, truth: dict[int, tuple[np.ndarray, float]]) -> dict:
    """The pooled, per-vehicle and per-frame figures of the module docstring."""
    from perceive.fitting.ground import estimate_ground

    ratios = np.array([float(-truth[o.frame_index][0] @ o.contact_m) / truth[o.frame_index][1] for o in obs])
    true_h = float(np.mean([d for _, d in truth.values()]))
    pooled = estimate_ground(obs)
    per_frame = []
    for k, (n, d) in sorted(truth.items()):
        # Along the plane's own normal, the height is each road point's -n . p: their median.
        h = [float(-n @ o.contact_m) for o in obs if o.frame_index == k]
        est = float(np.median(h)) if h else None
        per_frame.append({"frame": k, "truth_m": d, "vehicles": len(h), "estimate_m": est,
                          "error_pct": None if est is None else 100.0 * (est - d) / d})
    errs = np.array([r["error_pct"] for r in per_frame if r["error_pct"] is not None])
    mad = float(1.4826 * np.median(np.abs(ratios - np.median(ratios)))) if len(ratios) else None
    return {"vehicles": len(obs), "truth_mean_m": true_h,
            "pooled": None if pooled is None else {**pooled.as_dict(),
                                                   "error_pct": 100.0 * (pooled.height_m - true_h) / true_h},
            "per_vehicle_median_factor": float(np.median(ratios)) if len(ratios) else None,
            "per_vehicle_mad_factor": mad, "per_frame": per_frame,
            "per_frame_median_abs_error_pct": float(np.median(np.abs(errs))) if len(errs) else None}


def run(job: EvalGroundJob) -> dict:
    """``permo eval ground``: fit the KITTI frames of ``job`` and score the camera heights they give."""
    if job.contact not in ("anchored", "centre"):
        raise InputError(f"--contact must be anchored or centre, got {job.contact!r}")
    obs, truth, names = collect(job)
    if not obs:
        raise InputError(f"{job.kitti}: no vehicle usable as ground evidence in {len(names)} frames")
    return {"data": str(job.kitti), "frames": len(names), "detector": job.detector, "size_prior": job.size_prior,
            "contact": job.contact, **score(obs, truth)}


def _f(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def format_report(rep: dict, job: EvalGroundJob | None = None) -> str:
    p = rep["pooled"] or {}
    lines = [(f"{rep['data']}: {rep['frames']} frames, {rep['vehicles']} vehicles, detector {rep['detector']}, "
             f"size prior {rep['size_prior']}, road point {rep['contact']}"),
             (f"pooled: height {_f(p.get('height_m'), '.3f')} m +- {_f(p.get('height_std_m'), '.3f')} (truth, mean of the "
             f"planes, {rep['truth_mean_m']:.3f} m; error {_f(p.get('error_pct'), '+.1f')} %), pitch "
             f"{_f(p.get('pitch_deg'), '.2f')} deg, roll {_f(p.get('roll_deg'), '.2f')} deg"),
             (f"per vehicle: height factor median {_f(rep['per_vehicle_median_factor'], '.3f')}, spread (MAD) "
             f"{_f(rep['per_vehicle_mad_factor'], '.3f')}"),
             (f"per frame (along the plane's normal): median |error| "
             f"{_f(rep['per_frame_median_abs_error_pct'], '.1f')} %")]
    lines += [f"  frame {r['frame']}: {r['vehicles']} vehicles, {_f(r['estimate_m'], '.3f')} m against "
              f"{r['truth_m']:.3f} m ({_f(r['error_pct'], '+.1f')} %)" for r in rep["per_frame"]]
    return "\n".join(lines)
