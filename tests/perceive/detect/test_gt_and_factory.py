"""gt backend on a hand-written label file; factory errors (unknown name, missing model files)."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import InputError
from perceive.detect import DETECTOR_NAMES, make_detector
from perceive.detect.gt import GtDetector, read_kitti_labels

LABELS = """\
Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59
Van 0.10 1 1.57 100.00 150.00 200.00 250.00 2.10 1.90 4.80 -10.0 1.70 20.0 1.50
Truck 0.00 2 -1.57 599.41 156.40 629.75 189.25 2.85 2.63 12.34 0.47 1.49 69.44 -1.56
Pedestrian 0.00 0 -0.20 712.40 143.00 810.73 307.92 1.89 0.48 1.20 1.84 1.47 8.41 0.01
DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10
"""


def test_read_kitti_labels(tmp_path):
    f = tmp_path / "000042.txt"
    f.write_text(LABELS)
    rows = read_kitti_labels(f)
    assert [r.type for r in rows] == ["Car", "Van", "Truck", "Pedestrian", "DontCare"]
    assert rows[1].truncation == pytest.approx(0.10) and rows[1].occlusion == 1
    np.testing.assert_allclose(rows[0].box_xyxy, [587.01, 173.33, 614.12, 200.12])
    assert rows[0].height_px == pytest.approx(26.79)


def test_gt_detector_maps_classes(tmp_path):
    (tmp_path / "000042.txt").write_text(LABELS)
    det = make_detector("gt", labels=tmp_path)
    dets = det.detect(np.zeros((375, 1242, 3), np.uint8), frame_id="000042")
    assert [d.label for d in dets] == ["car", "car", "truck"]  # Car, Van -> car; Truck -> truck; rest dropped
    assert all(d.score == 1.0 and d.detector == "gt" for d in dets)
    np.testing.assert_allclose(dets[2].box_xyxy, [599.41, 156.40, 629.75, 189.25], rtol=1e-6)
    # a single file needs no frame id
    assert len(GtDetector(tmp_path / "000042.txt").detect(None)) == 3


def test_gt_detector_errors(tmp_path):
    (tmp_path / "bad.txt").write_text("Car 0.0 0\n")
    with pytest.raises(InputError, match="15 fields"):
        GtDetector(tmp_path / "bad.txt").detect(None)
    with pytest.raises(InputError, match="frame id"):
        GtDetector(tmp_path).detect(None)
    with pytest.raises(InputError, match="not found"):
        GtDetector(tmp_path).detect(None, frame_id="000000")
    with pytest.raises(InputError, match="labels"):
        make_detector("gt")
    with pytest.raises(InputError, match="not found"):
        make_detector("gt", labels=tmp_path / "nope")


def test_factory_unknown_and_permo():
    assert DETECTOR_NAMES[0] == "ssd-mobilenet"
    with pytest.raises(InputError, match="unknown detector"):
        make_detector("yolo")
    with pytest.raises(InputError, match="permo"):
        make_detector("permo")
    with pytest.raises(InputError, match="preset"):
        make_detector("ssd-mobilenet", "turbo")


def test_bad_model_path_is_input_error(tmp_path, monkeypatch):
    with pytest.raises(InputError, match="frozen_inference_graph.pb"):
        make_detector("ssd-mobilenet", model_dir=tmp_path)
    monkeypatch.setenv("PERMO_SSD_MODEL_DIR", str(tmp_path / "missing"))
    with pytest.raises(InputError, match="not found"):
        make_detector("ssd-mobilenet")


def test_corrupt_model_file_is_input_error(tmp_path):
    from perceive.detect.ssd_mobilenet import GRAPH_FILE, TEXT_GRAPH_FILE

    (tmp_path / GRAPH_FILE).write_bytes(b"not a graph")
    (tmp_path / TEXT_GRAPH_FILE).write_text("garbage {")
    det = make_detector("ssd-mobilenet", model_dir=tmp_path)  # files exist: loading is lazy
    with pytest.raises(InputError, match="cannot load"):
        det.detect(np.zeros((100, 100, 3), np.uint8))
