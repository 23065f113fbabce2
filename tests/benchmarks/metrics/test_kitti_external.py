"""KITTI metrics on the real label_2 files of ../shared/testdata/kitti_object (10 frames, 21 cars)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from benchmarks.metrics.kitti3d import kitti_eval
from perceive.formats.kitti import read_label_folder, write_label_file

pytestmark = pytest.mark.external


@pytest.fixture(scope="module")
def labels(testdata):
    return read_label_folder(testdata / "kitti_object" / "training" / "label_2")


def as_detections(frames, change=lambda o: {}):
    """Every non-DontCare object as a detection with a distinct score (ties would merge thresholds)."""
    out, k = [], 0
    for fr in frames:
        dets = []
        for o in fr:
            if o.type == "DontCare":
                continue
            k += 1
            dets.append(dataclasses.replace(o, score=1.0 - 0.001 * k, **change(o)))
        out.append(dets)
    return out


def test_ground_truth_against_itself_scores_100(labels):
    assert len(labels) == 10
    gts = [labels[n] for n in sorted(labels)]
    assert sum(o.type == "Car" for fr in gts for o in fr) == 21
    r = kitti_eval(gts, as_detections(gts), sampling="interp")
    for e in r.entries:
        assert e.num_gt > 0
        for v in (e.ap2d_r40, e.ap2d_r11, e.bev_r40, e.bev_r11, e.ap3d_r40, e.ap3d_r11, e.aos_r40, e.aos_r11):
            assert v == pytest.approx(100.0)
    # the devkit's own sampling on so few cars: samples 0 .. n-1 are filled (n valid cars)
    d = kitti_eval(gts, as_detections(gts), sampling="devkit")
    for e in d.entries:
        n = e.num_gt
        assert e.ap3d_r40 == pytest.approx((min(n, 41) - 1) / 40 * 100)
        assert e.ap3d_r11 == pytest.approx(min(n, 11) / 11 * 100)


def test_perturbed_copy(labels):
    gts = [labels[n] for n in sorted(labels)]

    def along_heading(o):
        # a quarter of the length along the heading (cos ry, 0, -sin ry): BEV / 3D IoU = 0.75 / 1.25 = 0.6
        s = 0.25 * o.dimensions[2]
        x, y, z = o.location
        return {"location": (x + s * np.cos(o.rotation_y), y, z - s * np.sin(o.rotation_y))}

    r = kitti_eval(gts, as_detections(gts, along_heading), sampling="interp")
    for d in ("easy", "moderate", "hard"):
        assert r.get("Car", 0.7, d).ap3d_r40 == pytest.approx(0.0)
        assert r.get("Car", 0.7, d).bev_r40 == pytest.approx(0.0)
        assert r.get("Car", 0.5, d).ap3d_r40 == pytest.approx(100.0)
        assert r.get("Car", 0.7, d).ap2d_r40 == pytest.approx(100.0)  # image boxes untouched

    def flipped(o):
        return {"rotation_y": o.rotation_y + np.pi, "alpha": o.alpha + np.pi}

    r = kitti_eval(gts, as_detections(gts, flipped), sampling="interp")
    for e in r.entries:
        assert e.ap3d_r40 == pytest.approx(100.0) and e.aos_r40 == pytest.approx(0.0, abs=1e-9)


def test_cli_on_label_folders(permo_eval, labels, testdata, tmp_path, capsys):
    gts = {n: labels[n] for n in sorted(labels)}
    dets = as_detections(list(gts.values()))
    for name, d in zip(gts, dets):
        write_label_file(tmp_path / f"{name}.txt", d)
    rc = permo_eval(["pose", "--pred", str(tmp_path), "--gt", str(testdata / "kitti_object" / "training"),
                     "--json", "--kitti-sampling", "interp"])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["num_frames"] == 10 and all(e["ap3d_r40"] == pytest.approx(100.0) for e in rep["entries"])
    assert rep["shape_whl_car_iou3d_0.5"]["count"] == 21
    assert rep["shape_whl_car_iou3d_0.5"]["mean_abs_m"]["width"] == pytest.approx(0.0, abs=1e-5)
