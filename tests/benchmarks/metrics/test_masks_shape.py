"""Mask AP (pycocotools), silhouette IoU and the shape metrics on hand-worked cases."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from benchmarks.metrics.masks import MaskInstance, encode_mask, mask_ap, mask_ap_from_files
from benchmarks.metrics.shape_metrics import (
    dimension_errors,
    mesh_dimensions,
    mesh_distance,
    point_triangle_distance,
)
from benchmarks.metrics.silhouette import rasterize_triangles, render_silhouettes, silhouette_iou
from core.errors import InputError


def square(h, w, r0, r1, c0, c1):
    m = np.zeros((h, w), bool)
    m[r0:r1, c0:c1] = True
    return m


def test_mask_ap_perfect_is_100():
    gts = {"a": [MaskInstance(square(50, 60, 10, 30, 10, 30)), MaskInstance(square(50, 60, 5, 25, 35, 55))],
           "b": [MaskInstance(square(40, 40, 0, 20, 0, 20))]}
    preds = {k: [MaskInstance(g.mask, score=0.9 - 0.1 * i) for i, g in enumerate(v)] for k, v in gts.items()}
    r = mask_ap(preds, gts)
    assert (r.map, r.ap50, r.ap75) == pytest.approx((100.0, 100.0, 100.0))
    assert (r.num_gt, r.num_det) == (3, 3)


def test_mask_ap_partial_by_hand():
    # second mask shifted 4 of 20 columns: IoU = 320 / 480 = 2/3 -> TP at IoU .50 .. .65 (4 thresholds),
    # FP from .70 (6 thresholds) where AP = 51/101 (recall 1/2 at precision 1, COCO 101 points)
    g1, g2 = square(50, 60, 10, 30, 10, 30), square(50, 60, 5, 25, 35, 55)
    p2 = square(50, 60, 5, 25, 39, 59)
    r = mask_ap({"a": [MaskInstance(g1, 0.9), MaskInstance(p2, 0.8)]}, {"a": [MaskInstance(g1), MaskInstance(g2)]})
    half = 51 / 101 * 100
    assert r.ap50 == pytest.approx(100.0)
    assert r.ap75 == pytest.approx(half)
    assert r.map == pytest.approx((4 * 100.0 + 6 * half) / 10)


def test_mask_ap_from_coco_files(tmp_path):
    m = square(20, 20, 2, 12, 2, 12)
    gt = {"images": [{"id": 1, "height": 20, "width": 20}], "categories": [{"id": 1, "name": "car"}],
          "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "segmentation": encode_mask(m),
                           "area": 100.0, "bbox": [2, 2, 10, 10], "iscrowd": 0}]}
    dt = [{"image_id": 1, "category_id": 1, "segmentation": encode_mask(m), "score": 0.9}]
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "dt.json").write_text(json.dumps(dt))
    assert mask_ap_from_files(tmp_path / "gt.json", tmp_path / "dt.json").map == pytest.approx(100.0)
    (tmp_path / "bad.json").write_text(json.dumps([{"image_id": 7, "category_id": 1, "segmentation": {},
                                                    "score": 1}]))
    with pytest.raises(InputError, match="image_id 7"):
        mask_ap_from_files(tmp_path / "gt.json", tmp_path / "bad.json")


def test_rasterizer_samples_pixel_centres():
    # a 8 x 8 square from (2, 2) to (10, 10) covers pixel centres 2..9 in both directions: 64 pixels
    tris = np.array([[[2, 2], [10, 2], [10, 10]], [[2, 2], [10, 10], [2, 10]]], float)
    m = rasterize_triangles(tris, 20, 20)
    assert m.sum() == 64 and m[2, 2] and m[9, 9] and not m[10, 10]
    assert rasterize_triangles(tris + 0.5, 20, 20).sum() == 64


def test_silhouette_iou_self_and_stretched_box():
    box = trimesh.creation.box(extents=(2.0, 1.0, 0.6))
    assert silhouette_iou(box.vertices, box.faces, box.vertices, box.faces) == pytest.approx(1.0)
    # twice as tall (about the same centre): every view's silhouette doubles vertically -> IoU 1/2
    tall = trimesh.creation.box(extents=(2.0, 1.0, 1.2))
    iou = silhouette_iou(box.vertices, box.faces, tall.vertices, tall.faces, image_size=256)
    assert iou == pytest.approx(0.5, abs=0.01)
    # translation does not matter (shape only), the up axis does
    moved = box.vertices + [5.0, -2.0, 1.0]
    assert silhouette_iou(box.vertices, box.faces, moved, box.faces) == pytest.approx(1.0)
    s = render_silhouettes(box.vertices, box.faces, n_views=4, image_size=32)
    assert s.shape == (4, 32, 32) and s.any(axis=(1, 2)).all()


@pytest.mark.external
def test_silhouettes_of_an_apollocar3d_model(testdata):
    m = json.loads((testdata / "apollocar3d_models" / "aodi-a6.json").read_text())
    v, f = np.array(m["vertices"]), np.array(m["faces"]) - 1
    assert silhouette_iou(v, f, v, f, up=(0, -1, 0)) == pytest.approx(1.0)
    assert mesh_dimensions(v, up=(0, -1, 0), forward=(0, 0, 1)) == pytest.approx([2.10, 1.51, 5.23], abs=0.01)


def test_dimension_errors_percent_as_the_paper():
    gt = np.array([[2.0, 1.5, 4.0], [2.2, 1.7, 5.0]])
    pred = gt + np.array([[0.1, -0.1, 0.2], [-0.1, 0.1, 0.0]])
    e = dimension_errors(pred, gt)
    assert e.mean_abs_m == pytest.approx((0.1, 0.1, 0.1))
    assert e.percent_of_mean_gt == pytest.approx((0.1 / 2.1 * 100, 0.1 / 1.6 * 100, 0.1 / 4.5 * 100))
    assert e.mean_relative_percent[2] == pytest.approx((0.2 / 4.0 + 0.0) / 2 * 100)
    assert e.count == 2


def test_mesh_distance_of_boxes():
    a = trimesh.creation.box(extents=(4.0, 2.0, 1.5))
    assert mesh_distance(a.vertices, a.faces, a.vertices, a.faces).hausdorff == pytest.approx(0.0, abs=1e-9)
    b = trimesh.creation.box(extents=(4.0, 2.0, 1.7))
    d = mesh_distance(a.vertices, a.faces, b.vertices, b.faces, samples=4000)
    # top and bottom faces (16 of 34 m^2 of a) are 0.1 m from b, the rest lies on b
    assert d.pred_to_gt_mean == pytest.approx(0.1 * 16 / 34, rel=0.1)
    assert d.hausdorff == pytest.approx(0.1, abs=1e-9)
    pts = np.array([[0.0, 0.0, 5.0], [3.0, 0.0, 0.0], [3.0, 2.0, 1.75]])
    assert point_triangle_distance(pts, a.triangles) == pytest.approx([4.25, 1.0, np.sqrt(3.0)])
    assert mesh_dimensions(a.vertices) == pytest.approx([2.0, 1.5, 4.0])


@pytest.mark.external
def test_mask_ap_on_cityscapes_instances(testdata):
    import cv2

    from benchmarks.metrics.masks import masks_from_instance_map

    path = testdata / "cityscapes_sample" / "gtFine" / "val" / "frankfurt" / "frankfurt_000000_000294_gtFine_instanceIds.png"
    ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    gts = masks_from_instance_map(ids)
    assert len(gts) == 3  # cars 26000 .. 26002
    preds = [MaskInstance(g.mask, score=0.9 - 0.1 * k) for k, g in enumerate(gts)]
    assert mask_ap({"f": preds}, {"f": gts}).map == pytest.approx(100.0)
    # the largest car dilated by a few pixels: still a hit at IoU 0.5, a miss at the strictest thresholds
    big = max(range(3), key=lambda k: gts[k].mask.sum())
    grown = cv2.dilate(gts[big].mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    iou = (grown & gts[big].mask).sum() / (grown | gts[big].mask).sum()
    preds[big] = MaskInstance(grown, score=preds[big].score)
    r = mask_ap({"f": preds}, {"f": gts})
    assert 0.5 < iou < 0.95 and r.ap50 == pytest.approx(100.0) and r.map < 100.0
