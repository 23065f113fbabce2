"""permo perceive on a real KITTI frame: boxes, dense maps and fitted poses as JSON and KITTI lines."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.cli_probe import BIN


@pytest.mark.external
@pytest.mark.slow
def test_perceive_real_kitti_frame(testdata, tmp_path):
    k = testdata / "kitti_object" / "training"
    out = tmp_path / "r.json"
    r = subprocess.run([str(BIN / "permo"), "perceive", str(k / "image_2" / "000008.png"), "--intrinsics",
                        str(k / "calib" / "000008.txt"), "--out", str(out), "--kitti", str(tmp_path / "k.txt"),
                        "--viz", str(tmp_path / "v.png"), "--assets-dir", str(tmp_path / "assets"), "-q"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    # Frame 000008 has four unoccluded cars of 40-193 px; each must be reconstructed in front of the camera.
    assert len(res["vehicles"]) >= 4
    for v in res["vehicles"]:
        t = np.asarray(v["translation_cam"])
        assert t[2] > 1.0 and abs(np.linalg.norm(v["quaternion_xyzw_cam"]) - 1) < 1e-6
        assert all(1.0 < d < 8.0 for d in v["dimensions_lwh"][:1])
    lines = (tmp_path / "k.txt").read_text().splitlines()
    assert len(lines) == len(res["vehicles"]) and all(len(line.split()) == 16 for line in lines)
    assert (tmp_path / "v.png").stat().st_size > 10_000
    assert len(list((tmp_path / "assets").glob("vehicle_*_texture.png"))) == len(res["vehicles"])
    # The nearest untruncated labelled car (7.9 m away; the two nearer ones are cut by the image
    # border) has a reconstruction within a few metres on the ground.
    cars = [line.split() for line in (k / "label_2" / "000008.txt").read_text().splitlines() if line.startswith("Car")]
    gt = min((c for c in cars if float(c[1]) < 0.1), key=lambda c: float(c[13]))
    gt_xz = np.array([float(gt[11]), float(gt[13])])
    err = min(np.linalg.norm(np.asarray(v["translation_cam"])[[0, 2]] - gt_xz) for v in res["vehicles"])
    assert err < 3.0
    # The two cars cut by the border (KITTI truncation 0.88 left, 0.34 right) are reconstructed too, each
    # within 2 m, with an amodal box that continues beyond its border and a KITTI truncation to match.
    for gt in (c for c in cars if float(c[1]) > 0.3):
        gt_xz = np.array([float(gt[11]), float(gt[13])])
        v = min(res["vehicles"], key=lambda v: np.linalg.norm(np.asarray(v["translation_cam"])[[0, 2]] - gt_xz))
        assert np.linalg.norm(np.asarray(v["translation_cam"])[[0, 2]] - gt_xz) < 2.0
        b = v["box_amodal_xyxy"]
        assert (b[0] < -10.0 if float(gt[4]) < 1.0 else b[2] > res["camera"]["width"] + 10.0), b
        assert 0.05 < v["truncation"] < 1.0 and float(v["kitti"].split()[1]) == round(v["truncation"], 2)


def _permo(*args, timeout=600):
    return subprocess.run([str(BIN / "permo"), "perceive", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def _one_error_line(r) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, r.stderr
    return lines[0]


def _png(path, width=320, height=96, seed=0):
    import cv2

    rng = np.random.default_rng(seed)
    img = np.full((height, width, 3), 110, np.uint8)
    img[height // 2:] = 70  # a "road" below a flat "sky": no vehicle for the detector
    img += rng.integers(0, 8, img.shape, dtype=np.uint8)
    assert cv2.imwrite(str(path), img)
    return path


def test_not_an_image_fails_fast_and_says_image(tmp_path):
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    r = _permo(Path(__file__).resolve().parents[2] / "README.md", "--out", tmp_path / "r.json", timeout=60)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    line = _one_error_line(r)
    assert "not an image" in line and "video" not in line.split("use permo-capture")[0]
    # Before torch is even imported (that alone is 1.1-1.5 CPU-s; this fails after about 0.2). CPU
    # time, not wall: the test machine is shared.
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    assert cpu < 1.0, cpu
    assert not list(tmp_path.iterdir())


def test_every_input_checked_before_any_work(tmp_path):
    a, b = _png(tmp_path / "a.png"), _png(tmp_path / "b.png", seed=1)
    out = tmp_path / "out"
    # A missing second image, two images for one --out, a calib folder without b's file: each fails
    # up front with one line and nothing written.
    assert "does not exist" in _one_error_line(_permo(a, tmp_path / "missing.png", "--out-dir", out, timeout=60))
    assert "--out-dir" in _one_error_line(_permo(a, b, "--out", tmp_path / "r.json", timeout=60))
    calib = tmp_path / "calib"
    calib.mkdir()
    (calib / "a.json").write_text('{"fx": 300, "fy": 300, "cx": 160, "cy": 48}')
    assert "b.txt" in _one_error_line(_permo(a, b, "--intrinsics", calib, "--out-dir", out, timeout=60))
    (tmp_path / "sub").mkdir()
    _png(tmp_path / "sub" / "a.png", seed=2)
    assert "same name" in _one_error_line(_permo(a, tmp_path / "sub", "--out-dir", out, timeout=60))
    assert not out.exists()


@pytest.mark.slow
def test_folder_run_writes_one_json_per_image_and_says_the_assumed_height(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    for i in range(3):
        _png(images / f"{i:06d}.png", seed=i)
    (images / "notes.txt").write_text("not an image: a folder's other files are left alone")
    calib = tmp_path / "calib"
    calib.mkdir()
    for i, fx in enumerate((250.0, 300.0, 350.0)):
        (calib / f"{i:06d}.json").write_text(json.dumps({"fx": fx, "fy": fx, "cx": 160, "cy": 48}))
    out = tmp_path / "out"
    r = _permo(images, "--intrinsics", calib, "--out-dir", out, "--viz", out / "viz", "-q")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.glob("*.json")) == ["000000.json", "000001.json", "000002.json"]
    assert len(list((out / "viz").glob("*.png"))) == 3
    for i, fx in enumerate((250.0, 300.0, 350.0)):
        res = json.loads((out / f"{i:06d}.json").read_text())
        assert res["camera"]["fx"] == fx  # each image its own calib, by stem
        # No vehicles to estimate the camera height from: the assumed 1.65 m is recorded and said.
        assert res["camera"]["height_source"] == "assumed" and res["camera"]["height_m"] == 1.65
    assert r.stderr.count("ASSUMED 1.65 m") == 3


@pytest.mark.external
@pytest.mark.slow
def test_type_probs_by_name_and_height_estimated_off_kitti(testdata, tmp_path):
    from core.camera import load_kitti_calib
    from core.types import VEHICLE_TYPES

    k = testdata / "kitti_object" / "training"
    K = load_kitti_calib(k / "calib" / "000008.txt").K
    intr = tmp_path / "cam.json"  # the same camera, but not a KITTI calib: no 1.65 m rig height to assume
    intr.write_text(json.dumps({"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}))
    r = _permo(k / "image_2" / "000008.png", "--intrinsics", intr, "--out", tmp_path / "r.json", "-q")
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "r.json").read_text())
    cam = res["camera"]
    assert cam["height_source"] == "estimated" and 0.3 <= cam["height_m"] <= 6.0
    assert cam["estimate"]["vehicles"] >= 3
    for v in res["vehicles"]:
        assert list(v["type_probs"]) == list(VEHICLE_TYPES)
        assert abs(sum(v["type_probs"].values()) - 1) < 1e-4
        assert v["type"] in VEHICLE_TYPES
