"""``permo detect``: vehicle boxes in one image, as JSON and/or an overlay to look at."""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2

from core.errors import InputError
from core.frames import _read_image_rgb
from core.fsio import atomic_path, check_output_file
from core.log import get_logger
from permo_cli.common import add_verbosity_args
from permo_cli.detect_args import add_detector_args, detector_from_args
from permo_cli.report import emit

log = get_logger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("detect", help="detect vehicles (car, bus, truck) in one image",
                       description="Run a detection backend on one image; print the boxes, write them as "
                                   "JSON (--out) and draw them (--viz). For the recall measurement see "
                                   "`permo eval detect`.")
    p.add_argument("image", help="image file (png, jpg, ...)")
    add_detector_args(p, labels_help="gt backend: label_2 folder or label .txt (ground truth drawn "
                                     "in white on --viz when given)")
    p.add_argument("--out", metavar="FILE.json", help="write the detections as JSON")
    p.add_argument("--viz", metavar="FILE.png", help="write an overlay image (boxes, scores, tiles)")
    p.add_argument("--json", action="store_true", help="print JSON on stdout")
    add_verbosity_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    path = Path(args.image)
    if not path.is_file():
        raise InputError(f"image {path} not found")
    for out in (args.out, args.viz):
        if out:
            check_output_file(out)
    img = _read_image_rgb(path)
    if img is None:
        from core.frames import undecodable_image

        raise InputError(undecodable_image(path))
    det = detector_from_args(args)
    dets = det.detect(img, frame_id=path.stem)
    result = {"image": str(path), "width": img.shape[1], "height": img.shape[0], "detector": det.name,
              "preset": args.preset if det.name == "ssd-mobilenet" else None,
              "detections": [{"box_xyxy": [round(float(v), 2) for v in d.box_xyxy], "score": round(d.score, 4),
                              "label": d.label} for d in dets]}
    if args.viz:
        from perceive.detect.base import tile_boxes
        from perceive.detect.viz import draw_detections

        gt = None
        if args.labels and det.name != "gt":
            from perceive.detect.gt import GtDetector

            gt = [d.box_xyxy for d in GtDetector(args.labels).detect(None, frame_id=path.stem)]
        tiles = tile_boxes(img.shape[1], img.shape[0], det.config) if hasattr(det, "config") else None
        overlay = draw_detections(img, dets, gt_boxes=gt, tiles=tiles)
        with atomic_path(args.viz) as tmp:
            if not cv2.imwrite(str(tmp), cv2.cvtColor(overlay, cv2.COLOR_RGB2BGR)):
                raise InputError(f"cannot write {args.viz}: use a .png or .jpg name")

    def text(_report: dict, _args: argparse.Namespace) -> None:
        for d in dets:
            x1, y1, x2, y2 = d.box_xyxy
            print(f"{d.label:5s} {d.score:.2f}  {x1:7.1f} {y1:6.1f} {x2:7.1f} {y2:6.1f}")
        log.info("%d vehicles in %s (%s)", len(dets), path.name, det.name)

    emit(result, args, text)
    return 0
