"""``permo eval ground``: the parser; the evaluation is :mod:`benchmarks.fitting.eval_ground`."""

from __future__ import annotations

import argparse

from benchmarks.fitting import eval_ground
from perceive.detect import DETECTOR_NAMES
from perceive.fitting.size_priors import SIZE_SOURCES
from permo_cli.common import add_verbosity_args
from permo_cli.report import report_command


def add_parser(evsub: argparse._SubParsersAction) -> None:
    p = evsub.add_parser("ground", help="camera height and pitch from the vehicles of KITTI frames against their "
                                        "LiDAR road planes", description=eval_ground.__doc__,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kitti", required=True, metavar="DIR",
                   help="a KITTI object folder with image_2, calib, label_2 and planes")
    p.add_argument("--detector", default="ssd-mobilenet", choices=DETECTOR_NAMES,
                   help="2D detection backend (gt: the folder's label_2 boxes)")
    p.add_argument("--size-prior", default="kitti", choices=("none", *SIZE_SOURCES),
                   help="metric size prior of the fits (default kitti, as permo-capture on real video)")
    p.add_argument("--contact", default="anchored", choices=("anchored", "centre"),
                   help="a vehicle's road point: on its box's bottom row (anchored, default) or the fitted "
                        "box's bottom centre")
    p.add_argument("--json", action="store_true", help="print JSON on stdout")
    p.add_argument("--out", metavar="FILE", help="also write the JSON report to FILE")
    add_verbosity_args(p)
    p.set_defaults(func=report_command(eval_ground.run, eval_ground.format_report, job=eval_ground.EvalGroundJob))
