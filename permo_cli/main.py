"""Entry points: ``permo-capture`` (the main job) and ``permo`` (the other tools).

The command tree of ``permo`` is the static table :data:`COMMANDS` (no registry, no attachment of one
package's commands to another's): each module there exposes ``add_parser(sub)`` and sets ``func``;
command groups (``eval``, ``bench``, ``scene``, ...) list their own subcommands the same way.
``permo COMMAND ...`` imports only the module of COMMAND, so a command does not pay for the imports of
all the others (0.5 s of scipy, cv2 and the texture code for ``permo perceive``); ``permo --help``
builds the whole tree.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# OpenCV's own "[ WARN:0@...]" lines (a corrupt PNG, a truncated video) would reach stderr beside the one
# line the command prints for the same problem; read by OpenCV when it is first imported.
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")

from permo_cli.common import ArgumentParser, run_command

COMMANDS: dict[str, str] = {
    "probe": "permo_cli.probe",
    "template": "permo_cli.template",
    "basis": "permo_cli.basis",
    "scene": "permo_cli.scene",
    "eval": "permo_cli.evaluation",
    "detect": "permo_cli.detect",
    "synth": "permo_cli.synth",
    "bench": "permo_cli.bench",
    "train": "permo_cli.train",
    "train-position": "permo_cli.train_position",
    "perceive": "permo_cli.perceive",
    "batch": "permo_cli.batch",
}
"""``permo`` command -> the module that defines it, in the order ``permo --help`` lists them."""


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
    """The ``permo`` parser: with ``command`` (a key of :data:`COMMANDS`) only that command's tree."""
    parser = ArgumentParser(
        prog="permo", description="PerMO capture tools: inspect inputs, build the vehicle model, "
                                  "generate data, train, evaluate, benchmark.")
    add_version_arg(parser, "permo")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, module in COMMANDS.items():
        if command in (None, name) or command not in COMMANDS:
            importlib.import_module(module).add_parser(sub)
    return parser


def _command_of(argv: list[str]) -> str | None:
    first = argv[0] if argv else None
    return first if first in COMMANDS else None


def permo_main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_permo_parser(_command_of(argv))
    args = parser.parse_args(argv)
    return run_command("permo " + args.command, args.func, args)


def capture_main(argv: list[str] | None = None) -> int:
    from permo_cli import capture as capture_cli

    parser = capture_cli.build_parser()
    add_version_arg(parser, "permo-capture")
    args = parser.parse_args(argv)
    return run_command("permo-capture", capture_cli.command, args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(permo_main())
