"""Bad inputs that used to get through or crash (issue 19, items 1-5 and 9, and of item 7 an output
on an input; the output paths are in tests/scenes/test_bad_outputs.py): each is one line on stderr,
exit status 2, and no file written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.errors import InputError
from tests.cli_probe import ENV, assert_one_line_exit_2, listing, run


def kitti_calib(fx="50", cx="31.5", fy="50", cy="23.5") -> str:
    # 64x48 images: fx = 50 px is a 65 degree field of view.
    p2 = f"{fx} 0 {cx} 0 0 {fy} {cy} 0 0 0 1 0"
    return "P0: 50 0 31.5 0 0 50 23.5 0 0 0 1 0\nP1: 50 0 31.5 0 0 50 23.5 0 0 0 1 0\nP2: " + p2 + "\n"


# ---------------------------------------------------------------- 1: implausible intrinsics

CALIB_CASES = {
    "nan_fx": ({"fx": "nan"}, "non-finite"),
    "negative_fx": ({"fx": "-50"}, "focal lengths must be positive"),
    "inf_fx": ({"fx": "inf"}, "non-finite"),
    "nan_cx": ({"cx": "nan"}, "non-finite"),
    "huge_fx": ({"fx": "1e300"}, "field of view"),
    "far_principal_point": ({"cx": "5000"}, "principal point"),
    "stretched_pixels": ({"fy": "500"}, "fx/fy"),
}


@pytest.mark.parametrize("case", sorted(CALIB_CASES))
def test_implausible_kitti_calib_is_refused(tmp_path, clip, case):
    values, expected = CALIB_CASES[case]
    (tmp_path / "calib.txt").write_text(kitti_calib(**values))
    before = listing(tmp_path)
    assert_one_line_exit_2(run(["permo", "probe", str(clip), "--intrinsics", "calib.txt"], tmp_path), expected)
    assert listing(tmp_path) == before


def test_implausible_calib_stops_the_capture_before_any_output(tmp_path, clip):
    (tmp_path / "calib.txt").write_text(kitti_calib(fx="inf"))
    before = listing(tmp_path)
    r = run(["permo-capture", str(clip), "--intrinsics", "calib.txt", "--out", "x.usd"], tmp_path)
    assert_one_line_exit_2(r, "non-finite")
    assert listing(tmp_path) == before


@pytest.mark.parametrize("field, value, expected", [
    ("dist", [1e6, 0, 0, 0], "implausibly large"),
    ("dist", [0.1, float("nan"), 0, 0], "finite"),
    ("fx", 1e300, "field of view"),
    ("width", 1e400, "Infinity is not a finite number"),  # json writes Infinity
])
def test_implausible_json_intrinsics_are_refused(tmp_path, clip, field, value, expected):
    cam = {"fx": 50.0, "fy": 50.0, "cx": 31.5, "cy": 23.5, "width": 64, "height": 48, field: value}
    (tmp_path / "cam.json").write_text(json.dumps(cam))
    assert_one_line_exit_2(run(["permo", "probe", str(clip), "--intrinsics", "cam.json"], tmp_path), expected)


def test_plausible_calib_still_loads(tmp_path):
    from core.camera import load_intrinsics_file

    (tmp_path / "calib.txt").write_text(kitti_calib())
    cam = load_intrinsics_file(tmp_path / "calib.txt", image_size=(64, 48))
    assert (cam.fx, cam.cx, cam.width) == (50.0, 31.5, 64)


def test_validate_reports_non_finite_usd_values(tmp_path):
    from pxr import Usd, UsdGeom

    from permo_cli.main import permo_main
    from scenes.validate import validate_file

    path = tmp_path / "cam.usda"
    stage = Usd.Stage.CreateNew(str(path))
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.GetFocalLengthAttr().Set(float("inf"))
    cam.GetHorizontalApertureOffsetAttr().Set(float("nan"))
    stage.GetRootLayer().Save()
    errors = validate_file(path)
    assert any("focalLength" in e for e in errors) and any("horizontalApertureOffset" in e for e in errors)
    assert permo_main(["scene", "validate", str(path)]) == 1
    cam.GetFocalLengthAttr().Set(24.0)
    cam.GetHorizontalApertureOffsetAttr().Set(0.0)
    stage.GetRootLayer().Save()
    assert not [e for e in validate_file(path) if "NonFinite" in e]


# ---------------------------------------------------------------- 2: a text file as the input

@pytest.mark.parametrize("prog", ["permo-capture", "permo probe"])
def test_text_file_as_input_is_refused(tmp_path, prog):
    (tmp_path / "calib.txt").write_text(kitti_calib())
    argv = prog.split() + ["calib.txt"] + (["--out", "x.usd"] if prog == "permo-capture" else [])
    before = listing(tmp_path)
    assert_one_line_exit_2(run(argv, tmp_path), "is a text file, not a video")
    assert listing(tmp_path) == before


def test_real_video_is_not_mistaken_for_text(clip):
    from core.frames import FrameReader

    assert FrameReader(clip).info.kind == "video"


# ---------------------------------------------------------------- 3: deeply nested intrinsics

@pytest.mark.parametrize("name, text", [
    ("cam.json", "[" * 100_000 + "]" * 100_000),
    ("cam.json", '{"K": ' + "[" * 5000 + "]" * 5000 + "}"),
    ("cam.yaml", "".join("  " * i + "- \n" for i in range(3000))),
    ("cam.yaml", "[" * 100_000),
])
def test_deeply_nested_intrinsics_are_refused(tmp_path, clip, name, text):
    (tmp_path / name).write_text(text)
    assert_one_line_exit_2(run(["permo", "probe", str(clip), "--intrinsics", name], tmp_path), "nested")


# ---------------------------------------------------------------- 4: camera height

@pytest.mark.parametrize("height", ["nan", "-1", "1e9", "inf"])
def test_perceive_checks_the_camera_height(tmp_path, image, height):
    before = listing(tmp_path)
    r = run(["permo", "perceive", str(image), "--fov", "60", "--camera-height", height, "--out", "r.json"], tmp_path)
    assert_one_line_exit_2(r, "--camera-height must be between 0.2 and 10 m")
    assert listing(tmp_path) == before


@pytest.mark.parametrize("height", ["nan", "-1", "1e9"])
def test_capture_checks_the_camera_height(tmp_path, clip, height):
    r = run(["permo-capture", str(clip), "--camera-height", height, "--out", "x.usd"], tmp_path)
    assert_one_line_exit_2(r, "--camera-height must be between 0.2 and 10 m")


# ---------------------------------------------------------------- 5: weights

@pytest.fixture(scope="module")
def shipped_weights():
    from perceive.network.infer import DEFAULT_WEIGHTS

    assert DEFAULT_WEIGHTS.is_file(), "the shipped dense-network weights are missing"
    return DEFAULT_WEIGHTS


def _bad_weights(kind: str, folder: Path, shipped: Path) -> Path:
    import shutil

    import torch

    from perceive.network.weights import meta_path

    w = folder / "w.pt"
    if kind == "empty":
        w.write_bytes(b"")
    elif kind in ("meta_list", "meta_string", "meta_sha_number"):
        shutil.copy(shipped, w)
        meta_path(w).write_text({"meta_list": "[1, 2]", "meta_string": '"weights"',
                                 "meta_sha_number": '{"sha256": 12}'}[kind])
    elif kind == "no_widths":
        payload = torch.load(shipped, map_location="cpu", weights_only=True)
        cfg = json.loads(payload["config"])
        cfg["widths"] = []
        if "encoder" in cfg:
            cfg["encoder"] = "scratch"
        payload["config"] = json.dumps(cfg)
        torch.save(payload, w)
    elif kind == "config_list":
        payload = torch.load(shipped, map_location="cpu", weights_only=True)
        payload["config"] = "[1, 2, 3]"
        torch.save(payload, w)
    else:
        raise AssertionError(kind)
    return w


WEIGHTS_CASES = {"empty": "empty (0 bytes)", "meta_list": "must hold a JSON object, not a list",
                 "meta_string": "must hold a JSON object, not a str", "meta_sha_number": "sha256 must be a string",
                 "no_widths": "do not fit the network", "config_list": "do not fit the network"}


@pytest.mark.parametrize("kind", sorted(WEIGHTS_CASES))
def test_bad_weights_are_one_line(tmp_path, image, shipped_weights, kind, capsys):
    from permo_cli.main import permo_main

    w = _bad_weights(kind, tmp_path, shipped_weights)
    before = listing(tmp_path)
    rc = permo_main(["perceive", str(image), "--fov", "60", "--weights", str(w), "--out", str(tmp_path / "r.json"),
                     "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and WEIGHTS_CASES[kind] in err[0], err
    assert listing(tmp_path) == before


def test_empty_weights_from_the_command_line(tmp_path, image):
    (tmp_path / "w.pt").write_bytes(b"")
    before = listing(tmp_path)
    r = run(["permo", "perceive", str(image), "--fov", "60", "--weights", "w.pt", "--out", "r.json"], tmp_path)
    assert_one_line_exit_2(r, "empty (0 bytes)")
    assert listing(tmp_path) == before


def test_shipped_weights_are_checked_against_their_metafile(tmp_path, shipped_weights, monkeypatch):
    """A file in the package's data folder with one flipped byte must not load, with or without its
    metafile; the intact file loads. (The data folder is pointed at a copy, so the test never writes
    into the package.)"""
    import shutil

    from perceive.network import weights as W

    data = tmp_path / "data"
    data.mkdir()
    monkeypatch.setattr(W, "SHIPPED_DIR", data.resolve())
    flipped = bytearray(shipped_weights.read_bytes())
    flipped[len(flipped) // 2] ^= 0x01
    w = data / shipped_weights.name
    w.write_bytes(bytes(flipped))
    with pytest.raises(InputError, match="has no .*meta.json beside it"):
        W.load_weights(w)
    with pytest.raises(InputError, match="has no .*meta.json beside it"):
        W.load_weights(w, check_hash=False)
    shutil.copy(W.meta_path(shipped_weights), W.meta_path(w))
    with pytest.raises(InputError, match="does not match the sha256"):
        W.load_weights(w, check_hash=False)  # a shipped file is always checked
    W.meta_path(w).write_text(json.dumps({"format": "permo-dense/1"}))
    with pytest.raises(InputError, match="has no sha256"):
        W.load_weights(w)
    shutil.copy(shipped_weights, w)
    shutil.copy(W.meta_path(shipped_weights), W.meta_path(w))
    _, meta = W.load_weights(w)
    assert meta["sha256"] == W.sha256_file(w)
    # The same flipped file outside the data folder and without a metafile is the user's own: it loads
    # if it can (torch's zip reader may or may not notice one flipped byte), it never crashes.
    user = tmp_path / "mine.pt"
    user.write_bytes(bytes(flipped))
    try:
        W.load_weights(user)
    except InputError:
        pass


# ---------------------------------------------------------------- 7: an output on an input

@pytest.mark.parametrize("case", ["viz into the image folder", "kitti onto the calib", "out onto the image"])
def test_perceive_never_writes_over_its_inputs(tmp_path, image, case):
    images = tmp_path / "images"
    images.mkdir()
    img = images / "a.png"
    img.write_bytes(image.read_bytes())
    (tmp_path / "calib.txt").write_text(kitti_calib())
    argv = {"viz into the image folder": [str(images), "--out-dir", "out", "--viz", str(images)],
            "kitti onto the calib": [str(img), "--out", "r.json", "--kitti", "calib.txt"],
            "out onto the image": [str(img), "--out", str(img)]}[case]
    expected = ("is --intrinsics" if case == "kitti onto the calib" else "is the input") + \
        ": an output may not replace an input"
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    r = run(["permo", "perceive", *argv, "--intrinsics", "calib.txt", "--overwrite"], tmp_path)
    assert_one_line_exit_2(r, expected)
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before


# ---------------------------------------------------------------- 9: one line on stderr

@pytest.mark.parametrize("argv, expected", [
    (["permo-capture", "clip.mp4"], "permo-capture: error: the following arguments are required: --out"),
    (["permo-capture", "--bogus", "--out", "x.usd"], "permo-capture: error: unrecognized arguments: --bogus"),
    (["permo", "perceive"], "permo perceive: error: the following arguments are required"),
    (["permo", "nosuchcommand"], "permo: error: argument COMMAND: invalid choice"),
    (["permo", "probe", "x.mp4", "--stride", "two"], "permo probe: error: argument --stride: invalid int value"),
])
def test_usage_errors_are_one_line(tmp_path, argv, expected):
    r = run(argv, tmp_path)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and r.stderr.startswith(expected), r.stderr
    assert "usage:" not in r.stderr


def test_png_with_a_bad_icc_profile_prints_no_libpng_warning(tmp_path):
    from PIL import Image

    Image.fromarray(np.full((48, 64, 3), 90, np.uint8)).save(tmp_path / "bad.png", icc_profile=b"x" * 200)
    r = run(["permo", "probe", "bad.png", "--fov", "60", "--decode"], tmp_path)
    assert r.returncode == 0 and "width: 64" in r.stdout
    assert r.stderr.strip() == "", r.stderr
    from core.frames import _read_image_rgb

    assert _read_image_rgb(tmp_path / "bad.png").shape == (48, 64, 3)


def test_16_bit_png_is_still_read_by_opencv(tmp_path):
    from core.frames import _read_image_rgb

    cv2.imwrite(str(tmp_path / "deep.png"), np.full((8, 8, 3), 256 * 200, np.uint16))
    rgb = _read_image_rgb(tmp_path / "deep.png")
    assert rgb.dtype == np.uint8 and rgb.shape == (8, 8, 3) and int(rgb[0, 0, 0]) == 200


NOISY = """
import argparse, sys, warnings
from permo_cli.common import run_command

def noisy(args):
    warnings.warn("TypedStorage is deprecated", UserWarning, stacklevel=1)

sys.exit(run_command("t", noisy, argparse.Namespace(verbose=int(sys.argv[1]), quiet=False)))
"""


@pytest.mark.parametrize("verbose", [0, 1])
def test_library_warnings_stay_off_stderr_unless_verbose(tmp_path, verbose):
    r = subprocess.run([sys.executable, "-c", NOISY, str(verbose)], capture_output=True, text=True, env=ENV,
                       cwd=tmp_path, timeout=60, check=False)
    assert r.returncode == 0
    assert ("TypedStorage" in r.stderr) == bool(verbose), r.stderr
