"""Label-free quality figures: perfect detections score 1, missed and spurious vehicles lower them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from scenes.preview import posed_vehicles, render_instances
from scenes.quality import FrameDetections, format_quality, pack_mask, projected_box, quality_figures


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
                                   tuple(pack_mask(m) for m in masks)))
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
                     regions=np.vstack([d.regions, [[0, 0, 30, 30]]]), masks=(*d.masks, pack_mask(np.ones((8, 8), bool))))
             for d in dets]
    q = quality_figures(moving_scene, extra, moving_scene.camera)
    n = q["confident_detections"]
    assert q["coverage"] == pytest.approx((n - len(dets)) / n)


def _frames(boxes_per_frame):
    return [FrameDetections(i, np.asarray(b, np.float32).reshape(-1, 4), np.full(len(b), 0.9, np.float32),
                            np.asarray(b, np.float32).reshape(-1, 4), tuple(pack_mask(np.ones((4, 4), bool)) for _ in b))
            for i, b in enumerate(boxes_per_frame)]


def test_detection_chains_count_the_vehicles_seen():
    from scenes.quality import detection_chains

    car = [[10 + 4 * i, 50, 60 + 4 * i, 90] for i in range(10)]
    # One car in every frame but a missed one, another whose view breaks for longer than the gap, one
    # spurious box in a single frame.
    frames = [[car[i]] if i != 3 else [] for i in range(10)]
    for i in (0, 1, 2, 6, 7, 8):
        frames[i] = frames[i] + [[200, 40, 260, 100]]
    frames[4] = frames[4] + [[400, 10, 420, 30]]
    assert detection_chains(_frames(frames)) == 3  # the first car, the second car twice
    assert detection_chains(_frames(frames), max_gap=3) == 2
    assert detection_chains(_frames(frames), min_length=1) == 4  # the spurious box too


def test_fragmentation_is_tracks_over_the_vehicles_seen(moving_scene, dets):
    q = quality_figures(moving_scene, dets, moving_scene.camera)
    assert q["detection_chains"] == 3 and q["tracks_per_vehicle"] == pytest.approx(1.0)
    # The first vehicle as two tracks: one vehicle seen, two tracks.
    t = moving_scene.tracks[0]
    half = len(t.frame_indices) // 2

    def part(sel, tid):
        return replace(t, track_id=tid, frame_indices=t.frame_indices[sel], times_s=t.times_s[sel],
                       translations=t.translations[sel], quaternions_xyzw=t.quaternions_xyzw[sel],
                       observed=t.observed[sel])

    split = replace(moving_scene, tracks=(part(slice(None, half), t.track_id), part(slice(half, None), 99),
                                          *moving_scene.tracks[1:]))
    q = quality_figures(split, dets, moving_scene.camera)
    assert q["tracks_per_vehicle"] == pytest.approx(4 / 3)
    assert "1.33 tracks per vehicle seen (3 confident-detection chains)" in format_quality(q)


def test_packed_masks_come_back_as_they_were():
    rng = np.random.default_rng(0)
    for shape in [(1, 1), (7, 5), (64, 64)]:
        m = rng.random(shape) > 0.5
        p = pack_mask(m)
        assert p.bits.nbytes == -(-m.size // 8)
        np.testing.assert_array_equal(p.unpack(), m)
