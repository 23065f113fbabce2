"""The generator fingerprint that keys the cached clips (demo, eval capture, bench capture)."""

import shutil
from pathlib import Path

import synth as synth


def test_fingerprint_is_stable_and_follows_the_source(tmp_path, monkeypatch):
    fp = synth.generator_fingerprint()
    assert len(fp) == 8 and int(fp, 16) >= 0
    assert synth.generator_fingerprint() == fp
    # A copy of the package with one renderer file changed must give another key.
    src = Path(synth.__file__).resolve().parent
    copy = tmp_path / "synth"
    shutil.copytree(src, copy, ignore=shutil.ignore_patterns("__pycache__"))
    render = src.parent / "perceive" / "render"
    shutil.copytree(render, tmp_path / "perceive" / "render", ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(synth, "__file__", str(copy / "__init__.py"))
    assert synth.generator_fingerprint() == fp
    (tmp_path / "perceive" / "render" / "raster.py").write_text((render / "raster.py").read_text() + "\n# changed\n")
    assert synth.generator_fingerprint() != fp
