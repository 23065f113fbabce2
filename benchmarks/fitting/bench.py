"""``permo bench fit``: pose and shape fitting time for a synthetic frame with N vehicles (2 CPU cores).

The frame is a rendered street scene with exact labels; the fitter gets ground-truth dense inputs
(so the time does not depend on network quality). Reports the median of repeated runs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np


def synthetic_frame(n_vehicles: int, seed: int):
    """A rendered KITTI-camera frame with exactly ``n_vehicles`` placed vehicles (a Sample)."""
    from perceive.vehicle_model import load_default_model
    from synth.dataset import camera_rig
    from synth.sample import ShapeSource, generate_sample

    shapes, rig = ShapeSource(load_default_model()), camera_rig("kitti")
    best = None
    # Layouts cannot always place every requested vehicle; try further indices for a full frame.
    for index in range(20):
        s = generate_sample(shapes, rig, seed, index, n_vehicles, n_vehicles)
        visible = sum(1 for v in s.vehicles if v.visible_px >= 100)
        if best is None or visible > best[0]:
            best = (visible, s)
        if visible >= n_vehicles:
            break
    return best[1]


def gt_dense(sample, min_visible_px: int = 100):
    """Ground-truth DenseCorrespondence per sufficiently visible vehicle of a synthetic sample."""
    from benchmarks.network.oracle import dense_from_labels
    from core.types import Detection

    lab = sample.labels
    out = []
    for v in sample.vehicles:
        if v.box_visible is None or v.visible_px < min_visible_px:
            continue
        det = Detection(np.asarray(v.box_visible, np.float64), 1.0, "car", "gt")
        out.append((v, dense_from_labels(lab.instance.astype(np.int32), lab.part, lab.uv, v.instance_id, det,
                                         v.spec.vehicle_type)))
    return out


@dataclass(frozen=True)
class FitBenchJob:
    """``permo bench fit``: the rendered frame and the fitting preset timed."""

    vehicles: int
    """Vehicles in the frame."""
    repeats: int
    """Timed runs (median)."""
    preset: str
    """Fitting preset."""
    seed: int
    """Seed of the rendered frame."""
    threads: int
    """Torch threads (the silhouette step)."""
    size_prior: str
    """Metric size prior of the fit ('model', a size source, or 'none')."""


def run(job: FitBenchJob) -> dict:
    import torch

    from core.road import ground_plane_from_pose
    from perceive.fitting.config import PRESETS
    from perceive.fitting.fit import Fitter
    from perceive.vehicle_model import load_default_model

    torch.set_num_threads(job.threads)
    sample = synthetic_frame(job.vehicles, job.seed)
    pairs = gt_dense(sample)
    dense = [d for _, d in pairs]
    import dataclasses

    cfg = dataclasses.replace(PRESETS[job.preset], size_source=None if job.size_prior == "none" else job.size_prior)
    fitter = Fitter(load_default_model(), cfg)
    cam = sample.rig.intrinsics
    # The synthetic camera's true height and pitch (a user gives --camera-height and --camera-pitch).
    ground = ground_plane_from_pose(sample.T_world_from_cam)
    fitter.fit_frame(dense, cam, ground=ground)  # warm-up (lazy imports, caches)
    times, cpu = [], []
    for _ in range(job.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fits = fitter.fit_frame(dense, cam, ground=ground)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    rot, rel = [], []
    for (v, _), f in zip(pairs, fits):
        if f is None:
            continue
        R = f.T_cam_from_vehicle[:3, :3].T @ v.T_cam_from_vehicle[:3, :3]
        rot.append(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
        rel.append(np.linalg.norm(f.T_cam_from_vehicle[:3, 3] - v.T_cam_from_vehicle[:3, 3])
                   / np.linalg.norm(v.T_cam_from_vehicle[:3, 3]))
    out = {"vehicles_placed": len(sample.vehicles), "vehicles_fitted": len(dense), "preset": job.preset,
           "repeats": job.repeats, "median_s_per_frame": float(np.median(times)),
           "median_ms_per_vehicle": float(np.median(times)) / max(len(dense), 1) * 1e3,
           # CPU time of this process: what the wall time would be on an idle core (the fit is
           # single-threaded) when other jobs share the machine.
           "median_cpu_s_per_frame": float(np.median(cpu)),
           "rotation_error_deg_median": float(np.median(rot)) if rot else None,
           "translation_error_rel_median": float(np.median(rel)) if rel else None}
    return out
