"""``permo bench perceive``: detection plus dense head on a 1242x375 frame with N vehicles (2 CPU cores)."""

from __future__ import annotations

import argparse
import time

import numpy as np


def run(args: argparse.Namespace) -> dict:
    import torch

    from benchmarks.fitting.bench import synthetic_frame
    from core.types import Detection
    from perceive.detect import make_detector
    from perceive.network.infer import DenseHead

    torch.set_num_threads(args.threads)
    sample = synthetic_frame(args.vehicles, args.seed)
    img = sample.rgb
    det = make_detector("ssd-mobilenet", args.preset)
    head = DenseHead(args.weights)
    # The dense head always gets the frame's N vehicles (ground-truth boxes), whatever the detector finds.
    boxes = [Detection(np.asarray(v.box_visible, float), 1.0, "car", "gt") for v in sample.vehicles
             if v.box_visible is not None]
    det.detect(img)
    head.predict(img, boxes)
    t_det, t_dense, found = [], [], 0
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        found = len(det.detect(img))
        t1 = time.perf_counter()
        head.predict(img, boxes)
        t2 = time.perf_counter()
        t_det.append(t1 - t0)
        t_dense.append(t2 - t1)
    total = np.array(t_det) + np.array(t_dense)
    out = {"image": f"{img.shape[1]}x{img.shape[0]}", "vehicles": len(boxes), "detections": found,
           "repeats": args.repeats, "detect_s_median": float(np.median(t_det)),
           "dense_head_s_median": float(np.median(t_dense)), "total_s_median": float(np.median(total))}
    return out
