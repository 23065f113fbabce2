"""``permo eval masks``: COCO mask mAP / AP50 / AP75 of a COCO results file."""

from __future__ import annotations

import argparse

from permo_cli.common import add_verbosity_args
from permo_cli.report import emit


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("masks", help="COCO instance-mask mAP, AP50, AP75 (pycocotools)",
                       description="Score instance masks with COCOeval (iouType segm). Ground truth: a COCO "
                                   "instances JSON; predictions: a COCO results JSON list with RLE or polygon "
                                   "segmentations and scores.")
    p.add_argument("--pred", required=True, metavar="FILE", help="COCO results JSON")
    p.add_argument("--gt", required=True, metavar="FILE", help="COCO instances JSON")
    p.add_argument("--json", action="store_true", help="print JSON on stdout")
    add_verbosity_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from benchmarks.metrics.masks import mask_ap_from_files

    r = mask_ap_from_files(args.gt, args.pred)
    def text(_report, _args) -> None:
        print(f"mask mAP {r.map:.2f}  AP50 {r.ap50:.2f}  AP75 {r.ap75:.2f}  ({r.num_det} detections, "
              f"{r.num_gt} ground-truth instances)")

    emit(r.to_dict(), args, text)
    return 0
