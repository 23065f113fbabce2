"""``permo bench perceive``: detection plus dense head on a 1242x375 frame with N vehicles (2 CPU cores)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NetworkBenchJob:
    """``permo bench perceive``: the rendered frame and the detector timed."""

    vehicles: int
    """Vehicles in the frame."""
    repeats: int
    """Timed runs (median)."""
    preset: str
    """Detector preset."""
    weights: str | None
    """Dense-network weights; None: shipped."""
    threads: int
    """Torch threads of the dense head."""
    seed: int
    """Seed of the rendered frame."""


def run(job: NetworkBenchJob) -> dict:
    import torch

    from benchmarks.fitting.bench import synthetic_frame
    from core.types import Detection
    from perceive.detect import make_detector
    from perceive.network.infer import DenseHead
    from perceive.vehicle_model import load_default_model

    torch.set_num_threads(job.threads)
    sample = synthetic_frame(job.vehicles, job.seed)
    img = sample.rgb
    det = make_detector("ssd-mobilenet", job.preset)
    head = DenseHead(job.weights, "cpu", load_default_model().template.mesh)
    # The dense head always gets the frame's N vehicles (ground-truth boxes), whatever the detector finds.
    boxes = [Detection(np.asarray(v.box_visible, float), 1.0, "car", "gt") for v in sample.vehicles
             if v.box_visible is not None]
    det.detect(img)
    head.predict(img, boxes)
    t_det, t_dense, found = [], [], 0
    for _ in range(job.repeats):
        t0 = time.perf_counter()
        found = len(det.detect(img))
        t1 = time.perf_counter()
        head.predict(img, boxes)
        t2 = time.perf_counter()
        t_det.append(t1 - t0)
        t_dense.append(t2 - t1)
    total = np.array(t_det) + np.array(t_dense)
    out = {"image": f"{img.shape[1]}x{img.shape[0]}", "vehicles": len(boxes), "detections": found,
           "repeats": job.repeats, "detect_s_median": float(np.median(t_det)),
           "dense_head_s_median": float(np.median(t_dense)), "total_s_median": float(np.median(total))}
    return out
