"""Pose and shape fitting on rendered synthetic vehicles with exact dense inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from benchmarks.network.oracle import dense_from_labels
from core.camera import project
from core.geometry import kitti_box_to_T_cam_from_vehicle, transform_points
from core.road import ground_plane
from core.types import VEHICLE_TYPES, CameraIntrinsics, Detection
from perceive.fitting.config import PRESETS, FitConfig
from perceive.fitting.correspondences import from_dense
from perceive.fitting.fit import Fitter, occlusion_masks
from perceive.fitting.optimize import Energy, FitProblem
from perceive.fitting.soft_raster import pixel_face_pairs, soft_part_image
from perceive.render.scene import RenderVehicle, SceneGeometry
from perceive.vehicle_model import load_default_model

CAM = CameraIntrinsics(fx=721.5, fy=721.5, cx=609.6, cy=172.9, width=1242, height=375)


@pytest.fixture(scope="module")
def model():
    return load_default_model()


@pytest.fixture(scope="module")
def fitter(model):
    return Fitter(model)


def render_case(model, vtype, xyz, ry, seed):
    """One vehicle of a sampled shape rendered with exact labels; returns (coeffs, T, dense)."""
    s = model.sample_coeffs(vtype, np.random.default_rng(seed))
    T = kitti_box_to_T_cam_from_vehicle(np.asarray(xyz, float), ry)
    geo = SceneGeometry(CAM, [RenderVehicle(model.mesh(s), T)])
    lab = geo.labels(geo.hits(geo.rasterize()))
    ys, xs = np.nonzero(lab.instance == 1)
    det = Detection(np.array([xs.min(), ys.min(), xs.max(), ys.max()], float), 0.9, "car", "gt")
    return s, T, dense_from_labels(lab.instance.astype(np.int32), lab.part, lab.uv, 1, det, vtype)


def pose_errors(T_est, T_true):
    R = T_est[:3, :3].T @ T_true[:3, :3]
    rot = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    return rot, np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]) / np.linalg.norm(T_true[:3, 3])


CASES = [("notchback", (-3.0, 1.65, 12.0), 0.4), ("suv", (4.0, 1.65, 20.0), -1.2), ("hatchback", (1.0, 1.65, 9.0), 2.5),
         ("van", (-5.0, 1.65, 28.0), -2.8), ("pickup", (2.5, 1.65, 15.0), 1.57), ("coupe", (-1.5, 1.65, 7.5), -0.3)]


def test_correspondences_land_on_the_rendered_surface(model, fitter):
    s, T, dense = render_case(model, "suv", (2.0, 1.65, 11.0), 0.7, 3)
    corr = from_dense(dense, fitter.lookup, 400)
    A0, Ad = fitter._points(corr.faces, corr.bary)
    uv, _ = project(CAM, transform_points(T, A0 + Ad @ s))
    err = np.linalg.norm(uv - corr.pixels, axis=1)
    # Label samples are taken at the nearest pixel of each cell centre (up to ~0.7 px away); cells
    # across a chart seam fall back to the nearest face of their part, a few pixels off at most.
    assert len(corr) > 100 and np.median(err) < 0.6 and np.percentile(err, 95) < 1.2 and err.max() < 4


@pytest.mark.parametrize("case", range(len(CASES)))
def test_fit_recovers_known_pose_with_exact_dense_inputs(model, fitter, case):
    vtype, xyz, ry = CASES[case]
    s, T, dense = render_case(model, vtype, xyz, ry, seed=case)
    fit = fitter.fit(dense, CAM, ground=ground_plane(1.65), cfg=PRESETS["lm"])
    rot, rel_t = pose_errors(fit.T_cam_from_vehicle, T)
    assert rot < 3.0 and rel_t < 0.02, (rot, rel_t)
    true_dims = model.dimensions(model.vertices(s))
    assert np.all(np.abs(fit.dimensions_lwh - true_dims) / true_dims < 0.06)
    assert fit.vehicle_type == vtype and 0 < fit.confidence <= 1
    # The initialisation alone (A: PnP on the mean model) is clearly worse on the same input.
    init = fitter.fit(dense, CAM, cfg=PRESETS["A"])
    assert pose_errors(init.T_cam_from_vehicle, T)[1] >= rel_t * 0.9


def test_joint_silhouette_step_keeps_a_good_fit(model, fitter):
    s, T, dense = render_case(model, "notchback", (-2.0, 1.65, 10.0), 0.9, 11)
    fit = fitter.fit(dense, CAM, ground=ground_plane(1.65), cfg=PRESETS["joint"])
    rot, rel_t = pose_errors(fit.T_cam_from_vehicle, T)
    assert rot < 3.0 and rel_t < 0.02 and fit.residuals.silhouette is not None
    assert {"Ec", "Es", "Er", "E", "E_lm", "converged"} <= set(fit.residuals.as_dict())
    assert fit.residuals.ec == fit.residuals.silhouette.ec


def test_soft_silhouette_matches_labels_and_has_gradients(model, fitter):
    s, T, dense = render_case(model, "suv", (0.5, 1.65, 8.0), 2.0, 5)
    corr = from_dense(dense, fitter.lookup, 300)
    A0, Ad = fitter._points(corr.faces, corr.bary)
    prob = FitProblem(K=CAM.K, pixels=corr.pixels, A0=A0, Ad=Ad, region=dense.box_xyxy.astype(float),
                      target_parts=dense.part, valid=np.ones(dense.part.shape, bool), box_diag=100.0,
                      type_mean=np.zeros(len(s)), type_std=np.ones(len(s)))
    energy = Energy(prob, fitter.space, FitConfig())
    R = torch.from_numpy(T[:3, :3])
    t = torch.tensor(T[:3, 3], requires_grad=True)
    st = torch.from_numpy(s.astype(np.float64))
    energy.choose_front_faces(R, t.detach(), st)
    at_truth = energy.terms(R, t, st)["Es"]
    at_truth.backward()
    assert t.grad is not None and torch.isfinite(t.grad).all()
    shifted = energy.terms(R, (t + torch.tensor([0.3, 0, 0], dtype=torch.float64)).detach(), st)["Es"]
    assert float(shifted) > 2 * float(at_truth.detach())


def test_pixel_face_pairs_cover_the_triangle():
    tri = np.array([[[2.0, 2.0], [8.0, 2.0], [2.0, 8.0]]])
    pix, face = pixel_face_pairs(tri, 10, 10, 0.0)
    got = set(zip((pix // 10).tolist(), (pix % 10).tolist()))
    # Every cell whose centre (c + 0.5, r + 0.5) lies in the triangle's box is enumerated.
    need = {(r, c) for r in range(10) for c in range(10) if 2 <= r + 0.5 <= 8 and 2 <= c + 0.5 <= 8}
    assert set(face) == {0} and need <= got and len(got) <= (len(need) ** 0.5 + 2) ** 2
    img = soft_part_image(torch.from_numpy(tri), torch.tensor([1.0]), torch.tensor([3]), 19, 10, 10, 0.1, 0.02)
    inside = img[3 * 10 + 3]
    outside = img[9 * 10 + 9]
    assert inside.argmax() == 3 and outside.argmax() == 0


def test_occluded_cells_are_ignored():
    def dense(box, fill):
        m = np.zeros((4, 4), bool)
        m[fill] = True
        return type("D", (), {"mask": m, "box_xyxy": np.array(box, np.float32),
                              "cell_centres": lambda self=None, b=box: _centres(b)})()

    def _centres(b):
        us = b[0] + (b[2] - b[0]) * (np.arange(4) + 0.5) / 4
        vs = b[1] + (b[3] - b[1]) * (np.arange(4) + 0.5) / 4
        return np.stack(np.meshgrid(us, vs), -1)

    a = dense([0, 0, 4, 4], (slice(0, 4), slice(0, 2)))
    b = dense([2, 0, 6, 4], (slice(0, 4), slice(0, 4)))
    ign = occlusion_masks([a, b])
    # a's right half (x in 2..4) is claimed by b and not by a.
    assert ign[0][:, 2:].all() and not ign[0][:, :2].any()
    assert not ign[1].any() or not ign[1][:, :0].any()


def test_all_types_fit_without_ground_prior(model, fitter):
    errs = []
    for k, vt in enumerate(VEHICLE_TYPES):
        s, T, dense = render_case(model, vt, (k - 3.0, 1.65, 10.0 + 2 * k), 0.5 * k - 1.5, 40 + k)
        fit = fitter.fit(dense, CAM, cfg=PRESETS["lm"])
        errs.append(pose_errors(fit.T_cam_from_vehicle, T))
    rot = np.array([e[0] for e in errs])
    rel = np.array([e[1] for e in errs])
    # Without the ground plane the scale/depth ambiguity remains; rotation is still accurate.
    assert np.median(rot) < 2.0 and np.median(rel) < 0.04


@pytest.mark.slow
def test_recovery_rate_over_many_shapes(model, fitter):
    """Over 4 sampled shapes per case (24 fits), nearly all poses are recovered within 3 degrees and
    2% of the distance; the rest stay close (a few per cent of vans/pickups, whose long flat sides
    leave yaw and length weakly constrained)."""
    rot, rel = [], []
    for k, (vtype, xyz, ry) in enumerate(CASES):
        for seed in range(100, 104):
            s, T, dense = render_case(model, vtype, xyz, ry, seed)
            fit = fitter.fit(dense, CAM, ground=ground_plane(1.65), cfg=PRESETS["lm"])
            r, t = pose_errors(fit.T_cam_from_vehicle, T)
            rot.append(r)
            rel.append(t)
    rot, rel = np.array(rot), np.array(rel)
    assert np.mean((rot < 3.0) & (rel < 0.02)) >= 0.9
    assert np.median(rot) < 1.0 and np.median(rel) < 0.01
    assert rot.max() < 10.0 and rel.max() < 0.05


def test_fit_keeps_a_few_correspondences_spread_over_the_parts(model, fitter):
    _, _, dense = render_case(model, "suv", (2.0, 1.65, 11.0), 0.7, 3)
    fit = fitter.fit(dense, CAM, ground=ground_plane(1.65), cfg=PRESETS["lm"])
    smp = fit.samples
    assert smp is not None and len(smp) == PRESETS["lm"].evidence_points
    # Each sample's point on the fitted mesh reprojects onto its pixel under the fitted pose.
    uv, _ = project(CAM, transform_points(fit.T_cam_from_vehicle, smp.points_vehicle))
    assert np.median(np.linalg.norm(uv - smp.pixels, axis=1)) < 1.5
    corr = from_dense(dense, fitter.lookup, PRESETS["lm"].max_correspondences)
    assert len(np.unique(model.template.mesh.face_part[smp.faces])) >= min(8, len(np.unique(corr.part)))
    assert fitter.fit(dense, CAM, ground=ground_plane(1.65), cfg=PRESETS["lm"]).samples.faces.tolist() == smp.faces.tolist()


def test_spread_over_parts_takes_the_same_number_from_every_part():
    from perceive.fitting.correspondences import spread_over_parts

    part = np.r_[np.zeros(300, int), np.ones(5, int), np.full(40, 2)]
    idx = spread_over_parts(part, 40)
    assert len(idx) == 40 and len(np.unique(idx)) == 40 and np.all(np.diff(idx) > 0)
    counts = np.bincount(part[idx], minlength=3)
    assert counts[1] == 5 and abs(int(counts[0]) - int(counts[2])) <= 1
    assert len(spread_over_parts(part[:10], 40)) == 10
    assert len(spread_over_parts(np.zeros(0, int), 40)) == 0
