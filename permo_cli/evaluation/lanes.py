"""``permo eval lanes``: the parser; the evaluation is :mod:`benchmarks.lanes.eval_lanes`."""

from __future__ import annotations

import argparse

from benchmarks.lanes import eval_lanes
from permo_cli.report import report_command


def add_parser(evsub: argparse._SubParsersAction) -> None:
    p = evsub.add_parser("lanes", help="lane width and lane counts from the video against synthetic roads",
                         description=eval_lanes.__doc__)
    p.add_argument("--clip", required=True, action="append", metavar="DIR",
                   help="a `permo synth video` folder (repeat for several)")
    p.add_argument("--picture", metavar="PNG", help="bird's-eye picture of the first clip's middle frame")
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", metavar="JSON", help="write the report here too")
    p.set_defaults(func=report_command(eval_lanes.run, eval_lanes.format_report, job=eval_lanes.EvalLanesJob))
