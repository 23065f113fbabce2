"""Label-free quality figures: perfect detections score 1, missed and spurious vehicles lower them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from scenes.preview import posed_vehicles, render_instances
from scenes.quality import FrameDetections, format_quality, projected_box, quality_figures


def perfect_detections(scene, score=0.9):
    """Each frame's detections = the scene's own rendered silhouettes (mask over its box)."""
    cam = scene.camera
    out = []
    for i, f in enumerate(scene.frame_indices):
        posed = posed_vehicles(scene, i)
        inst = render_instances(posed, cam)
        boxes, masks = [], []
        for k, (t, T) in enumerate(posed):
            b = projected_box(t.mesh, T, cam)
            if b is None:
                continue
            x1, y1, x2, y2 = b
            # a mask grid over the box whose cells sample the silhouette at their centres
            h, w = 48, 48
            us = x1 + (x2 - x1) * (np.arange(w) + 0.5) / w
            vs = y1 + (y2 - y1) * (np.arange(h) + 0.5) / h
            m = inst[np.clip(np.round(vs).astype(int), 0, cam.height - 1)[:, None],
                     np.clip(np.round(us).astype(int), 0, cam.width - 1)[None, :]] == k + 1
            boxes.append(b)
            masks.append(m)
        out.append(FrameDetections(int(f), np.asarray(boxes, np.float32).reshape(-1, 4),
                                   np.full(len(boxes), score, np.float32), np.asarray(boxes, np.float32).reshape(-1, 4),
                                   tuple(masks)))
    return out


@pytest.fixture(scope="module")
def dets(moving_scene):
    return perfect_detections(moving_scene)


def test_a_scene_that_explains_every_detection_scores_one(moving_scene, dets):
    q = quality_figures(moving_scene, dets, moving_scene.camera)
    assert q["coverage"] == 1.0 and q["frames_with_vehicle_covered"] == 1.0
    assert q["reprojection_iou"] > 0.85 and q["reprojection_iou_matched"] > 0.85
    assert q["tracks"] == 3
    assert q["mean_track_length"] == pytest.approx(np.mean([len(t.frame_indices) for t in moving_scene.tracks]))
    assert q["detections_per_frame"] == pytest.approx(q["tracks_per_frame"])
    assert "coverage 1.00" in format_quality(q)


def test_a_missing_track_lowers_coverage_by_its_share(moving_scene, dets):
    dropped = moving_scene.tracks[0]
    scene = replace(moving_scene, tracks=moving_scene.tracks[1:])
    q = quality_figures(scene, dets, moving_scene.camera)
    full = quality_figures(moving_scene, dets, moving_scene.camera)
    n_dropped = full["confident_detections"] - q["matched_detections"]
    # every detection of the dropped vehicle is now unexplained (it is seen in every frame)
    assert n_dropped == len(dropped.frame_indices)
    assert q["coverage"] == pytest.approx(1 - n_dropped / full["confident_detections"])
    assert q["reprojection_iou"] < full["reprojection_iou"] - 0.1


def test_low_scores_and_spurious_detections(moving_scene, dets):
    weak = [replace(d, scores=np.full_like(d.scores, 0.3)) for d in dets]
    q = quality_figures(moving_scene, weak, moving_scene.camera)
    assert q["confident_detections"] == 0 and q["coverage"] is None
    extra = [replace(d, boxes=np.vstack([d.boxes, [[0, 0, 30, 30]]]), scores=np.append(d.scores, 0.9),
                     regions=np.vstack([d.regions, [[0, 0, 30, 30]]]), masks=(*d.masks, np.ones((8, 8), bool)))
             for d in dets]
    q = quality_figures(moving_scene, extra, moving_scene.camera)
    n = q["confident_detections"]
    assert q["coverage"] == pytest.approx((n - len(dets)) / n)
