"""Entry points: ``permo-capture`` (the main job) and ``permo`` (the other tools).

Subcommands are listed explicitly below (no registry): each module exposes ``add_parser(sub)`` and
sets ``func``. ``permo COMMAND ...`` imports only the modules of COMMAND (:data:`COMMAND_MODULES`), so
a command does not pay for the imports of all the others (0.5 s of scipy, cv2 and the texture code
for ``permo perceive``); ``permo --help`` and commands missing from that table build the whole tree.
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
    "benchmarks.capture.eval_capture",  # attaches `permo eval capture` (runs the capture, so it lives in scenes/)
    "perceive.detect.detect_cli",
    "perceive.synth.synth_cli",
    "perceive.bench_cli",
    "benchmarks.capture.bench_capture",  # attaches `permo bench capture`; must follow perceive.bench_cli
    "perceive.network.train_cli",
    "perceive.network.train_position_cli",
    "perceive.perceive_cli",
    "scenes.batch_cli",
)


COMMAND_MODULES: dict[str, tuple[str, ...]] = {
    "probe": ("perceive.probe_cli",),
    "template": ("perceive.vehicle_model.template_cli",),
    "basis": ("perceive.vehicle_model.basis_cli",),
    "scene": ("scenes.scene_cli",),
    "eval": ("perceive.evaluation.eval_cli", "tracking.eval_cli", "benchmarks.capture.eval_capture"),
    "detect": ("perceive.detect.detect_cli",),
    "synth": ("perceive.synth.synth_cli",),
    "bench": ("perceive.bench_cli", "benchmarks.capture.bench_capture"),
    "train": ("perceive.network.train_cli",),
    "train-position": ("perceive.network.train_position_cli",),
    "perceive": ("perceive.perceive_cli",),
}
"""Top-level command -> the modules of PERMO_SUBCOMMANDS that register it or attach to it (a test
checks each against the whole tree)."""


def version_string(prog: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("permo-capture")
    except PackageNotFoundError:  # run from a checkout that was never pip-installed
        v = "unknown (not installed)"
    return f"{prog} {v}"


def add_version_arg(parser: argparse.ArgumentParser, prog: str) -> None:
    parser.add_argument("--version", action="version", version=version_string(prog),
                        help="print the version and exit")


def build_permo_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``permo`` parser: with ``command`` (a key of COMMAND_MODULES) only that command's tree."""
    parser = ArgumentParser(
        prog="permo", description="PerMO capture tools: inspect inputs, build the vehicle model, "
                                  "generate data, train, evaluate, benchmark.")
    add_version_arg(parser, "permo")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    wanted = COMMAND_MODULES.get(command) if command else None
    for module in PERMO_SUBCOMMANDS:
        if wanted is None or module in wanted:  # the listed order is kept: attachers follow their group
            importlib.import_module(module).add_parser(sub)
    return parser


def _command_of(argv: list[str]) -> str | None:
    first = argv[0] if argv else None
    return first if first in COMMAND_MODULES else None


def permo_main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_permo_parser(_command_of(argv))
    args = parser.parse_args(argv)
    return run_command("permo " + args.command, args.func, args)


def capture_main(argv: list[str] | None = None) -> int:
    from scenes import capture_cli

    parser = capture_cli.build_parser()
    add_version_arg(parser, "permo-capture")
    args = parser.parse_args(argv)
    return run_command("permo-capture", capture_cli.run, args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(permo_main())
