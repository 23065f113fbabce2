"""``permo eval ego``: the parser; the evaluation is :mod:`benchmarks.tracking.eval_ego`."""

from __future__ import annotations

import argparse

from benchmarks.tracking import eval_ego
from permo_cli.report import report_command


def add_parser(evsub: argparse._SubParsersAction) -> None:
    p = evsub.add_parser("ego", help="visual odometry drift on a synthetic clip with known camera poses",
                         description=eval_ego.__doc__)
    p.add_argument("--clip", required=True, metavar="DIR", help="a `permo synth video --ego-motion` folder")
    p.add_argument("--bundle", choices=("on", "off"), default=None,
                   help="sliding-window bundle adjustment over the odometry (default: EgoMotionConfig.bundle)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=report_command(eval_ego.run, job=eval_ego.EvalEgoJob))
