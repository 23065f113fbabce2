"""``permo eval``: evaluation commands, one sub-subcommand per metric family.

Sub-subcommands are listed explicitly in :data:`EVAL_SUBCOMMANDS` (no registry), the same pattern as
``scenes/cli.py``: each module exposes ``add_parser(sub)`` and sets ``func`` on its parser. Other
work adds e.g. ``permo eval dense`` or ``permo eval track`` by appending its module path here.
"""

from __future__ import annotations

import argparse
import importlib

EVAL_SUBCOMMANDS: tuple[str, ...] = (
    "perceive.evaluation.pose_cli",
    "perceive.evaluation.masks_cli",
    "perceive.evaluation.real_masks_cli",
    "perceive.evaluation.real_parts_cli",
    "perceive.detect.eval_detect_cli",
    "benchmarks.fitting.eval_fit",
    "benchmarks.network.eval_dense",
    "perceive.texture.eval_cli",
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate results against ground truth (pose, masks, ...)",
                       description="Evaluate predictions with the metrics of docs/design.md#metrics.")
    evsub = p.add_subparsers(dest="eval_command", metavar="METRIC")
    evsub.required = True
    for module in EVAL_SUBCOMMANDS:
        importlib.import_module(module).add_parser(evsub)
