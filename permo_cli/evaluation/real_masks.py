"""``permo eval real-masks``: instance-mask quality of the dense head on a real photo with an
instance-id map (e.g. a Cityscapes ``*_gtFine_instanceIds.png``).

Two box sources, reported side by side:

* ``gt``: boxes around each ground-truth instance, so the number measures the synthetic-trained
  dense head alone on a real image;
* ``detector``: the configured detector's boxes (the product as a user runs it).

For each ground-truth instance the best-overlapping predicted mask gives its IoU (0 when nothing
overlaps); COCO mask AP (pycocotools) scores the predicted set. ``--viz`` writes the overlay.
"""

from __future__ import annotations

import argparse

import numpy as np

from core.errors import InputError
from perceive.detect import DEFAULT_DETECTOR, DETECTOR_NAMES
from perceive.detect import PRESETS as DETECTOR_PRESETS
from permo_cli.common import add_verbosity_args
from permo_cli.report import emit


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("real-masks", help="mask IoU of the dense head on a real photo with instance labels",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("image", help="RGB photo")
    p.add_argument("--instances", required=True, metavar="PNG", help="instance-id map of the same size")
    p.add_argument("--label-div", type=int, default=1000,
                   help="instance ids are label * this + k (Cityscapes: 1000); 0: every non-zero id")
    p.add_argument("--label", type=int, default=26, help="label of the class to score (Cityscapes car: 26)")
    p.add_argument("--min-px", type=int, default=50, help="ground-truth instances smaller than this are skipped")
    p.add_argument("--detector", default=DEFAULT_DETECTOR, choices=DETECTOR_NAMES,
                   help="detector for the 'detector' box source")
    p.add_argument("--detector-preset", default="default", choices=tuple(DETECTOR_PRESETS))
    p.add_argument("--weights", metavar="PT", help="dense-network weights (default: shipped)")
    p.add_argument("--viz", metavar="PNG", help="write an overlay (detector boxes) here")
    p.add_argument("--json", action="store_true")
    add_verbosity_args(p)
    p.set_defaults(func=run)


def _paint(dense, shape) -> list[np.ndarray]:
    from perceive.dense_maps import mask_in_image

    return [mask_in_image(d, *shape) for d in dense]


def score(pred_masks: list[np.ndarray], gt_masks: list[np.ndarray], scores: list[float]) -> dict:
    """Per-instance best IoU, their mean, and COCO mask AP of the predictions."""
    from benchmarks.metrics.masks import MaskInstance, mask_ap

    ious = []
    for g in gt_masks:
        best = 0.0
        for m in pred_masks:
            union = np.logical_or(g, m).sum()
            if union:
                best = max(best, float(np.logical_and(g, m).sum() / union))
        ious.append(best)
    ap = mask_ap({"img": [MaskInstance(m, score=s) for m, s in zip(pred_masks, scores)]},
                 {"img": [MaskInstance(g) for g in gt_masks]})
    return {"instance_iou": [round(i, 4) for i in ious], "mean_iou": float(np.mean(ious)) * 100,
            "mask_ap50": ap.ap50, "mask_map": ap.map, "predicted": len(pred_masks)}


def run(args: argparse.Namespace) -> int:
    import cv2

    from benchmarks.metrics.masks import masks_from_instance_map
    from core.types import Detection
    from perceive.detect import make_detector
    from perceive.network.infer import DenseHead
    from perceive.vehicle_model import load_default_model

    bgr = cv2.imread(args.image, cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"{args.image}: not a readable image")
    inst = cv2.imread(args.instances, cv2.IMREAD_UNCHANGED)
    if inst is None or inst.ndim != 2:
        raise InputError(f"{args.instances}: not a single-channel instance-id image")
    if inst.shape != bgr.shape[:2]:
        raise InputError(f"{args.instances} is {inst.shape[1]}x{inst.shape[0]} but the image is "
                         f"{bgr.shape[1]}x{bgr.shape[0]}")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    gts = [g for g in masks_from_instance_map(inst, label_div=args.label_div or None, label=args.label)
           if g.mask.sum() >= args.min_px]
    if not gts:
        raise InputError(f"{args.instances}: no instance of label {args.label} with at least {args.min_px} pixels")
    gt_masks = [g.mask for g in gts]
    head = DenseHead(args.weights, "cpu", load_default_model().template.mesh)
    result = {"image": args.image, "gt_instances": len(gt_masks), "weights": str(head.path)}
    gt_boxes = []
    for g in gt_masks:
        ys, xs = np.nonzero(g)
        gt_boxes.append(Detection(np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], np.float64), 1.0, "car", "gt"))
    dense = head.predict(rgb, gt_boxes)
    result["gt_boxes"] = score(_paint(dense, rgb.shape[:2]), gt_masks, [1.0] * len(dense))
    dets = make_detector(args.detector, args.detector_preset).detect(rgb)
    dense_det = head.predict(rgb, dets)
    result["detector_boxes"] = score(_paint(dense_det, rgb.shape[:2]), gt_masks, [d.score for d in dets])
    result["detector"] = args.detector
    if args.viz:
        from perceive.viz import overlay, write_png

        vis = overlay(rgb, dense_det, [], None)
        for d in dets:
            b = d.box_xyxy.astype(int)
            cv2.rectangle(vis, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), (255, 255, 255), 1)
        for g in gt_masks:  # ground-truth outlines in yellow
            cs, _ = cv2.findContours(g.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(vis, cs, -1, (255, 230, 0), 1)
        write_png(args.viz, vis)
    def text(_report, _args) -> None:
        for src in ("gt_boxes", "detector_boxes"):
            r = result[src]
            print(f"{src}: mean IoU {r['mean_iou']:.1f} over {len(gt_masks)} instances "
                  f"(per instance {r['instance_iou']}), mask AP50 {r['mask_ap50']:.1f}, mAP {r['mask_map']:.1f}, "
                  f"{r['predicted']} predicted")

    emit(result, args, text)
    return 0
