"""``permo eval``: evaluation commands, one subcommand per metric family, in the order of :data:`EVAL_COMMANDS`
(``permo eval --help`` lists them so). Each module is the parser of one subcommand (``add_parser``),
over a driver in :mod:`benchmarks`.
"""

from __future__ import annotations

import argparse
import importlib

EVAL_COMMANDS: dict[str, str] = {
    "pose": "permo_cli.evaluation.pose",
    "masks": "permo_cli.evaluation.masks",
    "real-masks": "permo_cli.evaluation.real_masks",
    "real-parts": "permo_cli.evaluation.real_parts",
    "detect": "permo_cli.evaluation.detect",
    "fit": "permo_cli.evaluation.fit",
    "dense": "permo_cli.evaluation.dense",
    "texture": "permo_cli.evaluation.texture",
    "track": "permo_cli.evaluation.track",
    "ego": "permo_cli.evaluation.ego",
    "capture": "permo_cli.evaluation.capture",
    "lanes": "permo_cli.evaluation.lanes",
    "ground": "permo_cli.evaluation.ground",
}
"""``permo eval`` subcommand -> the module that defines it."""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate results against ground truth (pose, masks, ...)",
                       description="Evaluate predictions with the metrics of docs/design.md#metrics.")
    evsub = p.add_subparsers(dest="eval_command", metavar="METRIC")
    evsub.required = True
    for module in EVAL_COMMANDS.values():
        importlib.import_module(module).add_parser(evsub)
