"""Fixtures for the evaluation tests."""

from __future__ import annotations

import argparse

import pytest

from perceive.cli_common import run_command
from perceive.evaluation import eval_cli


def _permo_eval(argv: list[str]) -> int:
    """Run ``permo eval ...`` through the same parser structure and error boundary as ``permo``
    (only the eval parser is built, so other commands' modules are not imported)."""
    parser = argparse.ArgumentParser(prog="permo")
    sub = parser.add_subparsers(dest="command")
    eval_cli.add_parser(sub)
    args = parser.parse_args(["eval", *argv])
    return run_command("permo eval", args.func, args)


@pytest.fixture
def permo_eval():
    return _permo_eval
