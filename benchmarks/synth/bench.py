"""``permo bench synth``: labelled images per second (default KITTI 1242x375, all files written)."""

from __future__ import annotations

import os
import statistics
import tempfile
from dataclasses import dataclass


@dataclass(frozen=True)
class SynthBenchJob:
    """``permo bench synth``: how many images, how often, with how many workers."""

    count: int
    """Images per run."""
    repeats: int
    """Runs (median)."""
    workers: int
    """Worker processes."""
    camera: str
    """Camera rig preset."""
    seed: int
    """Seed of the first run."""


def run(job: SynthBenchJob) -> dict:
    from synth.dataset import GenConfig, camera_rig, generate_dataset

    rig = camera_rig(job.camera)
    rates, walls, cpus, full = [], [], [], []
    for r in range(job.repeats):
        with tempfile.TemporaryDirectory(prefix="permo-bench-") as d:
            cfg = GenConfig(rig=rig, seed=job.seed + r)
            st = generate_dataset(d, job.count, cfg, workers=job.workers)
            rates.append(st["made"] / st["wall_s"])
            walls.append(statistics.median(st["sample_s"]))
            cpus.append(statistics.median(st["sample_cpu_s"]))
            if st["start_cpu_s"] is not None:  # forked workers: the parent's start-up is all there is
                n = min(st["workers"], os.cpu_count() or 1)
                full.append(st["made"] / (st["start_cpu_s"] + sum(st["sample_cpu_s"]) / n))
    out = {"benchmark": "synth", "camera": rig.name, "width": rig.intrinsics.width, "height": rig.intrinsics.height,
           "workers": job.workers, "count": job.count, "repeats": job.repeats,
           "images_per_s_median": statistics.median(rates), "images_per_s_runs": rates,
           "steady_images_per_s": min(job.workers, job.count) / statistics.median(walls),
           "median_seconds_per_image": statistics.median(walls),
           "median_cpu_seconds_per_image": statistics.median(cpus),
           "idle_projection_images_per_s": min(job.workers, os.cpu_count() or 1) / statistics.median(cpus),
           "idle_projection_with_startup_images_per_s": statistics.median(full) if full else None,
           "note": "images_per_s includes worker start-up and model loading; idle_projection assumes the "
                   "workers had the cores to themselves (CPU seconds per image, llvmpipe threads included); "
                   "the with_startup one adds the parent's model loading before the workers fork and counts "
                   "each worker's first image in full (all CPU seconds of the run, none overlapped)",
           "load_average_1min": os.getloadavg()[0], "target_images_per_s": 5.0}
    return out


def format_text(out: dict, job: SynthBenchJob | None = None) -> str:
    ws = out["idle_projection_with_startup_images_per_s"]
    start = "" if ws is None else f", {ws:.2f}/s with start-up"
    return (f"synth {out['width']}x{out['height']}: {out['images_per_s_median']:.2f} labelled "
            f"images/s wall clock, {out['steady_images_per_s']:.2f} steady state, "
            f"{out['median_cpu_seconds_per_image']:.3f} CPU s/image -> {out['idle_projection_images_per_s']:.2f}/s "
            f"on idle cores{start} (median of {out['repeats']} x {out['count']}, {out['workers']} workers, load average "
            f"{out['load_average_1min']:.1f}; target 5)")
