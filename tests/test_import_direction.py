"""The import direction of the tree (docs/design.md#module-map), checked on the source with ``ast``.

``core`` is the floor and imports no other package of the project. Product (core -> perceive -> tracking
-> assets_out -> scenes, data flowing that way) never imports measurement (``benchmarks``) or the CLI
layer (``permo_cli``); ``tracking`` and ``assets_out`` see only ``core`` of what lies below them;
synthetic data (``synth``) sits on perception, training (``training``) on both, and no product stage
imports training. Measurement never imports the CLI layer; only the CLI layer imports its helpers and
``argparse``. Every import counts, also those inside functions and under TYPE_CHECKING.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PRODUCT = ("core", "perceive", "synth", "training", "tracking", "assets_out", "scenes")
MEASUREMENT = ("benchmarks",)
CLI = ("permo_cli",)
TOPS = PRODUCT + MEASUREMENT + CLI

FORBIDDEN: dict[str, tuple[str, ...]] = {
    "core": tuple(t for t in TOPS if t != "core"),
    "perceive": ("synth", "training", "tracking", "assets_out", "scenes", *MEASUREMENT, *CLI),
    "synth": ("training", "tracking", "assets_out", "scenes", *MEASUREMENT, *CLI),
    "training": ("tracking", "assets_out", "scenes", *MEASUREMENT, *CLI),
    "tracking": ("perceive", "synth", "training", "assets_out", "scenes", *MEASUREMENT, *CLI),
    "assets_out": ("perceive", "synth", "training", "tracking", "scenes", *MEASUREMENT, *CLI),
    "scenes": ("training", *MEASUREMENT, *CLI),
    "benchmarks": CLI,
    "permo_cli": (),
}
"""Top-level package -> the top-level packages it must not import."""

CLI_HELPERS = ("permo_cli.common", "permo_cli.report")
"""Modules of the CLI layer that only the CLI layer may import."""


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(source: str, module: str, is_package: bool = False) -> set[str]:
    """Absolute names of every project module that ``source`` imports (relative imports resolved)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base[: len(base) - node.level + (1 if is_package else 0)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.add(name)
            # ``from pkg import mod``: the submodule is imported too
            out.update(f"{name}.{a.name}" for a in node.names if a.name != "*")
    return {n for n in out if n.split(".")[0] in TOPS}


def violations(module: str, imports: set[str]) -> list[str]:
    top = module.split(".")[0]
    bad = [f"{module} imports {n}" for n in sorted(imports) if n.split(".")[0] in FORBIDDEN[top]]
    if top not in CLI:
        bad += [f"{module} imports the CLI helper {n}" for n in sorted(imports)
                if any(n == h or n.startswith(h + ".") for h in CLI_HELPERS)]
    return bad


def project_modules() -> dict[str, tuple[str, bool]]:
    mods = {}
    for top in TOPS:
        for path in sorted((REPO / top).rglob("*.py")):
            mods[module_name(path)] = (path.read_text(encoding="utf-8"), path.name == "__init__.py")
    return mods


def test_every_package_keeps_the_import_direction():
    mods = project_modules()
    assert {m.split(".")[0] for m in mods} == set(TOPS)
    assert len(mods) > 100  # the whole tree was read, not an empty glob
    bad = [v for m, (src, pkg) in mods.items() for v in violations(m, imported_modules(src, m, pkg))]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("module, source, expected", [
    ("perceive.pipeline", "def f():\n    from benchmarks.metrics import a3dp\n", "benchmarks.metrics"),
    ("perceive.texture.api", "import tracking.tracker\n", "tracking.tracker"),
    ("scenes.batch", "from permo_cli.common import run_command\n", "permo_cli.common"),
    ("tracking.tracker", "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from scenes import capture\n",
     "scenes"),
    ("benchmarks.capture.eval_capture", "from permo_cli import report\n", "permo_cli"),
    ("assets_out.usd_asset", "from ..scenes import usd_scene\n", "scenes"),
])
def test_the_check_catches_a_wrong_import(module, source, expected):
    bad = violations(module, imported_modules(source, module))
    assert bad and all(expected in b for b in bad)


def test_allowed_imports_pass():
    assert not violations("scenes.capture", imported_modules("from perceive.fitting import fit\n", "scenes.capture"))
    assert not violations("benchmarks.tracking.metrics",
                          imported_modules("import tracking.tracker\nimport core.types\n", "benchmarks.tracking.metrics"))
    assert not violations("permo_cli.eval", imported_modules("from permo_cli.common import run_command\n"
                                                             "from benchmarks.metrics import a3dp\n", "permo_cli.eval"))
    # relative imports resolve inside the package
    assert imported_modules("from .fit import Fitter\n", "perceive.fitting.bench") == {"perceive.fitting.fit",
                                                                                       "perceive.fitting.fit.Fitter"}


ARGPARSE_EXCEPTIONS = {"scenes.blender_import"}
"""Modules outside the CLI layer that may import argparse: Blender's script has its own entry point
(it runs inside Blender, apart from ``permo``)."""


def argparse_users(mods: dict[str, tuple[str, bool]]) -> list[str]:
    """Modules outside ``permo_cli`` (and :data:`ARGPARSE_EXCEPTIONS`) that import ``argparse``."""
    bad = []
    for m, (src, _) in mods.items():
        if m.split(".")[0] in CLI or m in ARGPARSE_EXCEPTIONS:
            continue
        for node in ast.walk(ast.parse(src)):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            if any(n == "argparse" or n.startswith("argparse.") for n in names):
                bad.append(m)
                break
    return bad


def test_only_the_command_line_imports_argparse():
    bad = argparse_users(project_modules())
    assert not bad, "argparse outside permo_cli (the command line makes typed jobs): " + ", ".join(bad)


def test_the_argparse_check_catches_an_import():
    mods = {"scenes.capture_run": ("def f():\n    import argparse\n", False),
            "benchmarks.fitting.bench": ("from argparse import Namespace\n", False),
            "permo_cli.capture": ("import argparse\n", False),
            "scenes.blender_import": ("import argparse\n", False),
            "tracking.tracker": ("import argparse_like\n", False)}
    assert argparse_users(mods) == ["scenes.capture_run", "benchmarks.fitting.bench"]
