"""``permo eval heavy``: trucks and buses through the single-frame fit, on shaded synthetic images.

Images are rendered by ``synth`` with every vehicle drawn from the heavy templates (box truck, tanker,
bus; ``ShapeSource(heavy_share=1)``), and, for the false-alarm side, car-only images. Each vehicle
that is mostly visible (``min_px`` pixels or more, occluded at most 30%, truncated at most 10%) gets
its exact visible box as the detection, with COCO's label set three ways: right (``truck``, or
``bus`` for a bus) and ``car`` (the detector wrong); for the cars ``car``, ``truck`` and ``bus`` (COCO
calling a car large). The shipped dense head and the fit of ``Perceiver.fit_dense`` (road plane from the
image's true camera pose, the sanity filter on) run with the heavy templates and, for the baseline,
without them (``PerceiveConfig.heavy_templates``).

Reported per label setting: vehicles, share fitted with a heavy template, share of the right class
(truck or bus) and of the right template, the median and share within 15% of the largest relative
error of length, width and height (truth: the rendered mesh's box without mirrors), dropped fits,
and for the cars the share turned into trucks or buses.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from core.errors import InputError


@dataclass(frozen=True)
class EvalHeavyJob:
    """``permo eval heavy``: how many rendered images, from which seed."""

    images: int = 12
    """Images of heavy vehicles."""
    car_images: int = 8
    """Car-only images (COCO calling cars trucks and buses)."""
    seed: int = 5
    """Dataset seed (the car images use seed + 1)."""
    min_px: int = 800
    """Smallest visible area of an evaluated vehicle, pixels."""

    def __post_init__(self) -> None:
        if self.images < 0 or self.car_images < 0 or self.images + self.car_images == 0:
            raise InputError("--images and --car-images must be >= 0, one of them positive")
        if self.min_px < 1:
            raise InputError(f"--min-px must be positive, got {self.min_px}")


def _vehicles(shapes, rig, seed: int, count: int, min_px: int):
    """(sample, vehicle label) of every evaluated vehicle of ``count`` images."""
    from synth.sample import generate_sample

    for index in range(count):
        s = generate_sample(shapes, rig, seed=seed, index=index, min_vehicles=1, max_vehicles=4)
        for v in s.vehicles:
            if v.visible_px >= min_px and v.occlusion <= 0.3 and v.truncation <= 0.1:
                yield s, v


def _fit_one(perceiver, sample, vehicle, label: str):
    """The kept fit (or None) of one vehicle, detected by its exact visible box with COCO's ``label``."""
    from core.road import ground_plane_from_pose
    from core.types import Detection, Frame

    det = Detection(np.asarray(vehicle.box_visible, np.float32), 0.9, label, "gt")
    frame = Frame(index=sample.index, time_s=0.0, image=sample.rgb, camera=sample.rig.intrinsics)
    dense = perceiver.dense_head.predict(sample.rgb, [det])
    res = perceiver.fit_dense(frame, dense, ground=ground_plane_from_pose(sample.T_world_from_cam), texture=False)
    return res.perception.vehicles[0].fit if res.perception.vehicles else None


def _row(fit, vehicle, label: str, true_lwh: np.ndarray, fy: float) -> dict:
    from core.vehicle_class import TEMPLATE_CLASS, fit_class

    template = vehicle.spec.template
    row = {"template": template, "label": label, "depth_m": float(vehicle.T_cam_from_vehicle[2, 3])}
    if fit is None:
        return {**row, "fitted": None}
    err = float(np.max(np.abs(np.asarray(fit.dimensions_lwh, np.float64) - true_lwh) / true_lwh))
    return {**row, "fitted": fit.template, "class": fit_class(fit, fy),
            "true_class": TEMPLATE_CLASS.get(template, "car"), "size_error": err}


def _summary(rows: list[dict]) -> dict:
    n = len(rows)
    kept = [r for r in rows if r["fitted"] is not None]
    errs = np.array([r["size_error"] for r in kept]) if kept else np.zeros(0)
    heavy_truth = bool(rows) and rows[0]["template"] != "car"
    out = {"vehicles": n, "dropped": n - len(kept),
           "heavy_template_share": sum(r["fitted"] not in (None, "car") for r in rows) / max(n, 1)}
    if heavy_truth:
        out.update(right_class_share=sum(r.get("class") == r.get("true_class") for r in kept) / max(n, 1),
                   right_template_share=sum(r["fitted"] == r["template"] for r in kept) / max(n, 1),
                   size_error_median=float(np.median(errs)) if len(errs) else None,
                   size_within_15pct_share=float(np.sum(errs < 0.15)) / max(n, 1))
    else:
        out["turned_large_share"] = sum(r.get("class") in ("truck", "bus") for r in kept) / max(n, 1)
    return out


def run(job: EvalHeavyJob) -> dict:
    from perceive.pipeline import PerceiveConfig, Perceiver
    from perceive.vehicle_model import load_default_model
    from synth.dataset import camera_rig
    from synth.sample import ShapeSource

    class _NoDetector:
        def detect(self, image, frame_id=None):
            return []

    rig = camera_rig("kitti")
    model = load_default_model()
    cfg = PerceiveConfig(texture=False)
    perceivers = {"heavy": Perceiver(cfg, detector=_NoDetector()),
                  "car_only": Perceiver(dataclasses.replace(cfg, heavy_templates=False), detector=_NoDetector())}
    settings = {"heavy": (ShapeSource(model, heavy_share=1.0), job.seed, job.images,
                          lambda v: ("bus" if v.spec.template == "bus" else "truck", "car")),
                "cars": (ShapeSource(model), job.seed + 1, job.car_images, lambda v: ("car", "truck", "bus"))}
    rows: dict[str, list[dict]] = {}
    t0 = time.perf_counter()
    fits = 0
    for kind, (shapes, seed, count, labels) in settings.items():
        for sample, vehicle in _vehicles(shapes, rig, seed, count, job.min_px):
            true_lwh = np.asarray(model.dimensions(vehicle.spec.mesh.vertices), np.float64)
            for label in labels(vehicle):
                for name, perceiver in perceivers.items():
                    fit = _fit_one(perceiver, sample, vehicle, label)
                    fits += 1
                    key = f"{kind}/coco={'right' if kind == 'heavy' and label != 'car' else label}/{name}"
                    rows.setdefault(key, []).append(_row(fit, vehicle, label, true_lwh, rig.intrinsics.fy))
    return {"job": dataclasses.asdict(job), "settings": {k: _summary(v) for k, v in rows.items()},
            "seconds_per_fit": (time.perf_counter() - t0) / max(fits, 1), "rows": rows}
