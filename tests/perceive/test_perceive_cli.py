"""permo perceive on a real KITTI frame: boxes, dense maps and fitted poses as JSON and KITTI lines."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

BIN = Path(sys.executable).parent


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
