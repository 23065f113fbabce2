"""No function in the product, measurement or command line is over about 80 lines (issue 18): a long function is split into named
stages. Checked on the source with ``ast``; a data table may stay long, and is then named below with
its reason.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PRODUCT = ("core", "perceive", "synth", "training", "tracking", "assets_out", "scenes")
CHECKED = (*PRODUCT, "benchmarks", "permo_cli")
"""The packages checked: the product, measurement and the command line."""
MAX_LINES = 80
"""Lines of a function, ``def`` to its last line (docstring and comments included)."""

ALLOWED: dict[str, str] = {}
"""``path:qualified.name`` -> why it may be longer (data tables only); empty today."""


def _lengths(node: ast.AST, prefix: str = ""):
    """(qualified name, lines) of every function in ``node``, methods and nested functions included."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield prefix + child.name, child.end_lineno - child.lineno + 1
            yield from _lengths(child, prefix + child.name + ".")
        elif isinstance(child, ast.ClassDef):
            yield from _lengths(child, prefix + child.name + ".")
        else:
            yield from _lengths(child, prefix)


def long_functions(root: Path = REPO, max_lines: int = MAX_LINES) -> dict[str, int]:
    """``path:qualified.name`` -> its length in lines, for every function of :data:`CHECKED` under
    ``root`` over ``max_lines``."""
    out: dict[str, int] = {}
    for top in CHECKED:
        for path in sorted((root / top).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            for name, n in _lengths(ast.parse(path.read_text(encoding="utf-8"))):
                if n > max_lines:
                    out[f"{rel}:{name}"] = n
    return out


def not_allowed(long: dict[str, int], allowed: dict[str, str]) -> dict[str, int]:
    """The long functions of ``long`` that ``allowed`` does not name."""
    return {k: n for k, n in long.items() if k not in allowed}


def stale_allowances(long: dict[str, int], allowed: dict[str, str]) -> set[str]:
    """Names in ``allowed`` that are not (or no longer) long functions."""
    return set(allowed) - set(long)


def test_no_long_functions_in_the_product():
    long = not_allowed(long_functions(), ALLOWED)
    assert not long, ("split into named stages, or, for a data table, name it in ALLOWED: "
                      + ", ".join(f"{k} ({n} lines)" for k, n in sorted(long.items())))


def test_allow_list_names_only_long_functions_that_exist():
    stale = stale_allowances(long_functions(), ALLOWED)
    assert not stale, f"ALLOWED names functions that are no longer long (or gone): {sorted(stale)}"


def _tree_with_a_long_function(root: Path, top: str) -> Path:
    pkg = root / top
    pkg.mkdir()
    (pkg / "m.py").write_text("def long():\n" + "    x = 1\n" * 90 + "\n\ndef short():\n    pass\n")
    return root


def test_a_long_function_not_on_the_allow_list_is_reported(tmp_path):
    long = long_functions(_tree_with_a_long_function(tmp_path, "scenes"))
    assert not_allowed(long, {}) == {"scenes/m.py:long": 91}
    assert not_allowed(long, {"scenes/m.py:other": "a table"}) == {"scenes/m.py:long": 91}
    assert not_allowed(long, {"scenes/m.py:long": "a table"}) == {}


def test_a_stale_allowance_is_reported(tmp_path):
    long = long_functions(_tree_with_a_long_function(tmp_path, "perceive"))
    assert stale_allowances(long, {"perceive/m.py:short": "a table"}) == {"perceive/m.py:short"}
    assert stale_allowances(long, {"perceive/m.py:long": "a table"}) == set()


@pytest.mark.parametrize("top", ["benchmarks", "permo_cli"])
def test_measurement_and_the_command_line_are_checked(tmp_path, top):
    assert long_functions(_tree_with_a_long_function(tmp_path, top)) == {f"{top}/m.py:long": 91}


def test_the_check_sees_a_long_method(tmp_path):
    pkg = tmp_path / "perceive"
    pkg.mkdir()
    (pkg / "m.py").write_text("class C:\n    def f(self):\n" + "        x = 1\n" * 90 + "\n\ndef g():\n    pass\n")
    assert long_functions(tmp_path) == {"perceive/m.py:C.f": 91}
