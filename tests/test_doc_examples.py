"""The examples of README.md and docs/ marked `<!-- example: demo -->` run as written against a demo
capture, so an example that stops working fails the tests.

A marked block is the fenced block right after the marker line. Per document, the marked blocks run
in order in one scratch folder holding the demo capture (`scene.usd`, `scene.permo.json`,
`scene_assets/`) and the demo clip as `video.mp4`:
- a `yaml` block is written to the file its first line names (`# edits.yaml`);
- a `python` block runs with this interpreter and the checkout on the path;
- any other block is shell, one command a line, `.venv/bin/` standing for the checkout's scripts.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.cli_probe import BIN

ROOT = Path(__file__).resolve().parents[1]
MARK = "<!-- example: demo -->"
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w*)\s*$")


@dataclass(frozen=True)
class Example:
    document: Path
    line: int
    """1-based line of the opening fence."""
    language: str
    text: str

    @property
    def where(self) -> str:
        return f"{_shown(self.document)}:{self.line}"


def _shown(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def marked_examples(path: Path) -> list[Example]:
    """The fenced blocks of ``path`` that follow a marker line, in document order."""
    lines = path.read_text().splitlines()
    found = []
    for i, line in enumerate(lines):
        if line.strip() != MARK:
            continue
        opening = FENCE.match(lines[i + 1]) if i + 1 < len(lines) else None
        if opening is None:
            raise AssertionError(f"{_shown(path)}:{i + 1}: the example marker is not followed by a fenced block")
        end = next(j for j in range(i + 2, len(lines)) if lines[j].startswith("```"))
        found.append(Example(path, i + 2, opening.group(1), "\n".join(lines[i + 2:end]) + "\n"))
    return found


def all_examples() -> list[Example]:
    return [ex for doc in DOCUMENTS for ex in marked_examples(doc)]


def yaml_target(example: Example) -> str:
    first = example.text.splitlines()[0]
    match = re.fullmatch(r"#\s*([\w.-]+\.ya?ml)\s*", first)
    if match is None:
        raise AssertionError(f"{example.where}: a yaml example must name its file on its first line ('# edits.yaml')")
    return match.group(1)


def shell_commands(example: Example) -> list[str]:
    """The command lines of a shell block, `.venv/bin/NAME` mapped to the checkout's console script."""
    commands = []
    for line in example.text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        commands.append(re.sub(r"(^|\s)\.venv/bin/([\w-]+)", lambda m: f"{m.group(1)}{BIN / m.group(2)}", line))
    return commands


def test_examples_are_marked_and_well_formed():
    examples = all_examples()
    assert len(examples) >= 3, f"only {len(examples)} examples are marked '{MARK}' in README.md and docs/"
    languages = {ex.language for ex in examples}
    assert {"yaml", "python"} <= languages, f"marked examples cover only {languages}"
    for ex in examples:
        if ex.language == "yaml":
            yaml_target(ex)
        elif ex.language != "python":
            assert shell_commands(ex), f"{ex.where}: a marked shell block holds no command"
            for command in shell_commands(ex):
                assert command.split()[0].startswith(str(BIN)), f"{ex.where}: '{command}' does not run a project command"


def test_marker_without_block_is_refused(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text(f"text\n{MARK}\nno fence here\n")
    with pytest.raises(AssertionError, match="not followed by a fenced block"):
        marked_examples(doc)


def _scratch_folder(tmp_path: Path, capture: Path) -> Path:
    from scenes.capture_run import demo_clip

    for name in ("scene.usd", "scene.permo.json", "scene_assets"):
        (tmp_path / name).symlink_to(capture / name)
    (tmp_path / "video.mp4").symlink_to(demo_clip())
    return tmp_path


def _run(example: Example, folder: Path) -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    if example.language == "yaml":
        (folder / yaml_target(example)).write_text(example.text)
        return
    if example.language == "python":
        runs = [[sys.executable, "-c", example.text]]
    else:
        runs = [["bash", "-c", command] for command in shell_commands(example)]
    for argv in runs:
        r = subprocess.run(argv, cwd=folder, env=env, capture_output=True, text=True, timeout=900, check=False)
        assert r.returncode == 0, f"{example.where}: the example fails ({r.returncode}):\n{argv[-1]}\n{r.stderr[-2000:]}"


@pytest.mark.slow
@pytest.mark.parametrize("document", [d for d in DOCUMENTS if marked_examples(d)], ids=lambda d: d.name)
def test_examples_run_on_the_demo_capture(document, demo_capture, tmp_path):
    folder = _scratch_folder(tmp_path, demo_capture)
    for example in marked_examples(document):
        _run(example, folder)
