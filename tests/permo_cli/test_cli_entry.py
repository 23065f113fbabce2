"""The entry points: --version, and `permo COMMAND` building only that command's part of the tree."""

from __future__ import annotations

import argparse
import subprocess
from importlib.metadata import version

import pytest

from permo_cli.main import COMMANDS, build_permo_parser
from tests.cli_probe import BIN


@pytest.mark.parametrize("prog", ["permo", "permo-capture"])
def test_version(prog):
    r = subprocess.run([str(BIN / prog), "--version"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"{prog} {version('permo-capture')}"


def _tree(parser: argparse.ArgumentParser) -> dict:
    """Nested {subcommand: tree} and the option strings of every parser."""
    out = {"options": sorted(s for a in parser._actions for s in a.option_strings)}
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            out.update({name: _tree(p) for name, p in a.choices.items()})
    return out


def test_each_command_alone_builds_the_same_tree_as_the_whole():
    whole = _tree(build_permo_parser())
    assert [k for k in whole if k != "options"] == list(COMMANDS)  # the static table is the whole tree, in order
    for name in COMMANDS:
        alone = _tree(build_permo_parser(name))
        assert alone[name] == whole[name], name
        assert set(alone) == {"options", name}


def test_group_tables_name_their_subcommands():
    from permo_cli.evaluation import EVAL_COMMANDS

    eval_tree = _tree(build_permo_parser("eval"))["eval"]
    assert [k for k in eval_tree if k != "options"] == list(EVAL_COMMANDS)


def test_fast_path_is_taken(monkeypatch):
    from permo_cli import main as cli

    seen = []
    real = cli.build_permo_parser
    monkeypatch.setattr(cli, "build_permo_parser", lambda command=None: seen.append(command) or real(command))
    with pytest.raises(SystemExit):
        cli.permo_main(["perceive", "--help"])
    with pytest.raises(SystemExit):
        cli.permo_main(["--help"])
    assert seen == ["perceive", None]


def _options(parser: argparse.ArgumentParser, path: str):
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                yield from _options(sp, f"{path} {name}")
        else:
            yield path, a


def test_overwrite_and_detector_say_what_they_do():
    from permo_cli import capture as capture_cli

    seen = 0
    for parser, prog in ((build_permo_parser(), "permo"), (capture_cli.build_parser(), "permo-capture")):
        for path, action in _options(parser, prog):
            if {"--overwrite", "--detector"} & set(action.option_strings):
                seen += 1
                assert action.help and len(action.help) > 10, f"{path} {action.option_strings[0]} has no help"
    assert seen >= 4
