"""Entry points: ``permo-capture`` (the main job) and ``permo`` (the other tools).

Subcommands are listed explicitly below (no registry): each module exposes ``add_parser(sub)`` and
sets ``func``. Modules are imported lazily per command so ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from perceive.cli_common import ArgumentParser, run_command

# (subcommand module, one-line summary used before the module is imported)
PERMO_SUBCOMMANDS: tuple[str, ...] = (
    "perceive.probe_cli",
    "perceive.vehicle_model.template_cli",
    "perceive.vehicle_model.basis_cli",
    "scenes.scene_cli",
    "perceive.evaluation.eval_cli",
    "tracking.eval_cli",  # attaches `permo eval track`; must follow perceive.evaluation.eval_cli
    "scenes.eval_capture",  # attaches `permo eval capture` (runs the capture, so it lives in scenes/)
    "perceive.detect.detect_cli",
    "perceive.synth.synth_cli",
    "perceive.bench_cli",
    "scenes.bench_capture",  # attaches `permo bench capture`; must follow perceive.bench_cli
    "perceive.network.train_cli",
    "perceive.network.train_position_cli",
    "perceive.perceive_cli",
)


def build_permo_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="permo", description="PerMO capture tools: inspect inputs, build the vehicle model, "
                                  "generate data, train, evaluate, benchmark.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in PERMO_SUBCOMMANDS:
        importlib.import_module(module).add_parser(sub)
    return parser


def permo_main(argv: list[str] | None = None) -> int:
    parser = build_permo_parser()
    args = parser.parse_args(argv)
    return run_command("permo " + args.command, args.func, args)


def capture_main(argv: list[str] | None = None) -> int:
    from scenes import capture_cli

    parser = capture_cli.build_parser()
    args = parser.parse_args(argv)
    return run_command("permo-capture", capture_cli.run, args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(permo_main())
