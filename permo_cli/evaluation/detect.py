"""``permo eval detect``: Car recall / precision / AP50 by KITTI difficulty, and time per image."""

from __future__ import annotations

import argparse

from permo_cli.common import add_verbosity_args
from permo_cli.detect_args import add_detector_args, detector_from_args
from permo_cli.report import emit


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("detect", help="2D detection: Car recall/precision/AP50 at IoU 0.5 by difficulty, speed",
                       description="Run a detector on every image of --images that has a KITTI-format label "
                                   "file in --labels (KITTI label_2, or the synthetic dataset's label_2) and "
                                   "report Car recall, precision and AP50 (R40) at 2D IoU 0.5 for easy, "
                                   "moderate, hard and all, and the mean time per image (median of --repeats).")
    p.add_argument("--images", required=True, metavar="DIR", help="folder of images (e.g. training/image_2)")
    add_detector_args(p, labels_help="folder of <stem>.txt KITTI label files (required)")
    p.add_argument("--repeats", type=int, default=1, metavar="N", help="timed runs per image (median; default 1)")
    p.add_argument("--strict-car", action="store_true",
                   help="count only 'car' detections (default: car, bus and truck all count as Car)")
    p.add_argument("--max-images", type=int, default=None, metavar="N", help="only the first N images")
    p.add_argument("--iou", type=float, default=0.5, metavar="T", help="2D IoU threshold of a match (default 0.5)")
    p.add_argument("--tight-boxes", action="store_true",
                   help="replace each box by its instance mask's tight box where the mask is confident (runs the "
                        "dense head on the detections, as permo perceive reports boxes)")
    p.add_argument("--weights", metavar="PT", help="dense-network weights for --tight-boxes (default: shipped)")
    p.add_argument("--json", action="store_true", help="print JSON on stdout")
    add_verbosity_args(p)
    p.set_defaults(func=run)


def _tight_box_refiner(weights: str | None):
    """(image, detections) -> detections with the tight boxes of their dense results' masks."""
    import dataclasses

    import numpy as np

    from perceive.fitting.boxes import tight_box
    from perceive.network.infer import DenseHead
    from perceive.vehicle_model import load_default_model

    head = DenseHead(weights, "cpu", load_default_model().template.mesh)

    def refine(image, dets):
        h, w = image.shape[:2]
        out = []
        for d in dets:
            dense = head.predict(image, [d])
            if dense:
                d = dataclasses.replace(d, box_xyxy=tight_box(dense[0], (w, h)).box_xyxy.astype(np.float32))
            out.append(d)
        return out

    return refine


def run(args: argparse.Namespace) -> int:
    from benchmarks.detect.eval_detect import evaluate_detector
    from core.errors import InputError

    if not args.labels:
        raise InputError("--labels DIR is required (KITTI-format label_2 folder)")
    if args.repeats < 1:
        raise InputError(f"--repeats must be >= 1, got {args.repeats}")
    if not 0.0 < args.iou < 1.0:
        raise InputError(f"--iou must be in (0, 1), got {args.iou}")
    det = detector_from_args(args)
    labels = ("car",) if args.strict_car else ("car", "bus", "truck")
    refine = _tight_box_refiner(args.weights) if args.tight_boxes else None
    r = evaluate_detector(det, args.images, args.labels, repeats=args.repeats, det_labels=labels,
                          max_images=args.max_images, iou_threshold=args.iou, refine_boxes=refine)
    r["tight_boxes"] = bool(args.tight_boxes)
    r["preset"] = args.preset if r["detector"] == "ssd-mobilenet" else None
    emit(r, args, _text)
    return 0


def _text(r: dict, _args: argparse.Namespace) -> str:
    lines = [(f"{r['detector']} ({r['preset'] or '-'}) on {r['images']} images, Car at IoU {r['iou_threshold']}"
              f"{', tight boxes' if r['tight_boxes'] else ''}")]
    for d, m in r["metrics"].items():
        lines.append(f"  {d:9s} recall {m['recall']:.3f} ({m['tp']}/{m['n_gt']})  precision {m['precision']:.3f}  "
                     f"AP50(R40) {m['ap50_r40']:.3f}  median IoU {m['median_iou']:.3f}")
    lines.append(f"  time per image {r['time_per_image_s'] * 1000:.0f} ms (mean), "
                 f"{r['median_time_per_image_s'] * 1000:.0f} ms (median)")
    return "\n".join(lines)
