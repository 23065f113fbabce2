"""Sanity filter: implausible fits (too far, above the horizon, absurd size, not converged) are never
written; plausible ones are kept."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from core.geometry import kitti_box_to_T_cam_from_vehicle
from core.road import ground_plane
from core.types import VEHICLE_TYPES, CameraIntrinsics, Detection, FitDiagnostics, LmTerms, VehicleFit
from perceive.fitting.sanity import SanityConfig, below_horizon, horizon_row, implausibility
from perceive.fitting.size_priors import KITTI_CAR_LWH_MEAN, size_prior, size_prior_from_probs
from perceive.vehicle_model import load_default_model

CAM = CameraIntrinsics(fx=721.5, fy=721.5, cx=609.6, cy=172.9, width=1242, height=375)
PLANE = ground_plane(1.65)


@pytest.fixture(scope="module")
def model():
    return load_default_model()


def solved(ec: float, converged: bool) -> FitDiagnostics:
    return FitDiagnostics(pnp_median_px=1.0, inlier_ratio=0.9, lm=LmTerms(ec=ec, cost=ec, converged=converged))


def make_fit(model, xyz, box, dims_scale=1.0, residuals=None):
    s = np.zeros(model.num_components, np.float32)
    mesh = model.mesh(s)
    T = kitti_box_to_T_cam_from_vehicle(np.asarray(xyz, float), 0.3)
    return VehicleFit(T_cam_from_vehicle=T, shape_coeffs=s,
                      dimensions_lwh=np.asarray(KITTI_CAR_LWH_MEAN, np.float32) * dims_scale,
                      vehicle_type="notchback", mesh=mesh, confidence=0.5,
                      residuals=residuals or solved(0.5, True),
                      detection=Detection(np.asarray(box, np.float32), 0.6, "car", "ssd-mobilenet"))


def test_horizon_of_a_level_camera_is_the_principal_row():
    assert horizon_row(CAM, PLANE, 100.0) == pytest.approx(CAM.cy)
    assert below_horizon(CAM, PLANE, 600.0, CAM.cy + 5.0, margin_px=1.0)
    assert not below_horizon(CAM, PLANE, 600.0, CAM.cy - 5.0)
    # A camera pitched down sees the horizon higher in the image.
    assert horizon_row(CAM, ground_plane(1.65, np.radians(3.0)), 600.0) < CAM.cy - 30


def test_each_kind_of_implausible_fit_is_named(model):
    good = make_fit(model, (2.0, 1.65, 20.0), (640, 160, 720, 215))
    assert implausibility(good, CAM, PLANE) is None
    far = make_fit(model, (383501.0, 1.65, 2072745.0), (640, 160, 720, 215))
    assert implausibility(far, CAM, PLANE).startswith("range")
    behind = make_fit(model, (0.0, 1.65, -5.0), (640, 160, 720, 215))
    assert implausibility(behind, CAM, PLANE).startswith("range")
    sky = make_fit(model, (2.0, 1.65, 20.0), (640, 100, 646, 150))  # box bottom 23 px above the horizon
    assert implausibility(sky, CAM, PLANE).startswith("horizon")
    # Without a ground plane there is no horizon to test against.
    assert implausibility(sky, CAM, None) is None
    floating = make_fit(model, (2.0, -2.0, 20.0), (640, 160, 720, 215))
    assert implausibility(floating, CAM, PLANE).startswith("off-ground")
    squashed = make_fit(model, (2.0, 1.65, 20.0), (640, 160, 720, 215), dims_scale=0.5)
    assert implausibility(squashed, CAM, PLANE).startswith("dimensions")
    huge = make_fit(model, (2.0, 1.65, 20.0), (640, 160, 720, 215), dims_scale=2.0)
    assert implausibility(huge, CAM, PLANE).startswith("dimensions")
    stuck = make_fit(model, (2.0, 1.65, 20.0), (640, 160, 720, 215), residuals=solved(0.5, False))
    assert implausibility(stuck, CAM, PLANE).startswith("not-converged")
    misfit = make_fit(model, (2.0, 1.65, 20.0), (640, 160, 720, 215), residuals=solved(40.0, True))
    assert implausibility(misfit, CAM, PLANE).startswith("not-converged")
    assert implausibility(make_fit(model, (2.0, 1.65, 140.0), (640, 174, 644, 177)), CAM, PLANE) is None
    assert implausibility(make_fit(model, (2.0, 1.65, 140.0), (640, 174, 644, 177)), CAM, PLANE,
                          SanityConfig(max_range_m=100.0)).startswith("range")


def test_size_priors_are_real_vehicle_sizes_and_widen_with_type_doubt(model):
    car = size_prior("hatchback", "kitti")
    assert np.allclose(car.mean_lwh, [3.884, 1.6286, 1.5261])
    lo, hi = car.range_lwh()
    assert lo[2] < 1.2 and hi[2] > 1.9 and hi[0] < 6.0
    van = size_prior("van", "kitti")
    assert van.mean_lwh[2] > car.mean_lwh[2] + 0.5
    sure = size_prior_from_probs(np.eye(len(VEHICLE_TYPES))[VEHICLE_TYPES.index("van")], "kitti")
    assert np.allclose(sure.mean_lwh, van.mean_lwh) and np.allclose(sure.std_lwh, van.std_lwh)
    unsure = size_prior_from_probs(np.full(len(VEHICLE_TYPES), 1.0 / len(VEHICLE_TYPES)), "model", model)
    single = size_prior("suv", "model", model)
    assert np.all(unsure.std_lwh > single.std_lwh)
    with pytest.raises(ValueError):
        size_prior("tank", "kitti")
    with pytest.raises(ValueError):
        size_prior("suv", "model")  # needs the model


def _rendered_dense(model, xyz, ry, vtype="notchback"):
    """Exact dense inputs of one rendered vehicle (the oracle of the dense head)."""
    from benchmarks.network.oracle import dense_from_labels
    from perceive.render.scene import RenderVehicle, SceneGeometry

    s = np.asarray(model.basis.type_mean_coeffs[model.type_index(vtype)], np.float32)
    T = kitti_box_to_T_cam_from_vehicle(np.asarray(xyz, float), ry)
    geo = SceneGeometry(CAM, [RenderVehicle(model.mesh(s), T)])
    lab = geo.labels(geo.hits(geo.rasterize()))
    ys, xs = np.nonzero(lab.instance == 1)
    det = Detection(np.array([xs.min(), ys.min(), xs.max(), ys.max()], float), 0.9, "car", "ssd-mobilenet")
    return dense_from_labels(lab.instance.astype(np.int32), lab.part, lab.uv, 1, det, vtype)


@pytest.mark.slow
def test_perception_never_returns_a_vehicle_above_the_horizon(model):
    """A degenerate detection (a tiny box above the horizon, here a car rendered in the sky) is
    dropped by the pipeline, so `permo perceive` and captures never write it; a car on the road in
    the same frame is kept with a sane pose."""
    from core.types import Frame
    from perceive.fitting.config import fit_config
    from perceive.pipeline import PerceiveConfig, Perceiver

    class NoDetector:
        def detect(self, image, frame_id=None):
            return []

    sky = _rendered_dense(model, (1.0, -6.0, 90.0), 0.4)
    assert sky.detection.box_xyxy[3] < CAM.cy and sky.detection.box_xyxy[3] - sky.detection.box_xyxy[1] < 20
    road = _rendered_dense(model, (-2.0, 1.65, 14.0), 1.2)
    # The rendered car is a library shape: its size prior is the library's (KITTI's cars are a metre shorter).
    cfg = PerceiveConfig(texture=False, initial_position="geometric", fit=fit_config("lm", "model"))
    perceiver = Perceiver(cfg, detector=NoDetector())
    frame = Frame(index=0, time_s=0.0, image=np.zeros((CAM.height, CAM.width, 3), np.uint8), camera=CAM)
    res = perceiver.fit_dense(frame, [sky, road], texture=False)
    kept = res.perception.vehicles
    assert len(kept) == 1 and len(res.dense) == 1
    T = kept[0].fit.T_cam_from_vehicle
    assert np.linalg.norm(T[:3, 3] - np.array([-2.0, 1.65, 14.0])) < 1.0
    # With the filter off the sky car comes through: the filter, not the fit, removed it.
    loose = Perceiver(dataclasses.replace(cfg, sanity=False), detector=NoDetector())
    assert len(loose.fit_dense(frame, [sky, road], texture=False).perception.vehicles) == 2
