"""The robust-fit terms: tight boxes from masks, the least-squares Jacobians of the size and box
terms, and the yaw hypotheses that undo a flipped PnP pose."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.geometry import kitti_box_to_T_cam_from_vehicle
from core.road import ground_plane
from core.types import CameraIntrinsics, DenseCorrespondence, Detection
from perceive.fitting import lm
from perceive.fitting.boxes import tight_box
from perceive.fitting.config import PRESETS, FitConfig
from perceive.fitting.correspondences import from_dense
from perceive.fitting.fit import Fitter
from perceive.fitting.optimize import FitProblem, ShapeSpace
from perceive.fitting.size_priors import size_prior
from perceive.vehicle_model import load_default_model

CAM = CameraIntrinsics(fx=721.5, fy=721.5, cx=609.6, cy=172.9, width=1242, height=375)


@pytest.fixture(scope="module")
def model():
    return load_default_model()


def _mask_dense(det_box, region, mask):
    h, w = mask.shape
    return DenseCorrespondence(detection=Detection(np.asarray(det_box, np.float32), 0.8, "car", "ssd-mobilenet"),
                               box_xyxy=np.asarray(region, np.float32), mask=mask,
                               part=np.where(mask, 1, 0).astype(np.uint8),
                               uv=np.full((h, w, 2), np.nan, np.float32), type_probs=np.full(7, 1 / 7, np.float32))


def test_tight_box_follows_a_confident_mask_and_keeps_truncated_edges():
    mask = np.zeros((40, 40), bool)
    mask[10:30, 6:34] = True  # cells of 2.5 px over the region (100, 100)-(200, 200)
    d = _mask_dense((112, 122, 187, 177), (100, 100, 200, 200), mask)
    tb = tight_box(d, (1242, 375))
    assert np.allclose(tb.box_xyxy, [115.0, 125.0, 185.0, 175.0]) and tb.from_mask.all() and not tb.truncated.any()
    assert np.allclose(tb.edge_weights(), 1.0)
    # A mask edge far from the detector's (a third of the box) is not trusted there.
    d_far = _mask_dense((112, 122, 187, 200), (100, 100, 200, 200), mask)
    tb_far = tight_box(d_far, (1242, 375))
    assert tb_far.box_xyxy[3] == pytest.approx(200.0) and not tb_far.from_mask[3] and tb_far.from_mask[:3].all()
    # At the image border the detector's edge stays and carries no weight.
    d_cut = _mask_dense((0, 122, 75, 177), (-12, 100, 88, 200), mask)
    tb_cut = tight_box(d_cut, (1242, 375))
    assert tb_cut.box_xyxy[0] == 0.0 and tb_cut.truncated[0] and tb_cut.edge_weights()[0] == 0.0
    # Two blobs: not one confident vehicle mask, so the detector's box is reported.
    split = np.zeros((40, 40), bool)
    split[10:30, 4:14] = True
    split[10:30, 26:36] = True
    tb_split = tight_box(_mask_dense((112, 122, 187, 177), (100, 100, 200, 200), split), (1242, 375))
    assert np.allclose(tb_split.box_xyxy, [112, 122, 187, 177]) and not tb_split.from_mask.any()


def test_least_squares_gradient_with_size_and_box_terms_matches_finite_differences(model):
    space = ShapeSpace.from_model(model)
    rng = np.random.default_rng(0)
    n, r = 60, model.num_components
    K = np.array([[700.0, 0, 600], [0, 700, 180], [0, 0, 1]])
    prior = size_prior("notchback", "kitti")
    prob = FitProblem(K=K, pixels=rng.uniform(400, 800, (n, 2)), A0=rng.normal(size=(n, 3)),
                      Ad=rng.normal(size=(n, 3, r)) * 0.05, region=np.array([0, 0, 100, 100.0]),
                      target_parts=np.zeros((4, 4), np.uint8), valid=np.ones((4, 4), bool), box_diag=300.0,
                      type_mean=np.zeros(r), type_std=np.ones(r), ground=ground_plane(1.65),
                      size_mean=prior.mean_lwh, size_std=prior.std_lwh, box_xyxy=np.array([450, 150, 750, 260.0]),
                      box_weights=np.array([1.0, 1.0, 0.3, 0.0]))
    pr = lm._Problem(prob, space, FitConfig(lambda_box=0.3), True)
    R = Rotation.from_rotvec([0.1, 1.2, -0.05]).as_matrix()
    t, s = np.array([0.5, 1.5, 15.0]), rng.normal(size=r) * 0.5
    _, _, g = pr.evaluate(R, t, s, True)

    def cost(d):
        return pr.evaluate(Rotation.from_rotvec(d[:3]).as_matrix() @ R, t + d[3:6], s + d[6:], False)[0]

    num = np.array([(cost(e) - cost(-e)) / 2e-6 for e in np.eye(len(g)) * 1e-6])
    assert np.max(np.abs(g - num)) < 1e-6 * np.max(np.abs(num))
    assert pr.last_size > 0 and pr.last_box > 0

    # LM's pattern: the cost at a trial point, then the system there (from the kept residuals), then
    # another point and back: every answer, and the reported terms, are those of a fresh problem.
    t2 = t + np.array([0.3, -0.1, 2.0])
    for point in ((R, t, s), (R, t2, s), (R, t, s)):
        c_cached = pr.evaluate(*point, False)[0]
        _, H_c, g_c = pr.evaluate(*point, True)
        fresh = lm._Problem(prob, space, FitConfig(lambda_box=0.3), True)
        c, H, g_f = fresh.evaluate(*point, True)
        assert c_cached == c and np.array_equal(H, H_c) and np.array_equal(g_f, g_c)
        assert (pr.last_ec, pr.last_size, pr.last_box) == (fresh.last_ec, fresh.last_size, fresh.last_box)


def test_rotation_step_is_the_exponential_map():
    for w in ([0.1, -0.3, 0.2], [1e-10, 0.0, 2e-10], [2.0, 1.0, -3.0]):
        assert np.allclose(lm._exp_so3(np.asarray(w)), Rotation.from_rotvec(w).as_matrix(), atol=1e-12)


def _render(model, xyz, ry, vtype="suv", seed=5):
    from benchmarks.network.oracle import dense_from_labels
    from perceive.render.scene import RenderVehicle, SceneGeometry

    s = model.sample_coeffs(vtype, np.random.default_rng(seed))
    T = kitti_box_to_T_cam_from_vehicle(np.asarray(xyz, float), ry)
    geo = SceneGeometry(CAM, [RenderVehicle(model.mesh(s), T)])
    lab = geo.labels(geo.hits(geo.rasterize()))
    ys, xs = np.nonzero(lab.instance == 1)
    det = Detection(np.array([xs.min(), ys.min(), xs.max(), ys.max()], float), 0.9, "car", "gt")
    return T, dense_from_labels(lab.instance.astype(np.int32), lab.part, lab.uv, 1, det, vtype)


@pytest.mark.parametrize("turn", [np.pi, 0.5 * np.pi, -0.5 * np.pi])
def test_yaw_hypotheses_recover_a_turned_start(model, turn):
    """Started from the true pose turned by 180 or 90 degrees about the vehicle's up axis (what noisy
    part maps do to PnP), the hypotheses come back to the true heading."""
    T, dense = _render(model, (1.5, 1.65, 13.0), 0.8)
    fitter = Fitter(model, PRESETS["lm"])
    cfg = fitter.cfg
    corr = from_dense(dense, fitter.lookup, cfg.max_correspondences)
    A0, Ad = fitter._points(corr.faces, corr.bary)
    s0 = np.asarray(model.basis.type_mean_coeffs[model.type_index("suv")], np.float64)
    b = dense.detection.box_xyxy.astype(np.float64)
    diag = float(np.hypot(b[2] - b[0], b[3] - b[1]))
    ground = ground_plane(1.65)

    def problem_on(sel, light=False):
        return FitProblem(K=CAM.K, pixels=corr.pixels[sel], A0=A0[sel], Ad=Ad[sel], region=dense.box_xyxy.astype(float),
                          target_parts=dense.part, valid=np.ones(dense.mask.shape, bool), box_diag=diag,
                          type_mean=s0, type_std=np.ones_like(s0), ground=ground)

    c, s_ = np.cos(turn), np.sin(turn)
    R_start = T[:3, :3] @ np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1.0]])
    R, _t, _, keep, info = fitter._best_hypothesis(corr, A0, Ad, problem_on, cfg, R_start, T[:3, 3], s0, ground, diag, CAM)
    err = np.degrees(np.arccos(np.clip((np.trace(R.T @ T[:3, :3]) - 1) / 2, -1, 1)))
    assert err < 5.0 and keep.mean() > 0.8 and info.margin > 0.0
