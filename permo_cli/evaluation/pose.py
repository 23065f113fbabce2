"""``permo eval pose``: 6-DoF / 3D detection metrics of a prediction folder against ground truth.

- ``--format apollo``: folders of per-image JSON (ApolloCar3D) -> A3DP-Abs and A3DP-Rel (mean, c-l,
  c-s, every level), and W/H/L + mesh distance on the cars matched at c0 when meshes are known.
- ``--format kitti``: KITTI ``label_2`` folders -> AP2D, AP_BEV, AP3D, AOS at IoU 0.7 and 0.5, R40 and
  R11, easy / moderate / hard, and W/H/L errors of Car detections matched at 3D IoU > 0.5.
- ``--format auto`` (default) picks by the ground-truth files (``*.json`` or ``*.txt``).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.log import get_logger
from perceive.detect import DEFAULT_DETECTOR, DETECTOR_NAMES
from permo_cli.common import add_verbosity_args
from permo_cli.report import emit

log = get_logger(__name__)


def _clean(x):
    """JSON-safe copy: NaN / inf become null (strict JSON has no NaN)."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def _vec3(text: str) -> tuple[float, float, float]:
    try:
        v = tuple(float(t) for t in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected three comma-separated numbers, got {text!r}") from None
    if len(v) != 3 or not any(v):
        raise argparse.ArgumentTypeError(f"expected a non-zero vector x,y,z, got {text!r}")
    return v  # type: ignore[return-value]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("pose", help="A3DP-Abs/Rel (ApolloCar3D JSON) or KITTI AP3D/APBEV/AOS (label_2)",
                       description="Evaluate 6-DoF poses / 3D boxes against ground truth. ApolloCar3D format: "
                                   "one JSON per image, a list of {car_id or mesh, pose [roll,pitch,yaw,x,y,z], "
                                   "score, area}. KITTI format: label_2 text files, results with a score column.")
    p.add_argument("--pred", metavar="DIR", help="prediction folder (required unless --ablation)")
    p.add_argument("--gt", metavar="DIR", help="ground-truth folder (required unless --ablation)")
    p.add_argument("--format", choices=("auto", "apollo", "kitti"), default="auto",
                   help="file format (default: auto, from the ground-truth files)")
    p.add_argument("--json", action="store_true", help="print JSON on stdout")
    p.add_argument("--out", metavar="FILE", help="also write the JSON report to FILE")
    g = p.add_argument_group("ApolloCar3D (A3DP)")
    g.add_argument("--levels", choices=("paper", "official"), default="paper",
                   help="rotation thresholds: paper 30..3 degrees (default, docs/design.md#a3dp) or the "
                        "dataset-api's 50..5 degrees")
    g.add_argument("--sim-mat", metavar="FILE", help="car-id similarity matrix (dataset-api sim_mat.txt); "
                                                     "default: 1 for equal car_id, else 0")
    g.add_argument("--car-models", metavar="DIR", help="meshes named <car_id>.json|.obj|.ply, to compare car ids "
                                                       "with predicted meshes and for W/H/L errors")
    g.add_argument("--views", type=int, default=10, help="silhouette azimuths for mesh shape similarity "
                                                         "(default 10; 100 for reported numbers)")
    g.add_argument("--size", type=int, default=128, help="silhouette resolution in pixels (default 128)")
    g.add_argument("--distance", type=float, default=3.0, help="silhouette camera distance, m (default 3)")
    g.add_argument("--up", type=_vec3, default=(0.0, -1.0, 0.0),
                   help="vertical axis of the meshes' frame (default 0,-1,0: ApolloCar3D, y down)")
    g.add_argument("--forward", type=_vec3, default=(0.0, 0.0, 1.0),
                   help="forward axis of the meshes' frame, for length (default 0,0,1: ApolloCar3D)")
    g.add_argument("--legacy-carry-over", action="store_true",
                   help="reproduce the July-2018 dataset-api release's matching bug (criterion not reset per "
                        "detection; fixed in the reference since)")
    k = p.add_argument_group("KITTI")
    k.add_argument("--classes", default="Car", help="comma-separated classes (default Car)")
    k.add_argument("--kitti-sampling", choices=("devkit", "interp"), default="devkit",
                   help="recall sampling: devkit (official; needs >= 40 objects) or interp (exact, small sets)")
    k.add_argument("--dontcare-3d", action="store_true",
                   help="let DontCare regions absorb BEV/3D false positives too (the devkit does not)")
    k.add_argument("--kitti", dest="kitti_shortcut", action="store_true",
                   help="same as --format kitti")
    k.add_argument("--per-object", action="store_true",
                   help="list every ground-truth Car (matched at 2D IoU 0.5 or not; centre, depth, yaw, "
                        "dimension errors) in the text output; --json always has them")
    a = p.add_argument_group("KITTI fitting ablation (issue 14)")
    a.add_argument("--ablation", metavar="KITTI_DIR",
                   help="instead of --pred/--gt: run perception on a KITTI object split (image_2, calib, label_2) "
                        "once, fit it with each step of the real-frame fitting switched on in turn (baseline, + "
                        "sanity filter, + tight boxes, + size prior, + ground contact, + box term, + yaw "
                        "hypotheses, + fit-quality score = the default) and with each switched off alone, and "
                        "print the table of Car AP3D/BEV/AOS (R40 moderate), per-object medians and 2D recall")
    a.add_argument("--weights", metavar="PT", help="with --ablation: dense-network weights (default: shipped)")
    a.add_argument("--detector", default=DEFAULT_DETECTOR, choices=DETECTOR_NAMES,
                   help="with --ablation: the 2D detector (gt: the boxes of label_2)")
    a.add_argument("--ground", default="rig", choices=("rig", "planes"),
                   help="with --ablation: the ground prior: rig (default; the KITTI camera 1.65 m over a level road, "
                        "as permo perceive assumes) or planes (each frame's LiDAR road plane from planes/*.txt: "
                        "what a perfect ground estimate would give, a diagnostic)")
    add_verbosity_args(p)
    p.set_defaults(func=run)


def _detect_format(gt: Path) -> str:
    if not gt.is_dir():
        raise InputError(f"ground-truth folder {gt} not found")
    if any(gt.glob("*.json")):
        return "apollo"
    if any(gt.glob("*.txt")) or (gt / "label_2").is_dir():
        return "kitti"
    raise InputError(f"{gt} has neither *.json (ApolloCar3D) nor *.txt (KITTI label_2) files; pass --format")


def _apollo_report(args: argparse.Namespace) -> dict:
    from benchmarks.metrics.a3dp import ShapeConfig, a3dp_eval
    from benchmarks.metrics.shape_metrics import dimension_errors, mesh_dimensions
    from perceive.formats import apollo as apollo_io

    preds, gts = apollo_io.read_pred_gt(args.pred, args.gt)
    sim = apollo_io.read_sim_matrix(args.sim_mat) if args.sim_mat else None
    models = apollo_io.read_car_models(args.car_models) if args.car_models else {}
    cfg = ShapeConfig(sim_matrix=sim, car_meshes=models, n_views=args.views, image_size=args.size,
                      distance=args.distance, up=args.up)
    if sim is not None:
        k = sim.shape[0]
        for name, cars in list(preds.items()) + list(gts.items()):
            for c in cars:
                if c.car_id is not None and not 0 <= c.car_id < k:
                    raise InputError(f"{name}: car_id {c.car_id} is outside the {k}x{k} similarity matrix")
    try:
        res_abs = a3dp_eval(preds, gts, mode="abs", levels=args.levels, shape=cfg,
                            legacy_carry_over=args.legacy_carry_over)
        res_rel = a3dp_eval(preds, gts, mode="rel", levels=args.levels, shape=cfg,
                            legacy_carry_over=args.legacy_carry_over)
    except ValueError as e:  # e.g. a predicted mesh against a car id without a model
        raise InputError(str(e)) from None
    report = {"format": "apollo", "levels": args.levels,
              "rotation_thresholds": "30..3 deg (paper)" if args.levels == "paper" else "50..5 deg (dataset-api)",
              "a3dp_abs": res_abs.to_dict(), "a3dp_rel": res_rel.to_dict()}

    def mesh_of(c):
        if c.has_mesh:
            return c.vertices, c.faces
        return models.get(c.car_id) if c.car_id is not None else None

    pw, gw = [], []
    for name, di, gi in res_abs.matches_c0:
        md, mg = mesh_of(preds[name][di]), mesh_of(gts[name][gi])
        if md is not None and mg is not None:
            pw.append(mesh_dimensions(md[0], args.up, args.forward))
            gw.append(mesh_dimensions(mg[0], args.up, args.forward))
    if pw:
        report["shape_whl_c0_matches"] = dimension_errors(np.array(pw), np.array(gw)).to_dict()
    return report


def _kitti_report(args: argparse.Namespace) -> dict:
    from benchmarks.metrics.kitti3d import (
        kitti_eval,
        match_3d,
        per_object_diagnostics,
        summarize_diagnostics,
    )
    from benchmarks.metrics.shape_metrics import dimension_errors
    from perceive.formats import kitti as kitti_io

    names, gts, dets = kitti_io.read_pred_gt(args.pred, args.gt)
    classes = tuple(c.strip() for c in args.classes.split(",") if c.strip())
    res = kitti_eval(gts, dets, classes=classes, sampling=args.kitti_sampling, dontcare_3d=args.dontcare_3d)
    report = {"format": "kitti", **res.to_dict()}
    # Per ground-truth car: what breaks (missed, placed too far, turned, squashed).
    records = per_object_diagnostics(names, gts, dets, "Car", 0.5)
    report["per_object_car"] = records
    report["diagnostics_car"] = summarize_diagnostics(records)
    n_small = [e for e in res.entries if 0 < e.num_gt < 40]
    if args.kitti_sampling == "devkit" and n_small:
        log.warning("fewer than 40 valid objects for some class/difficulty: the devkit's recall sampling "
                    "under-reports R40 there; --kitti-sampling interp gives the exact values")
    pairs = match_3d(gts, dets, "Car", 0.5)
    if pairs:
        # KITTI dims are (h, w, l); errors are reported as (w, h, l)
        p = np.array([[dets[f][j].dimensions[1], dets[f][j].dimensions[0], dets[f][j].dimensions[2]]
                      for f, j, _ in pairs])
        g = np.array([[gts[f][i].dimensions[1], gts[f][i].dimensions[0], gts[f][i].dimensions[2]]
                      for f, _, i in pairs])
        report["shape_whl_car_iou3d_0.5"] = dimension_errors(p, g).to_dict()
    return report


def _print_text(report: dict) -> None:
    if report["format"] == "apollo":
        print(f"rotation thresholds: {report['rotation_thresholds']}")
        for key, label in (("a3dp_abs", "A3DP-Abs"), ("a3dp_rel", "A3DP-Rel")):
            r = report[key]
            levels = " ".join("-" if v is None else f"{v:.1f}" for v in r["ap"])
            fmt = (lambda v: "n/a" if v is None else f"{v:.2f}")
            print(f"{label}: mean {fmt(r['mean'])}  c-l {fmt(r['c-l'])}  c-s {fmt(r['c-s'])}  "
                  f"[c0..c9: {levels}]  ({r['num_det']} detections, {r['num_gt']} cars, {r['num_images']} images)")
    else:
        print(f"KITTI ({report['num_frames']} frames, recall sampling {report['sampling']})")
        print(f"{'class':<10}{'IoU':>5} {'difficulty':<10}{'n_gt':>6}  {'AP3D R40/R11':>14}  {'BEV R40/R11':>14}  "
              f"{'AOS R40/R11':>14}  {'2D R40/R11':>14}")

        def pair(a, b):
            f = (lambda v: "  n/a" if v is None else f"{v:5.1f}")
            return f"{f(a)} / {f(b)}"

        for e in report["entries"]:
            print(f"{e['class_name']:<10}{e['iou']:>5.2f} {e['difficulty']:<10}{e['num_gt']:>6}  "
                  f"{pair(e['ap3d_r40'], e['ap3d_r11']):>14}  {pair(e['bev_r40'], e['bev_r11']):>14}  "
                  f"{pair(e['aos_r40'], e['aos_r11']):>14}  {pair(e['ap2d_r40'], e['ap2d_r11']):>14}")
    if "diagnostics_car" in report:
        print("Car diagnostics (2D IoU >= 0.5 matching; medians of the matched; easier difficulties count in harder):")
        for d, m in report["diagnostics_car"].items():
            f = (lambda v, nd=1: "n/a" if v is None else f"{v:.{nd}f}")
            print(f"  {d:<9} {m['matched']}/{m['n_gt']} matched  yaw {f(m['median_yaw_error_deg'])} deg  depth "
                  f"{f(m['median_depth_error_pct'])}%  height {f(m['median_height_error_pct'])}%  length "
                  f"{f(m['median_length_error_pct'])}%  centre {f(m['median_centre_error_m'], 2)} m  "
                  f"3D IoU {f(m['median_iou_3d'], 2)}")
    if report.get("per_object"):
        for r in report.get("per_object_car", []):
            head = (f"  {r['frame']} gt {r['gt_index']:<2} {r['difficulty'] or '-':<9} z {r['depth_m']:6.1f} m "
                    f"h {r['box_height_px']:5.1f} px")
            if not r["matched"]:
                print(head + "  MISSED")
                continue
            print(head + f"  IoU 2D/BEV/3D {r['iou_2d']:.2f}/{r['iou_bev']:.2f}/{r['iou_3d']:.2f}  centre "
                         f"{r['centre_error_m']:.2f} m  depth {r['depth_error_m']:+.2f} m  yaw {r['yaw_error_deg']:.1f} deg  "
                         f"h/w/l {r['height_error_m']:+.2f}/{r['width_error_m']:+.2f}/{r['length_error_m']:+.2f} m  "
                         f"score {r['score']:.3f}")
    for key in ("shape_whl_c0_matches", "shape_whl_car_iou3d_0.5"):
        if key in report:
            s = report[key]
            a, pc = s["mean_abs_m"], s["percent_of_mean_gt"]
            print(f"shape ({s['count']} matched): W {a['width']:.3f} m ({pc['width']:.2f}%)  "
                  f"H {a['height']:.3f} m ({pc['height']:.2f}%)  L {a['length']:.3f} m ({pc['length']:.2f}%)")


def ablation_config_from_args(args: argparse.Namespace):
    """The perception of ``--ablation``: the default PerceiveConfig with the detector and weights of the
    arguments, no texture (the rows vary the fitting themselves)."""
    from perceive.config import NetworkConfig, PerceiveConfig
    from perceive.detect import detect_settings

    return PerceiveConfig(detect=detect_settings(args.detector), network=NetworkConfig(dense_weights=args.weights),
                          texture=False)


def _ablation_report(args: argparse.Namespace) -> dict:
    from benchmarks.fitting import ablation
    from perceive.pipeline import Perceiver

    root, names = ablation.check_kitti_root(Path(args.ablation), planes=args.ground == "planes")
    classes = tuple(c.strip() for c in args.classes.split(",") if c.strip())
    if classes != ("Car",):
        raise InputError("--ablation evaluates the Car class only; leave --classes at its default")
    # The default of permo perceive on a KITTI frame (KITTI size prior, camera at the rig's height).
    perceiver = Perceiver(ablation_config_from_args(args), labels=str(root / "label_2") if args.detector == "gt" else None)
    frames = ablation.load_kitti_frames(root, names, perceiver, ground=args.ground)
    rows = ablation.variants(perceiver.fitter.cfg.size_source)
    out = ablation.run_kitti(frames, perceiver, rows, args.kitti_sampling,
                             on_row=lambda r: log.info("%s: AP3D@0.5 %.1f", r["step"], r["ap3d_0.5"]))
    return {"format": "kitti-ablation", "data": str(root), "frames": len(frames), "sampling": args.kitti_sampling,
            "detector": args.detector, "weights": args.weights or "shipped", "ground": args.ground, "rows": out}


def run(args: argparse.Namespace) -> int:
    from core.fsio import check_output_file

    if args.out:
        check_output_file(args.out)
    if args.ablation:
        if args.pred or args.gt:
            raise InputError("--ablation runs perception itself: give it without --pred/--gt")
        from benchmarks.fitting.ablation import KITTI_COLUMNS, markdown_table

        report = _clean(_ablation_report(args))
        def text(_report, _args) -> None:
            print(f"KITTI fitting ablation: {report['frames']} frames of {report['data']}, Car, R40 moderate "
                  f"(recall sampling {report['sampling']}), ground {report['ground']}; medians of the cars matched at 2D IoU 0.5")
            print(markdown_table(report["rows"], KITTI_COLUMNS))

        emit(report, args, text)
        return 0
    if not args.pred or not args.gt:
        raise InputError("give --pred DIR and --gt DIR (or --ablation KITTI_DIR)")
    fmt = "kitti" if args.kitti_shortcut else (args.format if args.format != "auto" else _detect_format(Path(args.gt)))
    report = _apollo_report(args) if fmt == "apollo" else _kitti_report(args)
    report = _clean(report)
    def text(_report, _args) -> None:
        _print_text({**report, "per_object": args.per_object})

    emit(report, args, text)
    return 0
