"""A3DP-Abs / A3DP-Rel on hand-worked cases (levels, matching, pooling, 101-point interpolation)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.metrics.a3dp import (
    CarInstance,
    ShapeConfig,
    a3dp_criteria,
    a3dp_eval,
    interpolated_ap,
    rotation_distance_deg,
    translation_distance,
)


def car(x=0.0, y=1.5, z=10.0, roll=0.0, pitch=0.0, yaw=0.0, car_id=1, score=1.0):
    return CarInstance(pose=[roll, pitch, yaw, x, y, z], car_id=car_id, score=score)


def gt_scene():
    return {"img0": [car(x=-3, z=10, yaw=0.3, car_id=1), car(x=4, z=25, yaw=-1.0, car_id=2)],
            "img1": [car(x=1, z=15, pitch=0.2, car_id=3)]}


def copy_as_preds(gts, **shift):
    out = {}
    score = 0.99
    for name, cars in gts.items():
        out[name] = []
        for c in cars:
            p = c.pose.copy()
            p[3] += shift.get("dx", 0.0)
            p[2] += shift.get("dyaw", 0.0)
            out[name].append(CarInstance(pose=p, car_id=c.car_id, score=score))
            score -= 0.01
    return out


def test_criteria_paper_and_official():
    paper = a3dp_criteria("abs", "paper")
    assert [c.rotation_deg for c in paper] == pytest.approx(np.linspace(30, 3, 10))
    assert [c.translation for c in paper] == pytest.approx([2.8, 2.5, 2.2, 1.9, 1.6, 1.3, 1.0, 0.7, 0.4, 0.1])
    assert [c.shape for c in paper] == pytest.approx(np.linspace(0.5, 0.95, 10))
    # c-s = c5: shape 0.75, 1.3 m, 15 degrees (docs/design.md#a3dp)
    assert (paper[5].shape, paper[5].translation, paper[5].rotation_deg) == pytest.approx((0.75, 1.3, 15.0))
    assert [c.rotation_deg for c in a3dp_criteria("abs", "official")] == pytest.approx(np.linspace(50, 5, 10))
    assert [c.translation for c in a3dp_criteria("rel")] == pytest.approx(np.linspace(0.10, 0.01, 10))


def test_perfect_predictions_score_100_everywhere():
    gts = gt_scene()
    for mode in ("abs", "rel"):
        r = a3dp_eval(copy_as_preds(gts), gts, mode=mode)
        assert r.mean == pytest.approx(100.0)
        assert r.ap == pytest.approx((100.0,) * 10)
        assert r.c_l == pytest.approx(100.0) and r.c_s == pytest.approx(100.0)
        assert (r.num_gt, r.num_det, r.num_images) == (3, 3, 2)


def test_translation_shift_passes_loose_fails_strict():
    # 1.15 m: within 2.8 .. 1.3 m (c0..c5), beyond 1.0 .. 0.1 m (c6..c9) -> 6 of 10 levels at 100
    gts = gt_scene()
    r = a3dp_eval(copy_as_preds(gts, dx=1.15), gts)
    assert r.ap == pytest.approx((100.0,) * 6 + (0.0,) * 4)
    assert r.mean == pytest.approx(60.0)
    assert r.c_l == pytest.approx(100.0) and r.c_s == pytest.approx(100.0)


def test_thresholds_are_inclusive():
    t = a3dp_criteria("abs")[9].translation  # 0.1 m, exactly as computed by linspace
    gts = {"a": [car(x=0.0)]}
    r = a3dp_eval({"a": [car(x=t)]}, gts)
    assert r.ap[9] == pytest.approx(100.0)


def test_rotation_of_10_degrees_passes_levels_with_threshold_at_least_10():
    gts = gt_scene()
    r = a3dp_eval(copy_as_preds(gts, dyaw=np.radians(10.0)), gts)
    # paper rotation thresholds 30, 27, .., 12 (c0..c6) >= 10; 9, 6, 3 (c7..c9) < 10
    assert r.ap == pytest.approx((100.0,) * 7 + (0.0,) * 3)
    assert r.mean == pytest.approx(70.0)
    # official 50, 45, .., 10: 9.5 degrees passes c0..c8, fails c9 (5 degrees)
    r_off = a3dp_eval(copy_as_preds(gts, dyaw=np.radians(9.5)), gts, levels="official")
    assert r_off.ap == pytest.approx((100.0,) * 9 + (0.0,)) and r_off.levels == "official"


def test_rotation_distance_formula():
    # 2 arccos(|q1.q2|): a yaw of 10 degrees is 10 degrees whatever the sign convention; q and -q equal
    d = rotation_distance_deg([[0.1, 0.2, 0.3]], [[0.1, 0.2, 0.3 + np.radians(10)]])
    assert d[0, 0] == pytest.approx(10.0, abs=1e-9)
    assert rotation_distance_deg([[0, 0, np.pi]], [[0, 0, -np.pi]])[0, 0] == pytest.approx(0.0, abs=1e-6)
    # R = Rz(yaw) Ry(pitch) Rx(roll): roll pi/2 then yaw pi/2 differs from yaw then roll
    from scipy.spatial.transform import Rotation
    Rm = Rotation.from_matrix(
        np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]) @ np.array([[1, 0, 0], [0, 0, -1.0], [0, 1, 0]]))
    q = Rm.as_quat()
    assert rotation_distance_deg([[np.pi / 2, 0, np.pi / 2]], [[0, 0, 0]])[0, 0] == pytest.approx(
        np.degrees(2 * np.arccos(abs(q[3]))))


def test_relative_translation():
    gts = {"a": [car(x=0.0, y=0.0, z=20.0)]}
    # 0.9 m at 20 m is 0.045 relative: passes rel thresholds 0.10 .. 0.05 (c0..c5), fails 0.04 .. 0.01
    r = a3dp_eval({"a": [car(x=0.0, y=0.0, z=20.9)]}, gts, mode="rel")
    assert r.ap == pytest.approx((100.0,) * 6 + (0.0,) * 4)
    assert translation_distance([[0, 0, 21.0]], [[0, 0, 20.0]], relative=True)[0, 0] == pytest.approx(0.05)
    # the same 0.9 m error in Abs passes 2.8 .. 1.0 m (c0..c6)
    r_abs = a3dp_eval({"a": [car(x=0.0, y=0.0, z=20.9)]}, gts, mode="abs")
    assert r_abs.ap == pytest.approx((100.0,) * 7 + (0.0,) * 3)


def test_duplicate_detection_is_a_false_positive():
    # 2 cars; detections: A (0.9, on car 1), duplicate of A (0.8), B (0.7, on car 2): TP FP TP
    # recall .5 .5 1, precision 1 .5 .667 -> monotone 1 .667 .667;
    # 101 points: r <= 0.5 (51 points) -> 1, r > 0.5 (50 points) -> 2/3 => AP = (51 + 100/3) / 101
    gts = {"a": [car(x=-3), car(x=3, car_id=2)]}
    preds = {"a": [car(x=-3, score=0.9), car(x=-3, score=0.8), car(x=3, car_id=2, score=0.7)]}
    r = a3dp_eval(preds, gts)
    expected = (51 + 50 * 2 / 3) / 101 * 100
    assert r.ap == pytest.approx((expected,) * 10)


def test_score_order_matters():
    # one car, a far false positive ranked above the true positive: precision 0 .5 -> monotone .5 .5,
    # every recall point reads 0.5 => AP 50; ranked below it: AP 100
    gts = {"a": [car(x=0.0)]}
    fp_first = {"a": [car(x=30.0, score=0.9), car(x=0.0, score=0.8)]}
    fp_last = {"a": [car(x=30.0, score=0.7), car(x=0.0, score=0.8)]}
    assert a3dp_eval(fp_first, gts).mean == pytest.approx(50.0)
    assert a3dp_eval(fp_last, gts).mean == pytest.approx(100.0)


def test_pooling_across_images_by_score():
    # image a: a TP at 0.6; image b: an FP at 0.9 and a TP at 0.5 -> pooled order FP, TP, TP
    gts = {"a": [car()], "b": [car(x=5.0)]}
    preds = {"a": [car(score=0.6)], "b": [car(x=-20.0, score=0.9), car(x=5.0, score=0.5)]}
    # recall 0 .5 1, precision 0 .5 .667 -> monotone .667 .667 .667 => every point 2/3
    assert a3dp_eval(preds, gts).mean == pytest.approx(200.0 / 3.0)


def test_101_point_interpolation_by_hand():
    # 3 gt; ranking TP FP TP: rc 1/3 1/3 2/3, pr 1 .5 2/3 -> monotone 1 2/3 2/3
    # r = 0 .. 0.33 (34 points) -> 1; 0.34 .. 0.66 (33 points) -> 2/3; 0.67 .. 1 (34 points) -> 0
    ap, rec = interpolated_ap(np.array([1, 0, 1], bool), np.array([0, 1, 0], bool), num_gt=3)
    assert ap == pytest.approx((34 + 33 * 2 / 3) / 101)
    assert rec == pytest.approx(2 / 3)
    assert np.isnan(interpolated_ap(np.zeros(0, bool), np.zeros(0, bool), 0)[0])


def test_missed_cars_and_no_detections():
    gts = {"a": [car(), car(x=5.0)]}
    r = a3dp_eval({"a": [car(score=0.9)]}, gts)  # recall 0.5: points 0 .. 0.5 (51 of 101)
    assert r.mean == pytest.approx(51 / 101 * 100)
    assert a3dp_eval({}, gts).mean == 0.0
    assert np.isnan(a3dp_eval({"a": [car()]}, {}).mean)


def test_shape_similarity_by_car_id_and_matrix():
    gts = {"a": [car(car_id=1)]}
    preds = {"a": [car(car_id=2)]}
    assert a3dp_eval(preds, gts).mean == 0.0  # different ids, no matrix: similarity 0
    sim = np.eye(3)
    sim[2, 1] = 0.72  # passes shape thresholds 0.5 .. 0.70 (c0..c4)
    r = a3dp_eval(preds, gts, shape=ShapeConfig(sim_matrix=sim))
    assert r.ap == pytest.approx((100.0,) * 5 + (0.0,) * 5)


def test_mesh_prediction_against_car_model():
    import trimesh

    box = trimesh.creation.box(extents=(4.4, 1.8, 1.5))
    shape = ShapeConfig(car_meshes={7: (box.vertices, box.faces)}, image_size=64)
    gts = {"a": [car(car_id=7)]}
    preds = {"a": [CarInstance(pose=gts["a"][0].pose, vertices=box.vertices, faces=box.faces)]}
    assert a3dp_eval(preds, gts, shape=shape).mean == pytest.approx(100.0)
    with pytest.raises(ValueError, match="no mesh"):
        a3dp_eval(preds, {"a": [car(car_id=8)]}, shape=shape)


def test_greedy_matching_prefers_dominating_candidate_and_ignores_taken_cars():
    # one detection between two cars: the closer one (at least as good on all measures) is taken;
    # the second detection can then only match the remaining car
    gts = {"a": [car(x=0.0), car(x=1.0)]}
    preds = {"a": [car(x=0.9, score=0.9), car(x=0.1, score=0.8)]}
    r = a3dp_eval(preds, gts)
    assert r.matches_c0 == (("a", 0, 1), ("a", 1, 0))
    assert r.mean == pytest.approx(100.0)


def test_legacy_carry_over_reproduces_july_2018_release():
    # July-2018 dataset-api release (fixed since): after det 1 matched with error 0.05 m, det 2
    # (error 0.5 m) had to beat 0.05 m -> FP. The default is what the current reference does.
    gts = {"a": [car(x=0.0), car(x=10.0)]}
    preds = {"a": [car(x=0.05, score=0.9), car(x=10.5, score=0.8)]}
    assert a3dp_eval(preds, gts).c_l == pytest.approx(100.0)
    legacy = a3dp_eval(preds, gts, legacy_carry_over=True)
    assert legacy.c_l == pytest.approx(51 / 101 * 100)


def test_top_100_detections_per_image():
    gts = {"a": [car(x=0.0)]}
    preds = {"a": [car(x=50.0 + i, score=0.9) for i in range(100)] + [car(x=0.0, score=0.1)]}
    assert a3dp_eval(preds, gts).mean == 0.0  # the TP is the 101st by score: cut
    assert a3dp_eval(preds, gts, max_dets=101).mean > 0.0


@pytest.mark.parametrize("seed", [3, 11, 2024])
def test_pooling_and_101_points_agree_with_pycocotools(seed):
    """Same ranking problem scored by A3DP and by COCOeval (bbox AP50): the accumulation must agree.

    Each ground-truth car gets a disjoint 2D box; a detection is either an exact copy of a car (pose and
    box: a hit at every level / IoU 1) or far away (a miss everywhere), duplicates included, with
    random scores across 12 images. With no ambiguity in matching, both reduce to the same TP/FP list.
    """
    import contextlib
    import io

    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    rng = np.random.default_rng(seed)
    gts, preds = {}, {}
    images, anns, dets = [], [], []
    for i in range(12):
        name = f"im{i}"
        n_gt = int(rng.integers(0, 5))
        gts[name], preds[name] = [], []
        images.append({"id": i + 1, "height": 100, "width": 1000})
        for k in range(n_gt):
            gts[name].append(car(x=10.0 * k, car_id=1))
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": 1, "bbox": [100 * k, 10, 50, 50],
                         "area": 2500.0, "iscrowd": 0})
        for _ in range(int(rng.integers(0, 6))):
            s = float(rng.random())
            if n_gt and rng.random() < 0.7:
                k = int(rng.integers(0, n_gt))  # a hit (or a duplicate of one)
                preds[name].append(car(x=10.0 * k, car_id=1, score=s))
                dets.append({"image_id": i + 1, "category_id": 1, "bbox": [100 * k, 10, 50, 50], "score": s})
            else:
                preds[name].append(car(x=500.0, car_id=1, score=s))
                dets.append({"image_id": i + 1, "category_id": 1, "bbox": [900, 60, 20, 20], "score": s})
    with contextlib.redirect_stdout(io.StringIO()):
        cg = COCO()
        cg.dataset = {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "car"}]}
        cg.createIndex()
        ev = COCOeval(cg, cg.loadRes(dets), iouType="bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    r = a3dp_eval(preds, gts)
    assert r.ap[0] == pytest.approx(ev.stats[1] * 100.0, abs=1e-9)
    assert r.mean == pytest.approx(ev.stats[1] * 100.0, abs=1e-9)
    assert 5.0 < r.mean < 95.0  # a non-trivial ranking
