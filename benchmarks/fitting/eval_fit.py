"""``permo eval fit``: the paper's pose/shape ablation on a synthetic dataset.

Every sufficiently visible vehicle of a ``permo synth images`` folder is fitted from its ground-truth
visible box, with dense inputs either exact (``--dense gt``, the upper bound) or predicted by the
network (``--dense net``), under each fitting preset (A, A+B, A+B+C, lm, joint). The fits are scored
with A3DP-Abs / A3DP-Rel (benchmarks.metrics.a3dp, meshes compared by silhouettes) and W/H/L error.
The ground-plane prior uses the synthetic camera's true pose, as a user's --camera-height would.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field

import numpy as np

from core.errors import InputError
from core.log import get_logger, progress

log = get_logger(__name__)


def euler_apollo(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll)."""
    from scipy.spatial.transform import Rotation

    yaw, pitch, roll = Rotation.from_matrix(R).as_euler("ZYX")
    return float(roll), float(pitch), float(yaw)


def pose6(T: np.ndarray) -> list[float]:
    return [*euler_apollo(T[:3, :3]), *(float(v) for v in T[:3, 3])]


@dataclass(frozen=True)
class EvalFitJob:
    """``permo eval fit``: the data, the dense inputs and the fitting presets scored."""

    data: str
    """A ``permo synth images`` folder."""
    dense: str
    """'gt' (exact) or 'net' (predicted) dense inputs."""
    weights: str | None
    """Dense-network weights for 'net'; None: shipped."""
    presets: str | None
    """Comma-separated presets; None: the default list (or 'lm' with ``ablation``)."""
    max_images: int
    """Images scored at most."""
    min_visible_px: int
    """Smaller vehicles are not scored."""
    no_ground: bool
    """Fit without the ground-plane prior."""
    position: str
    """Initial position source."""
    position_weights: str | None
    """Learned position regressor; None: shipped."""
    views: int
    """Silhouette azimuths for shape similarity."""
    size_prior: str
    """Size prior ('none' for none)."""
    set: tuple
    """(key, value) fit option overrides."""
    ablation: bool
    """Run the ablation instead."""


def fit_configs(job: EvalFitJob) -> tuple[list[str], dict, dict, dict]:
    """(preset names asked for, the fit overrides, scored name -> FitConfig, scored name -> ablation
    kind) of ``job``; an unknown preset is refused."""
    import dataclasses

    from perceive.fitting.config import PRESETS

    spec = job.presets or ("lm" if job.ablation else "A,A+B,A+B+C,lm,joint")
    preset_names = [p.strip() for p in spec.split(",") if p.strip()]
    unknown = [p for p in preset_names if p not in PRESETS]
    if unknown:
        raise InputError(f"unknown fitting preset(s) {unknown}; choose from {sorted(PRESETS)}")
    overrides = dict(job.set)
    overrides.setdefault("size_source", None if job.size_prior == "none" else job.size_prior)
    if not job.ablation:
        return preset_names, overrides, {p: dataclasses.replace(PRESETS[p], **overrides) for p in preset_names}, {}
    from benchmarks.fitting.ablation import variants

    if len(preset_names) != 1:
        raise InputError(f"--ablation runs on one preset, got {len(preset_names)} ({spec})")
    base = dataclasses.replace(PRESETS[preset_names[0]], **overrides)
    # The size prior's step uses the chosen prior, or the synthetic library's when none is chosen
    # (then it is off in the default and toggled on).
    rows = variants(base.size_source or "model", [k for k in ("tight_boxes", "size_prior", "ground_contact",
                                                              "box_term", "yaw_hypotheses", "score")],
                    default_off=() if base.size_source else ("size_prior",))
    return preset_names, overrides, {v.name: v.fit_config(base) for v in rows}, {v.name: v.kind for v in rows}


@dataclass
class _Scores:
    """What one preset's fits gave over the images: A3DP instances, dimensions and pose errors."""

    preds: dict = field(default_factory=dict)
    """Image stem -> [CarInstance] of the fits."""
    dims: tuple = field(default_factory=lambda: ([], []))
    """(fitted, true) W, H, L of each fit, metres."""
    errs: tuple = field(default_factory=lambda: ([], [], []))
    """Rotation (deg), translation (m) and heading (deg) error of each fit."""
    times: list = field(default_factory=list)
    """Seconds per vehicle of each image."""


class _Inputs:
    """The dense inputs and initial positions of an image's vehicles: exact (from the labels) or the
    network's, and the geometric or the learned position."""

    def __init__(self, job: EvalFitJob, model) -> None:
        self.head = self.learned = None
        if job.dense == "net":
            from perceive.network.infer import DenseHead

            self.head = DenseHead(job.weights, "cpu", model.template.mesh)
        if job.position == "learned":
            from perceive.network.position_net import LearnedPosition

            self.learned = LearnedPosition(job.position_weights, model.template.mesh, model.basis.mean_vertices)
        self.heights = np.asarray(model.basis.type_dims_mean)[:, 2]

    def dense(self, sample, vehicles: list, cam, camera_height_m) -> list:
        """Dense results of ``vehicles`` (label dicts) with their initial positions."""
        import dataclasses

        from benchmarks.network.oracle import dense_from_labels
        from core.types import Detection
        from perceive.network.position import geometric_position

        dets = [Detection(np.asarray(v["box2d_visible_xyxy"], np.float64), 1.0, "car", "gt") for v in vehicles]
        if self.head is not None:
            dense = self.head.predict(sample.image, dets)
        else:
            dense = [dense_from_labels(sample.instance, sample.part, sample.uv, int(v["instance_id"]), d, v["type"])
                     for v, d in zip(vehicles, dets)]
        if self.learned is not None:
            positions = self.learned.predict_many(dense, cam)
        else:
            positions = [geometric_position(d, cam, float(self.heights[int(np.argmax(d.type_probs))]), camera_height_m)
                         for d in dense]
        return [dataclasses.replace(d, position_cam=p) for d, p in zip(dense, positions)]


def _ground_truth(model, vehicles: list, faces: np.ndarray) -> tuple[list, list]:
    """([CarInstance] of the labelled vehicles, their true L, W, H without door mirrors)."""
    from benchmarks.metrics.a3dp import CarInstance

    gts, gt_dims = [], []
    for v in vehicles:
        T = np.asarray(v["T_cam_from_vehicle"])
        verts = model.vertices(np.asarray(v["shape_coeffs"], np.float32)) if v.get("shape_coeffs") else None
        gts.append(CarInstance(pose=pose6(T), vertices=verts, faces=faces if verts is not None else None))
        # The label's dimensions_lwh includes the door mirrors; compare like with like (mirrors excluded).
        gt_dims.append(model.dimensions(verts) if verts is not None else v["dimensions_lwh"])
    return gts, gt_dims


def _score_fits(s: _Scores, stem: str, vehicles: list, gt_dims: list, fits: list, faces: np.ndarray) -> None:
    """Add one image's fits (None where a fit failed) to ``s``."""
    from benchmarks.metrics.a3dp import CarInstance

    s.preds[stem] = []
    for v, g, f in zip(vehicles, gt_dims, fits):
        if f is None:
            continue
        s.preds[stem].append(CarInstance(pose=pose6(f.T_cam_from_vehicle), vertices=f.mesh.vertices,
                                         faces=faces, score=f.confidence))
        L, W, H = f.dimensions_lwh
        s.dims[0].append([W, H, L])
        s.dims[1].append([g[1], g[2], g[0]])
        T = np.asarray(v["T_cam_from_vehicle"])
        R = f.T_cam_from_vehicle[:3, :3].T @ T[:3, :3]
        s.errs[0].append(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
        s.errs[1].append(np.linalg.norm(f.T_cam_from_vehicle[:3, 3] - T[:3, 3]))
        # Heading: angle between the fitted and true forward axes (vehicle x) in the ground plane
        # of the true pose, 0..180 degrees.
        up = T[:3, 2]
        fa, fb = f.T_cam_from_vehicle[:3, 0] - (f.T_cam_from_vehicle[:3, 0] @ up) * up, T[:3, 0]
        s.errs[2].append(np.degrees(np.arccos(np.clip(fa @ fb / max(np.linalg.norm(fa), 1e-12), -1, 1))))


def _preset_figures(s: _Scores, gts: dict, shape_cfg) -> dict:
    """One preset's report entry: A3DP, W/H/L error, median pose errors and time."""
    from benchmarks.metrics.a3dp import a3dp_eval
    from benchmarks.metrics.shape_metrics import dimension_errors

    ab = a3dp_eval(s.preds, gts, mode="abs", shape=shape_cfg)
    rl = a3dp_eval(s.preds, gts, mode="rel", shape=shape_cfg)
    de = dimension_errors(np.asarray(s.dims[0]), np.asarray(s.dims[1]))
    errs = s.errs
    return {
        "a3dp_abs": {"mean": ab.mean, "c_l": ab.c_l, "c_s": ab.c_s},
        "a3dp_rel": {"mean": rl.mean, "c_l": rl.c_l, "c_s": rl.c_s},
        "whl_error_pct": [float(x) for x in de.percent_of_mean_gt],
        "rotation_error_deg_median": float(np.median(errs[0])) if errs[0] else None,
        "translation_error_m_median": float(np.median(errs[1])) if errs[1] else None,
        "ms_per_vehicle_median": float(np.median(s.times) * 1e3) if s.times else None,
        "heading_error_deg_median": float(np.median(errs[2])) if errs[2] else None,
        # The heading quadrant is right when the error is under 45 degrees: a flip (180) or a
        # turn (90) of the kind the yaw hypotheses choose between is wrong.
        "heading_right_pct": float(100.0 * np.mean(np.asarray(errs[2]) < 45.0)) if errs[2] else None,
        "heading_flipped_pct": float(100.0 * np.mean(np.asarray(errs[2]) > 135.0)) if errs[2] else None,
    }


def run(job: EvalFitJob) -> dict:
    """Fit every sufficiently visible vehicle of ``job.data`` under each preset; the report dict."""
    from pathlib import Path

    from benchmarks.metrics.a3dp import ShapeConfig
    from core.road import ground_plane_from_pose
    from core.types import CameraIntrinsics
    from perceive.fitting.fit import Fitter
    from perceive.vehicle_model import load_default_model
    from training.synth_data import read_sample, sample_ids

    preset_names, overrides, configs, kinds = fit_configs(job)
    presets = list(configs)
    model = load_default_model()
    fitter, inputs = Fitter(model), _Inputs(job, model)
    faces = np.asarray(model.template.mesh.faces, np.int64)
    root = Path(job.data)
    gts: dict = {}
    scores = {p: _Scores() for p in presets}
    for stem in progress(sample_ids(root)[: job.max_images], desc="eval fit", unit="img"):
        meta = json.loads((root / "labels" / f"{stem}.json").read_text())
        c = meta["camera"]
        cam = CameraIntrinsics(fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"], width=c["width"], height=c["height"])
        ground = None if job.no_ground else ground_plane_from_pose(np.asarray(meta["T_world_from_cam"]))
        sample = read_sample(root, stem)
        vehicles = [v for v in meta["vehicles"] if v.get("visible_px", 0) >= job.min_visible_px]
        if not vehicles:
            continue
        dense = inputs.dense(sample, vehicles, cam, c.get("height_m"))
        gts[stem], gt_dims = _ground_truth(model, vehicles, faces)
        for p in presets:
            t0 = time.perf_counter()
            fitter.cfg = configs[p]
            fits = fitter.fit_frame(dense, cam, ground=ground)
            scores[p].times.append((time.perf_counter() - t0) / max(len(dense), 1))
            _score_fits(scores[p], stem, vehicles, gt_dims, fits, faces)
    if not gts:
        raise InputError(f"{root}: no vehicle with at least {job.min_visible_px} visible pixels")
    shape_cfg = ShapeConfig(n_views=job.views)
    results = {"data": str(root), "dense": job.dense, "ground_prior": not job.no_ground,
               "fit_overrides": {k: v for k, v in overrides.items()},
               "images": len(gts), "vehicles": sum(len(v) for v in gts.values()),
               "presets": {p: _preset_figures(scores[p], gts, shape_cfg) for p in presets}}
    if job.ablation:
        results["ablation"] = [{"step": p, "kind": kinds[p], **results["presets"][p]} for p in presets]
        results["ablation_preset"] = preset_names[0]
    return results


def format_text(results: dict, job: EvalFitJob) -> str:
    """The text form of :func:`run`'s report."""
    if "ablation" in results:
        from benchmarks.fitting.ablation import SYNTH_COLUMNS, markdown_table

        return (f"{results['images']} images, {results['vehicles']} vehicles, dense={job.dense}, preset "
                f"{results['ablation_preset']}, ground-truth boxes\n" + markdown_table(results["ablation"], SYNTH_COLUMNS))
    lines = [f"{results['images']} images, {results['vehicles']} vehicles, dense={job.dense}"]
    for p, r in results["presets"].items():
        lines.append(f"{p:7s} A3DP-Abs {r['a3dp_abs']['mean']:.1f} (c-l {r['a3dp_abs']['c_l']:.1f}, c-s "
                     f"{r['a3dp_abs']['c_s']:.1f})  A3DP-Rel {r['a3dp_rel']['mean']:.1f}  W/H/L % "
                     f"{[round(v, 1) for v in r['whl_error_pct']]}  rot {r['rotation_error_deg_median']:.2f} deg  "
                     f"t {r['translation_error_m_median']:.2f} m  heading right {r['heading_right_pct']:.1f}% "
                     f"(flipped {r['heading_flipped_pct']:.1f}%)")
    return "\n".join(lines)
