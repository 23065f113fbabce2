"""The ending every report command shares: the JSON report to ``--out`` (atomically), then on stdout
either that JSON (``--json``) or the command's text form of it.

A command's library function returns the report (a JSON-ready dict) and, where it has one, a text
formatter; the command function is then ``report_command(run, text)``. ``--out`` is checked before
any work, so a bad output path fails in well under a second.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Callable
from typing import Any

from core.fsio import check_output_file, write_text_atomic

Text = Callable[[dict, Any], "str | None"]
"""Text form of a report (given the command's typed job, or its arguments where it has none): returns
the text, or prints it itself and returns None."""


def typed_job(cls: type) -> Callable[[argparse.Namespace], Any]:
    """``args -> cls(...)``: the frozen job dataclass ``cls`` of a command's arguments, each field from the
    argument of its name (lists become tuples: a job is immutable)."""

    def make(args: argparse.Namespace):
        values = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if hasattr(args, f.name)}
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})

    return make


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
         indent: int | None = 2, job: Any = None) -> None:
    """Write ``report`` to the report file when given; print it as JSON with ``args.json``, else as text.

    The report file is ``args.out`` unless ``out`` names another (``--report``), or None where the
    command's ``--out`` is not a report (a dataset folder, a weights file). ``indent`` of the JSON;
    ``job``: the typed job ``text`` is given instead of ``args``, where the command has one."""
    dumped = json.dumps(report, indent=indent)
    path = getattr(args, "out", None) if out is ARGS_OUT else out
    if path:
        write_text_atomic(path, dumped + "\n")
    if getattr(args, "json", False):
        print(dumped)
        return
    shown = text(report, args if job is None else job)
    if shown is not None:
        print(shown)


def report_command(run: Callable[[Any], dict], text: Text = key_values,
                   job: Callable[[argparse.Namespace], Any] | None = None) -> Callable[[argparse.Namespace], int]:
    """The command function of a report command: check ``--out``, make the typed job of the arguments
    (``job``: a job dataclass, or a function of the arguments; None: ``run`` takes the arguments, for
    commands of the CLI layer itself), run it, emit the report; exit status 0."""
    make = typed_job(job) if dataclasses.is_dataclass(job) else job

    def command(args: argparse.Namespace) -> int:
        check_out(args)
        value = args if make is None else make(args)
        emit(run(value), args, text, job=None if make is None else value)
        return 0

    command.__name__ = command.__qualname__ = getattr(run, "__name__", "command")
    command.__doc__ = run.__doc__
    command.__wrapped__ = run
    return command
