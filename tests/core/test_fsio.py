"""core/fsio.py: inputs against outputs by path and inode, and output claims (locks, a killed run's leftovers)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from core.errors import InputError
from core.fsio import check_inputs_outputs, claim_outputs, lock_path


def test_an_output_on_an_input_is_refused_through_links(tmp_path):
    video = tmp_path / "v.mp4"
    video.write_bytes(b"video")
    (tmp_path / "sym.mp4").symlink_to(video)
    os.link(video, tmp_path / "hard.mp4")
    for out in (video, tmp_path / "sym.mp4", tmp_path / "hard.mp4", tmp_path / "." / "v.mp4"):
        with pytest.raises(InputError, match="is VIDEO: an output may not replace an input"):
            check_inputs_outputs({"VIDEO": video}, {"--out": out})
    check_inputs_outputs({"VIDEO": video}, {"--out": tmp_path / "other.mp4", "--report": None})


def test_one_option_given_twice_is_caught_and_folders_compare_too(tmp_path):
    with pytest.raises(InputError, match="--out .*a.usda is given twice"):
        check_inputs_outputs({}, [("--out", tmp_path / "a.usda"), ("--out", tmp_path / "a.usda")])
    frames = tmp_path / "fr"
    frames.mkdir()
    with pytest.raises(InputError, match="--frames-dir .* is VIDEO"):
        check_inputs_outputs({"VIDEO": frames}, {"--frames-dir": tmp_path / "fr/"})


def test_a_second_claim_on_an_output_is_refused_and_locks_go_away(tmp_path):
    out = tmp_path / "sub" / "scene.usda"
    with claim_outputs([out]):
        assert lock_path(out).exists()
        with pytest.raises(InputError, match="another run is writing"), claim_outputs([out]):
            pass
    assert not lock_path(out).exists() and not (tmp_path / "sub").exists()


def test_a_killed_runs_new_files_are_removed_before_the_next_run(tmp_path):
    """A run killed with SIGKILL leaves its lock with its journal; the next claim undoes what it made
    (the new file, the new entries of a folder it wrote into) and keeps what was there before."""
    out, assets = tmp_path / "scene.usda", tmp_path / "scene_assets"
    assets.mkdir()
    (assets / "old.glb").write_text("kept")
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    pid = int(dead.stdout)
    lock_path(out).write_text(json.dumps({"pid": pid, "before": None}))
    lock_path(assets).write_text(json.dumps({"pid": pid, "before": ["old.glb"]}))
    out.write_text("half a scene")
    (assets / "track_1.glb").write_text("from the killed run")
    with claim_outputs([out, assets]):
        assert not out.exists()
        assert sorted(os.listdir(assets)) == ["old.glb"]


def test_a_folder_a_killed_run_created_is_removed_whole(tmp_path):
    assets = tmp_path / "scene_assets"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    lock_path(assets).write_text(json.dumps({"pid": int(dead.stdout), "before": None}))
    assets.mkdir()
    (assets / "track_1.glb").write_text("from the killed run")
    with claim_outputs([assets]):
        assert not assets.exists()
