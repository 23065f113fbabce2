"""docs/design.md cannot silently rot: what it names exists, and what cites it names its headings.

Checked: every repository path in the document (``perceive/...``, ``tests/...``, ...), every dotted
module name (``core.types.Track``: the module file exists and defines the name at its top level),
every name given right after a module path (``perceive/fitting/fit.py`` (``Fitter``)), every
in-document link ``(#anchor)``, and every reference from the code (``docs/design.md#anchor`` or
``docs/design.md §anchor``) names a heading of the document. Code must not cite the original
architecture note, which is not in the repository.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "design.md"

PACKAGES = ("core", "synth", "training", "perceive", "tracking", "assets_out", "scenes", "benchmarks", "permo_cli")
"""Importable top-level packages (dotted names starting with one of them are checked)."""
ROOTS = PACKAGES + ("tests", "tools", "docs")
"""Top-level folders whose paths in the document are checked."""
CODE_DIRS = PACKAGES + ("tests", "tools")

_ROOTS_RE = "|".join(ROOTS)
_PATH = re.compile(rf"(?<![\w/.-])((?:{_ROOTS_RE})/[\w/.*-]*)")
_DOTTED = re.compile(r"`((?:" + "|".join(PACKAGES) + r")(?:\.\w+)+)`")
_PATH_NAMES = re.compile(rf"`((?:{_ROOTS_RE})/[\w/.-]+\.py)`(?:\s*\(|,\s*|:\s*)((?:`[A-Za-z_][\w.]*`(?:,\s*)?)+)")
_LINK = re.compile(r"\]\(#([\w-]+)\)")
_CODE_REF = re.compile(r"docs/design\.md(?:#([\w-]+)|\s*§\s*([\w-]+))?")
# Built from parts so this file does not cite it itself.
_OLD_NOTE = re.compile(r"\b" + "DESIGN" + r"\.md\b")


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def headings(text: str) -> list[str]:
    """Markdown headings outside fenced code blocks."""
    out, fenced = [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and (m := re.match(r"#{1,6}\s+(.*)", line)):
            out.append(m.group(1))
    return out


def _module_file(root: Path, parts: list[str]) -> Path | None:
    base = root.joinpath(*parts)
    for p in (base.with_suffix(".py"), base / "__init__.py"):
        if p.is_file():
            return p
    return None


def _defines(module: Path, names: list[str]) -> bool:
    """Whether ``names[0]`` is bound at the top level of ``module`` (and ``names[1]`` in that class)."""
    body = ast.parse(module.read_text(encoding="utf-8")).body
    for node in body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and node.name == names[0]:
            if len(names) == 1:
                return True
            return isinstance(node, ast.ClassDef) and any(
                getattr(n, "name", None) == names[1]
                or (isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name) and n.target.id == names[1])
                for n in node.body)
        if len(names) == 1:
            if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == names[0] for t in node.targets):
                return True
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id == names[0]:
                return True
            if isinstance(node, (ast.Import, ast.ImportFrom)) and any(
                    (a.asname or a.name.split(".")[0]) == names[0] for a in node.names):
                return True
    return False


def _resolve_dotted(root: Path, dotted: str) -> str | None:
    """None when ``dotted`` names an existing module or a name it defines; else the reason."""
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        module = _module_file(root, parts[:k])
        if module is None:
            continue
        rest = parts[k:]
        if not rest:
            return None
        if len(rest) > 2:
            return f"{'.'.join(rest)} is too deep to check in {module.relative_to(root)}"
        return None if _defines(module, rest) else f"{module.relative_to(root)} defines no {'.'.join(rest)}"
    return "no such module"


def _classes(root: Path) -> dict[str, list[set[str]]]:
    """Class name -> the member names (fields, methods, properties) of each class of that name."""
    out: dict[str, list[set[str]]] = {}
    for d in PACKAGES:
        for py in (root / d).rglob("*.py") if (root / d).is_dir() else ():
            for node in ast.walk(ast.parse(py.read_text(encoding="utf-8"))):
                if isinstance(node, ast.ClassDef):
                    members = {getattr(n, "name", None) for n in node.body}
                    members |= {n.target.id for n in node.body
                                if isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name)}
                    out.setdefault(node.name, []).append(members)
    return out


def field_table_problems(text: str, root: Path) -> list[str]:
    """Rows of the "| type | field | ..." tables whose fields the named class does not have."""
    problems, classes, in_table, current = [], None, False, None
    for line in text.splitlines():
        if not line.startswith("|"):
            in_table, current = False, None
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not in_table:
            in_table = len(cells) > 1 and cells[1] == "field"
            continue
        if re.fullmatch(r"`\w+`", cells[0]):
            current = cells[0].strip("`")
        elif cells[0] and not set(cells[0]) <= set("-"):
            current = None
        if current is None or len(cells) < 2:
            continue
        fields = [f.strip() for chunk in re.findall(r"`([^`]+)`", cells[1]) for f in chunk.split(",")]
        classes = _classes(root) if classes is None else classes
        if current not in classes:
            problems.append(f"table: no class {current}")
            current = None
            continue
        for f in fields:
            if not any(f in members for members in classes[current]):
                problems.append(f"table: {current} has no field {f}")
    return problems


def object_table_problems(text: str, root: Path) -> list[str]:
    """Rows of the "| object | module | ..." tables whose objects their modules do not define."""
    problems, in_table = [], False
    for line in text.splitlines():
        if not line.startswith("|"):
            in_table = False
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not in_table:
            in_table = cells[:2] == ["object", "module"]
            continue
        modules = [root / m for m in re.findall(r"`([\w/.-]+\.py)`", cells[1])]
        for name in re.findall(r"`(\w+)`", cells[0]):
            if not any(m.is_file() and _defines(m, [name]) for m in modules):
                problems.append(f"table: {name} is not defined in {', '.join(str(m.relative_to(root)) for m in modules)}")
    return problems


def doc_problems(text: str, root: Path) -> list[str]:
    """Everything in the document that names something missing."""
    problems = []
    for path in sorted(set(_PATH.findall(text))):
        p = path.rstrip(".")  # a path at the end of a sentence
        if "*" in p:
            if not list(root.glob(p)):
                problems.append(f"{p}: matches no file")
        elif not (root / p).exists():
            problems.append(f"{p}: no such file or folder")
    for dotted in sorted(set(_DOTTED.findall(text))):
        if (why := _resolve_dotted(root, dotted)) is not None:
            problems.append(f"{dotted}: {why}")
    for path, names in _PATH_NAMES.findall(text):
        module = root / path
        if not module.is_file():
            continue  # reported above
        for name in re.findall(r"`([\w.]+)`", names):
            if not _defines(module, name.split(".")[:2]):
                problems.append(f"{path} defines no {name}")
    problems += field_table_problems(text, root) + object_table_problems(text, root)
    anchors = {slug(h) for h in headings(text)}
    problems += [f"link #{a}: no such heading" for a in sorted(set(_LINK.findall(text))) if a not in anchors]
    return problems


def code_problems(root: Path, anchors: set[str], skip: Path | None = None) -> list[str]:
    """References from the code to the document that name no heading, and citations of the old note."""
    problems = []
    for d in CODE_DIRS:
        for py in sorted((root / d).rglob("*.py")) if (root / d).is_dir() else ():
            if skip is not None and py.resolve() == skip.resolve():
                continue
            for i, line in enumerate(py.read_text(encoding="utf-8").splitlines(), 1):
                where = f"{py.relative_to(root)}:{i}"
                if _OLD_NOTE.search(line):
                    problems.append(f"{where}: cites the original design note; cite docs/design.md#<section>")
                for m in _CODE_REF.finditer(line):
                    anchor = m.group(1) or m.group(2)
                    if anchor is None:
                        problems.append(f"{where}: docs/design.md without a section")
                    elif anchor not in anchors:
                        problems.append(f"{where}: docs/design.md#{anchor} names no heading")
    return problems


# --------------------------------------------------------------------------------------------


def test_everything_the_design_names_exists():
    text = DOC.read_text(encoding="utf-8")
    # The real document, with plenty to check, not an empty stand-in.
    assert len(headings(text)) > 20 and len(set(_PATH.findall(text))) > 100 and len(_PATH_NAMES.findall(text)) > 40
    assert doc_problems(text, ROOT) == []


def test_code_references_name_headings_of_the_design():
    anchors = {slug(h) for h in headings(DOC.read_text(encoding="utf-8"))}
    assert code_problems(ROOT, anchors, skip=Path(__file__)) == []


def test_code_cites_the_design_with_sections():
    # The modules whose behaviour the metric definitions pin down point at them.
    refs = set()
    for d in CODE_DIRS:
        for py in (ROOT / d).rglob("*.py") if (ROOT / d).is_dir() else ():
            refs |= {m.group(1) or m.group(2) for m in _CODE_REF.finditer(py.read_text(encoding="utf-8"))}
    assert {"a3dp", "kitti-3d-detection", "shape-similarity", "metrics"} <= refs


def test_slugs_are_githubs():
    assert slug("A3DP-Abs and A3DP-Rel") == "a3dp-abs-and-a3dp-rel"
    assert slug("Departures from the original design") == "departures-from-the-original-design"
    assert slug("Parts and the UV atlas") == "parts-and-the-uv-atlas"
    assert slug("KITTI 3D detection (AP3D, R40)") == "kitti-3d-detection-ap3d-r40"


def test_the_checks_catch_rot(tmp_path):
    pkg = tmp_path / "perceive" / "fitting"
    pkg.mkdir(parents=True)
    (tmp_path / "perceive" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "fit.py").write_text("class Fitter:\n    cfg: int\n\n    def fit(self):\n        pass\n\nPRESETS = {}\n")
    doc = ("# Design\n\n## Fitting\n\n`perceive/fitting/fit.py` (`Fitter`, `PRESETS`, `Fitter.fit`) and "
           "`perceive.fitting.fit.Fitter.fit`, see [Fitting](#fitting).\n\n```\n# not a heading\n```\n\n"
           "| type | field | unit |\n|---|---|---|\n| `Fitter` | `cfg` | none |\n| | `fit` | |\n\n"
           "| object | module |\n|---|---|\n| `Fitter`, `PRESETS` | `perceive/fitting/fit.py` |\n")
    assert doc_problems(doc, tmp_path) == []
    rotten = (doc + "Moved: `perceive/fitting/optimize.py`, `perceive.fitting.lm`, "
              "`perceive/fitting/fit.py` (`Energy`), `perceive.fitting.fit.solve`, [x](#texture), "
              "and perceive/texture/.\n\n| type | field |\n|---|---|\n| `Fitter` | `cfg, size` |\n"
              "| `Solver` | `x` |\n\n| object | module |\n|---|---|\n| `FitConfig` | `perceive/fitting/fit.py` |\n")
    assert sorted(doc_problems(rotten, tmp_path)) == sorted([
        "perceive/fitting/optimize.py: no such file or folder", "perceive/texture/: no such file or folder",
        "perceive.fitting.lm: perceive/fitting/__init__.py defines no lm",
        "perceive.fitting.fit.solve: perceive/fitting/fit.py defines no solve",
        "perceive/fitting/fit.py defines no Energy", "link #texture: no such heading",
        "table: Fitter has no field size", "table: no class Solver",
        "table: FitConfig is not defined in perceive/fitting/fit.py"])
    assert "not-a-heading" not in {slug(h) for h in headings(doc)}

    (pkg / "lm.py").write_text('"""Solve (docs/design.md#fitting)."""\n# docs/design.md §texture\n'
                               '# see docs/design.md\n# see ' + 'DESIGN' + '.md, Metrics\n')
    assert code_problems(tmp_path, {"fitting"}) == [
        "perceive/fitting/lm.py:2: docs/design.md#texture names no heading",
        "perceive/fitting/lm.py:3: docs/design.md without a section",
        "perceive/fitting/lm.py:4: cites the original design note; cite docs/design.md#<section>"]
