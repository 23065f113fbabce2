"""AB3DMOT's 3D protocol (CLEAR with 3D IoU 0.25 and the sAMOTA sweep) on a hand-made case whose
answer is worked out below, and the AB3DMOT baseline on a clean sequence."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.tracking import ab3dmot
from benchmarks.tracking.kitti3d import clear_3d, evaluate_kitti_3d, prepare, recall_thresholds
from perceive.formats.kitti_tracking import KittiTrackingRow

N = 40


def _row(frame, tid, x, z, score=None, cls="Car", occ=0, height_px=60.0):
    return KittiTrackingRow(frame=frame, track_id=tid, type=cls, truncated=0.0, occluded=occ, alpha=0.0,
                            bbox_xyxy=np.array([100.0, 100.0, 200.0, 100.0 + height_px]),
                            dims_hwl=np.array([1.5, 1.6, 4.0]), location=np.array([x, 1.6, z]), rotation_y=0.0,
                            score=score)


def _case():
    """Two cars over 40 frames. Car A is tracked exactly by track 1; car B by track 2 for 20 frames
    and track 3 after (one ID switch); track 4, score 0.1, is a false positive in frames 0 and 1;
    track 5 follows car A 3 m behind (3D IoU 0.14: under 0.25, a false positive too) in frame 5."""
    gt = [_row(f, 0, 0.0, 10.0 + 0.5 * f) for f in range(N)] + [_row(f, 1, 5.0, 30.0) for f in range(N)]
    res = ([_row(f, 1, 0.0, 10.0 + 0.5 * f, 1.0) for f in range(N)]
           + [_row(f, 2 if f < 20 else 3, 5.0, 30.0, 1.0) for f in range(N)]
           + [_row(f, 4, -6.0, 20.0, 0.1) for f in (0, 1)] + [_row(5, 5, 0.0, 10.0 + 2.5 + 3.0, 0.9)])
    return {"0000": gt}, {"0000": res}, [("0000", N)]


def test_clear_3d_counts_at_iou_025():
    gt, res, seqmap = _case()
    c, scores = clear_3d(prepare(gt, res, seqmap))
    # TP 80, FP 2 (track 4) + 1 (track 5), FN 0, one ID switch: MOTA = 1 - 4 / 80
    assert (c.tp, c.fp, c.fn, c.idsw, c.n_gt) == (80, 3, 0, 1, 80)
    assert c.overlap == pytest.approx(80.0) and sorted(set(scores)) == [1.0]


def test_samota_sweep_on_the_worked_case():
    gt, res, seqmap = _case()
    # 80 true positives, all with track score 1: the thresholds at recalls 1/40 .. 40/40 are all 1,
    # which removes tracks 4 and 5 (FP 0, IDSW 1). sMOTA_r = clip(1 - (1 - (1 - r) 80) / (80 r)) is 1
    # for r <= 79/80, and 79/80 at r = 1: sAMOTA = (39 + 79/80) / 40; MOTA 1 - 1/80 at every point
    thr, rec = recall_thresholds([1.0] * 80, 80)
    assert len(thr) == 40 and rec[0] == pytest.approx(1 / 40) and rec[-1] == pytest.approx(1.0)
    s = evaluate_kitti_3d(gt, res, seqmap)
    assert s.samota == pytest.approx((39 + 79 / 80) / 40)
    assert s.amota == pytest.approx(1 - 1 / 80) and s.mota == pytest.approx(1 - 1 / 80)
    assert s.amotp == pytest.approx(1.0) and s.max_recall == pytest.approx(1.0)
    assert (s.fp, s.fn, s.idsw) == (0, 0, 1)


def test_ignored_ground_truth_is_neither_hit_nor_miss():
    gt = {"0000": [_row(0, 0, 0.0, 10.0), _row(0, 1, 5.0, 30.0, occ=3), _row(0, 2, -5.0, 20.0, cls="Van")]}
    res = {"0000": [_row(0, 1, 0.0, 10.0, 1.0), _row(0, 2, 5.0, 30.0, 1.0), _row(0, 3, -5.0, 20.0, 1.0),
                    _row(0, 4, 9.0, 50.0, 1.0, height_px=20.0)]}  # the last: 20 px tall, ignored if unmatched
    c, _ = clear_3d(prepare(gt, res, [("0000", 1)]))
    assert (c.fp, c.fn, c.n_gt) == (0, 0, 1)


def _det(frame, x, z, score):
    """A detection row of the benchmark's files: frame, type, 2D box, score, h w l, x y z, ry, alpha."""
    return np.array([frame, 2, 100, 100, 200, 160, score, 1.5, 1.6, 4.0, x, 1.6, z, 0.0, 0.0])


def test_ab3dmot_keeps_one_id_through_a_one_frame_miss_and_thresholds_the_mean_score():
    from benchmarks.tracking.kitti_benchmark import SequenceDetections

    rows = [_det(f, 0.0, 10.0 + 0.5 * f, 5.0) for f in range(12) if f != 6]
    rows += [_det(f, 8.0, 40.0, 1.0) for f in range(12)]  # a steady, weakly scored car
    dets = SequenceDetections("0000", 12, np.array(rows)[np.argsort([r[0] for r in rows], kind="stable")])
    out = ab3dmot.track_sequence(dets)
    ids = {r.track_id for r in out if r.location[0] == pytest.approx(0.0, abs=0.5)}
    assert len(ids) == 1  # the miss at frame 6 is bridged (it dies only after 2 misses)
    mine = sorted((r for r in out if r.track_id in ids), key=lambda r: r.frame)
    assert [r.frame for r in mine] == list(range(12))  # the missed frame is reported with the prediction
    assert mine[6].location[2] == pytest.approx(13.0, abs=0.3)
    kept = ab3dmot.threshold_mean_score(out)
    assert {r.track_id for r in kept} == ids  # mean score 1 < 3.24: the weak car is removed
