"""tools/readme_results.py and docs/results.md: every section has its block, every table of the document
lies in a block, the README's headline figures are in the blocks they link, --check finds a changed
figure; and every command the script runs is one the command-line tools accept (parsed by the real
parsers, so a renamed option fails here, not an hour into a regeneration run)."""

from __future__ import annotations

import importlib.util
import re
import shlex
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _results_module():
    spec = importlib.util.spec_from_file_location("readme_results", ROOT / "tools" / "readme_results.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("readme_results", mod)  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return sys.modules["readme_results"]


rr = _results_module()
README = (ROOT / "README.md").read_text(encoding="utf-8")
RESULTS = (ROOT / "docs" / "results.md").read_text(encoding="utf-8")


def test_every_section_has_one_block():
    for s in rr.SECTIONS:
        assert RESULTS.count(f"<!-- results:{s.name} -->") == 1, s.name
        assert RESULTS.count(f"<!-- /results:{s.name} -->") == 1, s.name
    names = set(re.findall(r"<!-- results:([\w-]+) -->", RESULTS))
    assert names == {s.name for s in rr.SECTIONS}, "a block without a section: remove it or add the section"


def test_every_table_lies_in_a_block():
    outside = re.sub(r"<!-- results:([\w-]+) -->.*?<!-- /results:\1 -->", "", RESULTS, flags=re.DOTALL)
    assert rr.results_tables(RESULTS), "docs/results.md has no tables at all"
    assert rr.results_tables(outside) == [], "a table outside the generated blocks cannot be regenerated"


def test_readme_figures_are_in_the_linked_blocks():
    claims = rr.readme_claims(README)
    assert len(claims) >= 6, "the README's results table should link its figures to docs/results.md"
    assert all(figs for _, _, figs in claims), "every README results row states a figure"
    assert rr.readme_mismatches(README, RESULTS) == []


def test_readme_mismatch_is_found():
    fake_results = "<!-- results:demo -->\nMOTA 0.85 at 2.1 frames/s\n<!-- /results:demo -->\n"
    good = "| capture | MOTA 0.85 | [demo](docs/results.md#demo) |\n"
    assert rr.readme_mismatches(good, fake_results) == []
    bad = good.replace("0.85", "0.86")
    assert rr.readme_mismatches(bad, fake_results) == ["README 'capture': 0.86 not in docs/results.md#demo"]
    assert "has no block" in rr.readme_mismatches(good.replace("#demo", "#nope"), fake_results)[0]


def test_compare_outputs_tolerates_timings_only():
    old = "HOTA 0.7692  MOTA 0.8435\nper frame 120 ms  peak 600 MB\nin /tmp/readme_results.ab12/x 2026-12-25 06:01\n"
    assert rr.compare_outputs(old, old.replace("120 ms", "180 ms").replace("ab12", "zz99")) == []
    assert rr.compare_outputs(old, old.replace("120 ms", "400 ms")) != []  # beyond the factor of 2
    assert rr.compare_outputs(old, old.replace("0.8435", "0.8436")) == []  # the last printed digit
    assert rr.compare_outputs(old, old.replace("0.8435", "0.8440")) != []
    assert rr.compare_outputs(old, old + "one more line 3\n") != []
    # A table's timing column (under "fps") is a timing, its other columns are not; the load is no figure.
    table = "tracker  HOTA  IDSW  fps\npermo kitti  0.7937  0  486\n"
    assert rr.compare_outputs(table, table.replace("486", "900")) == []
    assert rr.compare_outputs(table, table.replace("486", "1200")) != []
    assert rr.compare_outputs(table, table.replace("  0  ", "  2  ")) != []
    assert rr.compare_outputs("1.9 images/s, load average 5.9", "1.8 images/s, load average 2.4") == []


def test_check_section_compares_a_generated_block():
    s = rr.SECTIONS[0]
    runs = [rr.Run(c, "value 1.25\n", 0, 1.0) for c in s.commands]
    body = rr.render_block(s, runs, "0.5")
    doc = f"<!-- results:{s.name} -->\n{body}<!-- /results:{s.name} -->\n"
    assert rr.check_section(s, runs, doc) == []
    changed = [rr.Run(c, "value 1.50\n", 0, 1.0) for c in s.commands]
    assert rr.check_section(s, changed, doc)
    recorded = doc.replace(body, rr.RECORDED + "\nold\n")
    assert "recorded, not generated" in rr.check_section(s, runs, recorded)[0]


def test_block_replacement_keeps_the_rest():
    doc = "intro\n<!-- results:a -->\nold\n<!-- /results:a -->\noutro\n"
    assert rr.replace_block(doc, "a", "new\n") == "intro\n<!-- results:a -->\nnew\n<!-- /results:a -->\noutro\n"
    with pytest.raises(KeyError):
        rr.replace_block(doc, "b", "x")


def test_section_names_are_unique_and_listed(capsys):
    names = [s.name for s in rr.SECTIONS]
    assert len(names) == len(set(names))
    assert rr.main(["--list"]) == 0
    out = capsys.readouterr().out
    assert all(n in out for n in names)


def test_unknown_section_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as e:
        rr.main(["--check", "--only", "no-such-section"])
    assert e.value.code == 2
    assert "no-such-section" in capsys.readouterr().err


_SPLIT = re.compile(r"&&|\|\||;|\bdo\b|\bdone\b")


def _invocations(command: str) -> list[list[str]]:
    """argv of every permo / permo-capture call in one shell line, with $VARS as placeholder paths."""
    text = re.sub(r"\$\([^)]*\)", "x", command)
    text = re.sub(r"\$[A-Za-z_]+", "/placeholder", text)
    calls = []
    for part in _SPLIT.split(text):
        argv = shlex.split(part.strip())
        if argv and argv[0] in ("permo", "permo-capture"):
            calls.append(argv)
    return calls


def test_invocations_are_found_in_compound_lines():
    calls = _invocations(rr.KITTI_PERCEIVE)
    assert [c[:2] for c in calls] == [["permo", "perceive"]]
    assert calls[0][2] == "/placeholder" and calls[0][3] == "--intrinsics"  # the loop's $f, then its option
    assert [c[:2] for c in _invocations(rr.VAL)] == [["permo", "synth"]]


def test_every_command_is_accepted_by_the_command_line():
    from permo_cli import capture as capture_cli
    from permo_cli.main import build_permo_parser

    seen = 0
    for s in rr.SECTIONS:
        for command in s.commands:
            for argv in _invocations(command):
                parser = (capture_cli.build_parser() if argv[0] == "permo-capture"
                          else build_permo_parser(argv[1]))
                try:
                    parser.parse_args(argv[1:])
                except SystemExit as e:  # the project's parsers exit 2 on a usage error
                    pytest.fail(f"section {s.name}: `{' '.join(argv)}` is refused by the parser (exit {e.code})")
                seen += 1
    assert seen >= 40
