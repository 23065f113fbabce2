"""``permo eval real-masks``: the dense head's masks on a real photo with instance labels."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from permo_cli.evaluation.real_masks import score
from permo_cli.main import permo_main


def test_score_is_per_instance_best_iou():
    g1 = np.zeros((20, 20), bool)
    g1[2:8, 2:8] = True
    g2 = np.zeros((20, 20), bool)
    g2[10:18, 10:18] = True
    exact = score([g1.copy(), g2.copy()], [g1, g2], [0.9, 0.8])
    assert exact["instance_iou"] == [1.0, 1.0] and exact["mask_ap50"] == pytest.approx(100.0)
    half = g2.copy()
    half[14:] = False  # half the instance: IoU 0.5
    r = score([g1.copy(), half], [g1, g2], [0.9, 0.8])
    assert r["instance_iou"] == [1.0, 0.5] and r["mean_iou"] == pytest.approx(75.0)
    missed = score([g1.copy()], [g1, g2], [0.9])
    assert missed["instance_iou"] == [1.0, 0.0] and missed["mask_ap50"] < 100


def test_size_mismatch_is_a_clear_error(tmp_path, capsys):
    img, inst = tmp_path / "a.png", tmp_path / "b.png"
    cv2.imwrite(str(img), np.zeros((40, 60, 3), np.uint8))
    cv2.imwrite(str(inst), np.zeros((40, 50), np.uint16))
    assert permo_main(["eval", "real-masks", str(img), "--instances", str(inst)]) == 2
    assert "is 50x40 but the image is 60x40" in capsys.readouterr().err


@pytest.mark.external
@pytest.mark.slow
def test_cityscapes_cars(testdata, tmp_path, capsys):
    c = testdata / "cityscapes_sample"
    img = c / "leftImg8bit" / "val" / "frankfurt" / "frankfurt_000000_000294_leftImg8bit.png"
    inst = c / "gtFine" / "val" / "frankfurt" / "frankfurt_000000_000294_gtFine_instanceIds.png"
    viz = tmp_path / "o.png"
    assert permo_main(["eval", "real-masks", str(img), "--instances", str(inst), "--viz", str(viz), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["gt_instances"] == 2  # the third car has 6 pixels
    # Measured with dense_v5: 68 and 82 % IoU on gt boxes (63 and 84 on detector boxes).
    assert min(r["gt_boxes"]["instance_iou"]) > 0.5
    assert r["detector_boxes"]["predicted"] >= 2
    assert cv2.imread(str(viz)).shape == (128, 256, 3)
