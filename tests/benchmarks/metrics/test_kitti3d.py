"""KITTI AP2D / BEV / 3D / AOS on hand-worked cases: IoU geometry, difficulty, DontCare, R40 vs R11."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from benchmarks.metrics.kitti3d import (
    bev_overlap,
    box3d_overlap,
    clip_convex,
    get_thresholds,
    image_box_overlap,
    kitti_eval,
    match_3d,
    polygon_area,
)
from perceive.formats.kitti import (
    KittiObject,
    format_line,
    parse_line,
    read_label_file,
    write_label_file,
)


def obj(type_="Car", x=0.0, z=20.0, ry=0.0, bbox=(100.0, 100.0, 200.0, 160.0), occ=0, trunc=0.0, score=None,
        dims=(1.5, 1.8, 4.0), alpha=None):
    return KittiObject(type=type_, truncated=trunc, occluded=occ, alpha=ry if alpha is None else alpha,
                       bbox=bbox, dimensions=dims, location=(x, 1.6, z), rotation_y=ry, score=score)


def det(o: KittiObject, score: float, **changes) -> KittiObject:
    return dataclasses.replace(o, score=score, **changes)


def many_cars(n=50):
    """n frames with one easy car each (enough objects for the devkit's 41-point recall sampling)."""
    return [[obj(x=float(i % 7) - 3.0, z=10.0 + i, ry=0.1 * i)] for i in range(n)]


# --- geometry ----------------------------------------------------------------------------------


def test_box_iou_identical_half_overlap_and_rotated():
    a = np.array([[0.0, 1.6, 20.0, 1.5, 2.0, 4.0, 0.0]])  # x y z h w l ry
    assert bev_overlap(a, a)[0, 0] == pytest.approx(1.0)
    assert box3d_overlap(a, a)[0, 0] == pytest.approx(1.0)
    half = a.copy()
    half[0, 0] += 2.0  # half the length (ry = 0: length along camera x): inter 1/2, union 3/2
    assert bev_overlap(a, half)[0, 0] == pytest.approx(1.0 / 3.0)
    assert box3d_overlap(a, half)[0, 0] == pytest.approx(1.0 / 3.0)
    rot = a.copy()
    rot[0, 6] = np.pi / 2  # 4x2 vs 2x4 about the same centre: inter 2x2 = 4, union 8 + 8 - 4
    assert bev_overlap(a, rot)[0, 0] == pytest.approx(1.0 / 3.0)
    up = a.copy()
    up[0, 1] -= 0.75  # half the height higher: BEV 1, 3D inter V/2, union 3V/2
    assert bev_overlap(a, up)[0, 0] == pytest.approx(1.0)
    assert box3d_overlap(a, up)[0, 0] == pytest.approx(1.0 / 3.0)
    far = a.copy()
    far[0, 2] += 10
    assert bev_overlap(a, far)[0, 0] == 0.0 and box3d_overlap(a, far)[0, 0] == 0.0
    # 45 degrees: a 2x2 square and the same square rotated: octagon of area 8 (sqrt2 - 1) = 3.3137
    sq = np.array([[0.0, 1.0, 0.0, 1.0, 2.0, 2.0, 0.0]])
    sq45 = sq.copy()
    sq45[0, 6] = np.pi / 4
    inter = 8 * (np.sqrt(2) - 1)
    assert bev_overlap(sq, sq45)[0, 0] == pytest.approx(inter / (8 - inter))


def test_polygon_clipping_and_2d_overlap():
    s1 = np.array([[0, 0], [2, 0], [2, 2], [0, 2.0]])
    s2 = s1 + 1.0
    assert polygon_area(clip_convex(s1, s2)) == pytest.approx(1.0)
    assert len(clip_convex(s1, s1 + 5.0)) == 0
    b = np.array([[0, 0, 10, 10.0]])
    assert image_box_overlap(b, b + [5, 0, 5, 0])[0, 0] == pytest.approx(50 / 150)
    assert image_box_overlap(b, np.array([[0, 0, 5, 10.0]]), criterion=0)[0, 0] == pytest.approx(0.5)


def test_label_line_round_trip(tmp_path):
    line = "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57"
    o = parse_line(line)
    assert o.type == "Car" and o.dimensions == (1.67, 1.87, 3.69) and o.location[2] == 58.49 and o.score is None
    o2 = dataclasses.replace(o, score=0.75)
    assert parse_line(format_line(o2)) == o2
    write_label_file(tmp_path / "000000.txt", [o, o2])
    assert read_label_file(tmp_path / "000000.txt") == [o, o2]


def test_get_thresholds_picks_scores_nearest_recall_steps():
    # 80 objects, 40 TP scores: recall steps of 1/40 = 2 objects -> every other score from the first
    th = get_thresholds(np.linspace(1.0, 0.61, 40), 80, 41)
    assert len(th) == 21 and th[0] == pytest.approx(1.0) and th[-1] == pytest.approx(0.61)


# --- AP ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("sampling", ["devkit", "interp"])
def test_perfect_predictions_score_100(sampling):
    gts = many_cars(50)
    dets = [[det(o, 1.0 - 0.01 * i) for o in fr] for i, fr in enumerate(gts)]
    r = kitti_eval(gts, dets, sampling=sampling)
    for e in r.entries:
        assert e.num_gt == 50
        for v in (e.ap2d_r40, e.ap2d_r11, e.bev_r40, e.bev_r11, e.ap3d_r40, e.ap3d_r11, e.aos_r40, e.aos_r11):
            assert v == pytest.approx(100.0)


def test_flipped_yaw_keeps_ap3d_but_aos_drops_to_zero():
    gts = many_cars(50)
    dets = [[det(o, 1.0 - 0.01 * i, rotation_y=o.rotation_y + np.pi, alpha=o.alpha + np.pi) for o in fr]
            for i, fr in enumerate(gts)]
    e = kitti_eval(gts, dets).get("Car", 0.7, "moderate")
    assert e.ap3d_r40 == pytest.approx(100.0) and e.bev_r40 == pytest.approx(100.0)
    assert e.ap2d_r40 == pytest.approx(100.0)
    assert e.aos_r40 == pytest.approx(0.0, abs=1e-9) and e.aos_r11 == pytest.approx(0.0, abs=1e-9)


def test_aos_skipped_when_a_detection_has_no_alpha():
    gts = many_cars(3)
    dets = [[det(o, 0.9, alpha=-10.0) for o in fr] for fr in gts]
    e = kitti_eval(gts, dets, sampling="interp").get()
    assert e.aos_r40 is None and e.ap3d_r40 == pytest.approx(100.0)


def test_r40_vs_r11_half_recall():
    # 2 cars, 1 found with precision 1: R40 = samples 1/40 .. 20/40 = 50; R11 = 0, .1 .. .5 = 6/11
    gts = [[obj(x=-4.0), obj(x=4.0, bbox=(300, 100, 400, 160))]]
    dets = [[det(gts[0][0], 0.9)]]
    e = kitti_eval(gts, dets, sampling="interp").get()
    assert e.ap3d_r40 == pytest.approx(50.0) and e.ap3d_r11 == pytest.approx(600.0 / 11.0)
    # the same recall 0.5 on a large set with the devkit's sampling gives the same numbers
    big = many_cars(80)
    dets_big = [[det(o, 1.0 - 0.01 * i) for o in fr] if i < 40 else [] for i, fr in enumerate(big)]
    e = kitti_eval(big, dets_big).get()
    assert e.ap3d_r40 == pytest.approx(50.0) and e.ap3d_r11 == pytest.approx(600.0 / 11.0)
    # devkit sampling on 2 objects: one threshold fills sample 0 only (its known small-set quirk)
    e = kitti_eval(gts, dets, sampling="devkit").get()
    assert e.ap3d_r40 == pytest.approx(0.0) and e.ap3d_r11 == pytest.approx(100.0 / 11.0)


def test_false_positive_ranked_first_halves_precision():
    gts = [[obj(x=0.0)]]
    dets = [[det(obj(x=0.0), 0.5), det(obj(x=8.0, bbox=(400, 100, 500, 160)), 0.9)]]
    e = kitti_eval(gts, dets, sampling="interp").get()
    assert e.ap3d_r40 == pytest.approx(50.0) and e.ap2d_r40 == pytest.approx(50.0)
    dets_low = [[det(obj(x=0.0), 0.5), det(obj(x=8.0, bbox=(400, 100, 500, 160)), 0.1)]]
    assert kitti_eval(gts, dets_low, sampling="interp").get().ap3d_r40 == pytest.approx(100.0)


def test_shifted_box_fails_07_passes_05():
    # 0.6 m along the 4 m length: BEV IoU 3.4 / 4.6 = 0.739 (> 0.7); 1.0 m: 3 / 5 = 0.6 (< 0.7, > 0.5)
    gts = [[obj(x=0.0)]]
    r = kitti_eval(gts, [[det(obj(x=1.0), 0.9)]], sampling="interp")
    assert r.get("Car", 0.7).ap3d_r40 == pytest.approx(0.0) and r.get("Car", 0.7).bev_r40 == pytest.approx(0.0)
    assert r.get("Car", 0.5).ap3d_r40 == pytest.approx(100.0)
    r = kitti_eval(gts, [[det(obj(x=0.6), 0.9)]], sampling="interp")
    assert r.get("Car", 0.7).ap3d_r40 == pytest.approx(100.0)


def test_difficulty_filtering():
    easy = obj(x=-4.0)
    occluded = obj(x=4.0, occ=1, bbox=(300, 100, 400, 160))  # moderate/hard only
    small = obj(x=0.0, z=40.0, bbox=(500, 100, 540, 130))  # 30 px high: not easy
    truncated = obj(x=8.0, trunc=0.4, bbox=(600, 100, 700, 160))  # hard only
    gts = [[easy, occluded, small, truncated]]
    all_found = [[det(o, 0.9 - 0.1 * k) for k, o in enumerate(gts[0])]]
    r = kitti_eval(gts, all_found, sampling="interp")
    assert [r.get("Car", 0.7, d).num_gt for d in ("easy", "moderate", "hard")] == [1, 3, 4]
    for d in ("easy", "moderate", "hard"):
        # detections on cars outside the difficulty are neither TP nor FP
        assert r.get("Car", 0.7, d).ap3d_r40 == pytest.approx(100.0)
    only_easy = [[det(easy, 0.9)]]
    r = kitti_eval(gts, only_easy, sampling="interp")
    assert r.get("Car", 0.7, "easy").ap3d_r40 == pytest.approx(100.0)
    assert r.get("Car", 0.7, "moderate").ap3d_r40 == pytest.approx(100.0 * 13 / 40)  # recall 1/3: 13 samples
    assert r.get("Car", 0.7, "hard").ap3d_r40 == pytest.approx(100.0 * 10 / 40)  # recall 1/4: 10 samples


def test_small_detections_ignored_and_van_neither_hit_nor_miss():
    car = obj(x=-4.0)
    van = obj("Van", x=4.0, bbox=(300, 100, 400, 160))
    gts = [[car, van]]
    tiny_fp = det(obj(x=10.0, z=60.0, bbox=(700, 100, 720, 120)), 0.95)  # 20 px: below every min height
    dets = [[det(car, 0.9), det(van, 0.8, type="Car"), tiny_fp]]
    e = kitti_eval(gts, dets, sampling="interp").get("Car", 0.7, "moderate")
    assert e.num_gt == 1 and e.ap3d_r40 == pytest.approx(100.0)
    # a Van that nobody detects is not a miss either
    assert kitti_eval(gts, [[det(car, 0.9)]], sampling="interp").get().ap3d_r40 == pytest.approx(100.0)


def test_dontcare_absorbs_false_positive():
    car = obj(x=-4.0)
    dc = KittiObject("DontCare", -1, -1, -10, (480.0, 90.0, 620.0, 180.0), (-1, -1, -1), (-1000, -1000, -1000), -10)
    gts = [[car, dc]]
    fp = det(obj(x=6.0, z=30.0, bbox=(500.0, 100.0, 600.0, 170.0)), 0.95)  # inside the DontCare box
    dets = [[det(car, 0.5), fp]]
    e = kitti_eval(gts, dets, sampling="interp").get()
    assert e.ap2d_r40 == pytest.approx(100.0) and e.aos_r40 == pytest.approx(100.0)
    # as the devkit: DontCare has no 3D box, so the FP still counts in BEV / 3D (precision 1/2)
    assert e.ap3d_r40 == pytest.approx(50.0) and e.bev_r40 == pytest.approx(50.0)
    e3 = kitti_eval(gts, dets, sampling="interp", dontcare_3d=True).get()
    assert e3.ap3d_r40 == pytest.approx(100.0)
    # outside the DontCare region it is a plain FP
    fp_out = det(obj(x=6.0, z=30.0, bbox=(800.0, 100.0, 900.0, 170.0)), 0.95)
    assert kitti_eval(gts, [[det(car, 0.5), fp_out]], sampling="interp").get().ap2d_r40 == pytest.approx(50.0)


def test_no_ground_truth_gives_nan():
    e = kitti_eval([[obj("Pedestrian")]], [[]], sampling="interp").get()
    assert e.num_gt == 0 and np.isnan(e.ap3d_r40)


def test_match_3d_for_dimension_errors():
    gts = [[obj(x=0.0), obj(x=10.0)]]
    dets = [[det(obj(x=10.2), 0.8), det(obj(x=0.1, dims=(1.5, 1.8, 4.2)), 0.9)]]
    assert match_3d(gts, dets) == [(0, 1, 0), (0, 0, 1)]
