"""Output paths (issue 19, items 6 and 7): every unusable or clashing output is one line on stderr,
exit 2, before any work and with nothing written; writes that fail midway leave nothing behind."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from core.errors import InputError
from tests.cli_probe import assert_one_line_exit_2, listing, run

LINUX_PROC = Path("/proc/self").is_dir()


# ---------------------------------------------------------------- 6: unusable output paths

PROC_CASES = {
    "out": (["--out", "/proc/scene.usd"], "cannot write into folder /proc"),
    "rerun": (["--out", "s.usd", "--rerun", "save:/proc/x.rrd"], "cannot write into folder /proc"),
    "report": (["--out", "s.usd", "--report", "/proc/x/r.json"], "/proc is not a writable folder"),
    "assets": (["--out", "s.usd", "--assets-dir", "/proc/assets"], "cannot write into folder /proc"),
    "sys_assets": (["--out", "s.usd", "--assets-dir", "/sys/assets"], "cannot write into folder /sys"),
}


@pytest.mark.skipif(not LINUX_PROC, reason="needs Linux /proc and /sys")
@pytest.mark.parametrize("case", sorted(PROC_CASES))
def test_capture_refuses_unwritable_outputs_up_front(tmp_path, clip, case):
    args, expected = PROC_CASES[case]
    before = listing(tmp_path)
    assert_one_line_exit_2(run(["permo-capture", str(clip), "--fov", "60", *args], tmp_path), expected)
    assert listing(tmp_path) == before


@pytest.mark.skipif(not LINUX_PROC, reason="needs Linux /proc")
@pytest.mark.parametrize("args", [["--kitti", "/proc/r.txt"], ["--viz", "/proc/v.png"], ["--assets-dir", "/proc/a"]])
def test_perceive_refuses_unwritable_outputs_before_writing_any(tmp_path, image, args):
    before = listing(tmp_path)
    r = run(["permo", "perceive", str(image), "--fov", "60", "--out", "r.json", *args], tmp_path)
    assert_one_line_exit_2(r, "cannot write into folder /proc")
    assert listing(tmp_path) == before and not (tmp_path / "r.json").exists()


def test_existing_assets_are_refused_before_the_capture(tmp_path, clip):
    (tmp_path / "s_assets").mkdir()
    (tmp_path / "s_assets" / "track_3.glb").write_bytes(b"old")
    before = listing(tmp_path)
    assert_one_line_exit_2(run(["permo-capture", str(clip), "--fov", "60", "--out", "s.usd"], tmp_path),
                   "already holds vehicle assets")
    assert listing(tmp_path) == before


def test_too_long_file_name_is_one_line(tmp_path, clip):
    r = run(["permo-capture", str(clip), "--fov", "60", "--out", "s" * 252 + ".usd"], tmp_path)
    assert_one_line_exit_2(r, "bytes long; file systems allow 255")


def test_legal_long_names_get_legal_temporary_names(tmp_path, static_scene):
    """A 249-byte scene name is legal; its temporary name (.NAME.PID-TOKEN.part.usda) would not be."""
    from scenes.export import export_scene
    from scenes.validate import validate_file

    out = tmp_path / ("s" * 244 + ".usda")
    written = export_scene(static_scene, out)
    assert written[-1] == out and validate_file(out) == []
    assert not [p for p in tmp_path.rglob("*") if ".part" in p.name]


def test_writability_is_probed_not_assumed(tmp_path):
    from core.fsio import check_output_dir, check_output_file, probe_writable

    probe_writable(tmp_path)
    assert list(tmp_path.iterdir()) == []  # the probe file is gone
    check_output_file(tmp_path / "new" / "deeper" / "x.json")
    check_output_dir(tmp_path / "new" / "assets")
    assert list(tmp_path.iterdir()) == []  # checks create nothing
    (tmp_path / "f").write_text("x")
    with pytest.raises(InputError, match="is not a folder"):
        check_output_file(tmp_path / "f" / "x.json")


@pytest.fixture
def tiny_tmpfs(tmp_path):
    """A 64 KiB file system (root only): writes run out of space for real."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)], capture_output=True,
                       check=False)
    if r.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    yield mnt
    subprocess.run(["umount", str(mnt)], check=False)


def test_disk_full_midway_is_one_error_and_leaves_nothing(tiny_tmpfs, static_scene):
    from scenes.export import export_scene

    with pytest.raises(InputError, match="[Nn]o space left on device"):
        export_scene(static_scene, tiny_tmpfs / "s.usda")
    assert list(tiny_tmpfs.iterdir()) == [], "no empty s_assets/ or .part left"


def test_full_disk_is_refused_before_the_capture(tiny_tmpfs, tmp_path, clip):
    fd = os.open(tiny_tmpfs / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while os.write(fd, b"\0" * 4096):
            pass
    except OSError:
        pass
    finally:
        os.close(fd)
    assert_one_line_exit_2(run(["permo-capture", str(clip), "--fov", "60", "--out", str(tiny_tmpfs / "s.usd")], tmp_path),
                   "No space left on device")
    assert sorted(p.name for p in tiny_tmpfs.iterdir()) == ["filler"]


# ---------------------------------------------------------------- 7: one path for two outputs

@pytest.mark.parametrize("argv, expected", [
    (["permo-capture", "{clip}", "--out", "s.usd", "--report", "s.usd"], "--report are the same file"),
    (["permo-capture", "{clip}", "--out", "s.usd", "--report", "./sub/../s.usd"], "--report are the same file"),
    (["permo-capture", "{clip}", "--out", "s.usd", "--rerun", "save:s.usd"], "--rerun save: are the same file"),
    (["permo-capture", "{clip}", "--out", "s.usd", "--report", "s.permo.json"], "the same file"),
    (["permo-capture", "{clip}", "--out", "s.usd", "--report", "{clip}", "--overwrite"],
     "is the input video: an output may not replace an input"),
    (["permo", "perceive", "{image}", "--out", "r.json", "--kitti", "r.json"], "--out and --kitti are the same file"),
    (["permo", "perceive", "{image}", "--out", "r.json", "--viz", "./r.json"], "--out and --viz are the same file"),
])
def test_one_path_for_two_outputs_is_refused(tmp_path, clip, image, argv, expected):
    (tmp_path / "sub").mkdir()
    argv = [a.format(clip=clip, image=image) for a in argv]
    before = listing(tmp_path)
    assert_one_line_exit_2(run([*argv, "--fov", "60"], tmp_path), expected)
    assert listing(tmp_path) == before
