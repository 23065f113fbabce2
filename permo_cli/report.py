"""The ending every report command shares: the JSON report to ``--out`` (atomically), then on stdout
either that JSON (``--json``) or the command's text form of it.

A command's library function returns the report (a JSON-ready dict) and, where it has one, a text
formatter; the command function is then ``report_command(run, text)``. ``--out`` is checked before
any work, so a bad output path fails in well under a second.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable

from core.fsio import check_output_file, write_text_atomic

Text = Callable[[dict, argparse.Namespace], "str | None"]
"""Text form of a report (given the command's arguments too): returns the text, or prints it itself
and returns None."""


def key_values(report: dict, args: argparse.Namespace | None = None) -> str:
    """One ``key: value`` line per entry (the plain form of the benchmarks' reports)."""
    return "\n".join(f"{k}: {v}" for k, v in report.items())


def check_out(args: argparse.Namespace) -> None:
    """Fail on a bad ``--out`` now (before any work), where the command has one."""
    if getattr(args, "out", None):
        check_output_file(args.out)


class _ArgsOut:
    def __repr__(self) -> str:
        return "ARGS_OUT"


ARGS_OUT = _ArgsOut()
"""Default report file of :func:`emit`: the command's ``--out``."""


def as_json(report: dict, args: argparse.Namespace | None = None) -> str:
    """The report as indented JSON (the text form of commands that always print JSON)."""
    return json.dumps(report, indent=2)


def emit(report: dict, args: argparse.Namespace, text: Text = key_values, *, out: str | _ArgsOut | None = ARGS_OUT,
         indent: int | None = 2) -> None:
    """Write ``report`` to the report file when given; print it as JSON with ``args.json``, else as text.

    The report file is ``args.out`` unless ``out`` names another (``--report``), or None where the
    command's ``--out`` is not a report (a dataset folder, a weights file). ``indent`` of the JSON."""
    dumped = json.dumps(report, indent=indent)
    path = getattr(args, "out", None) if out is ARGS_OUT else out
    if path:
        write_text_atomic(path, dumped + "\n")
    if getattr(args, "json", False):
        print(dumped)
        return
    shown = text(report, args)
    if shown is not None:
        print(shown)


def report_command(run: Callable[[argparse.Namespace], dict], text: Text = key_values
                   ) -> Callable[[argparse.Namespace], int]:
    """The command function of a report command: check ``--out``, run, emit the report; exit status 0."""

    def command(args: argparse.Namespace) -> int:
        check_out(args)
        emit(run(args), args, text)
        return 0

    command.__name__ = command.__qualname__ = getattr(run, "__name__", "command")
    command.__doc__ = run.__doc__
    command.__wrapped__ = run
    return command
