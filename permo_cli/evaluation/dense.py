"""``permo eval dense``: the parser; the evaluation is :mod:`benchmarks.network.eval_dense`."""

from __future__ import annotations

import argparse

from benchmarks.network import eval_dense
from permo_cli.common import add_verbosity_args
from permo_cli.report import report_command


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dense", help="dense head on held-out synthetic data (mask AP, part mIoU, UV, type)",
                       description=eval_dense.__doc__)
    p.add_argument("--data", required=True, metavar="DIR", help="a `permo synth images` folder (held-out seed)")
    p.add_argument("--weights", metavar="PT", help="weights (default: shipped)")
    p.add_argument("--position-weights", metavar="PT", help="learned position regressor (default: shipped)")
    p.add_argument("--max-images", type=int, default=100)
    p.add_argument("--min-visible-px", type=int, default=100)
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", metavar="JSON")
    add_verbosity_args(p)
    p.set_defaults(func=report_command(eval_dense.run, job=eval_dense.EvalDenseJob))
