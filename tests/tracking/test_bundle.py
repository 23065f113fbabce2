"""Sliding-window bundle adjustment on a tiny generated sequence: known camera path, static corner
landmarks, road points, parked cars."""

from __future__ import annotations

import numpy as np
import pytest

from core.road import camera_pose
from core.types import CameraIntrinsics
from tracking.bundle import (
    BundleConfig,
    BundleProblem,
    T_from_params,
    _jacobian,
    _Layout,
    _residuals,
    adjust_bundle,
    params_from_T,
    rotations,
)

CAM = CameraIntrinsics(fx=500.0, fy=500.0, cx=320.0, cy=120.0, width=640, height=240)
HEIGHT = 1.65


def true_path(n: int = 10) -> np.ndarray:
    """(n, 6) pose parameters: 1 m per frame along a gentle curve, the body pitching when braking."""
    k = np.arange(n, dtype=np.float64)
    yaw = 0.01 * k
    x, y = np.cumsum(np.cos(yaw)) - 1.0, np.cumsum(np.sin(yaw)) - 0.0
    pitch = np.radians(np.where(k >= n // 2, 0.8, 0.0))
    return np.stack([x, y, np.full(n, HEIGHT), yaw, pitch, np.zeros(n)], axis=1)


def scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(points (L, 3), road (L,)): road corners on z = 0 ahead, building corners beside the road."""
    road = np.stack([rng.uniform(4, 30, 80), rng.uniform(-5, 5, 80), np.zeros(80)], axis=1)
    side = np.where(rng.random(80) < 0.5, -1.0, 1.0)
    wall = np.stack([rng.uniform(4, 40, 80), side * rng.uniform(8, 12, 80), rng.uniform(0.2, 6, 80)], axis=1)
    return np.concatenate([road, wall]), np.r_[np.ones(80, bool), np.zeros(80, bool)]


def observe(poses: np.ndarray, X: np.ndarray, rng: np.random.Generator, noise_px: float = 0.5):
    """(frame, point, uv) of every landmark in front of each camera and inside the image."""
    f_all, p_all, uv_all = [], [], []
    for f, R in enumerate(rotations(poses)):
        Xc = (X - poses[f, :3]) @ R
        uv = CAM.fx * Xc[:, :2] / np.maximum(Xc[:, 2:], 1e-6) + [CAM.cx, CAM.cy]
        ok = (Xc[:, 2] > 1.0) & (uv[:, 0] >= 0) & (uv[:, 0] < CAM.width) & (uv[:, 1] >= 0) & (uv[:, 1] < CAM.height)
        f_all.append(np.full(ok.sum(), f))
        p_all.append(np.flatnonzero(ok))
        uv_all.append(uv[ok] + rng.normal(0, noise_px, (ok.sum(), 2)))
    return np.concatenate(f_all), np.concatenate(p_all), np.concatenate(uv_all)


def parked_cars(poses: np.ndarray, rng: np.random.Generator, size_error: float = 0.03):
    """Four parked cars and their per-frame 'fitted' centres in each camera: each car's fitted
    distance off by its own size-prior error (about ``size_error``) plus per-frame noise."""
    V = np.array([[12.0, 3.5, 0.75], [18.0, -3.5, 0.75], [25.0, 3.5, 0.75], [9.0, -3.5, 0.75]])
    bias = 1.0 + rng.normal(0, size_error, len(V))
    fr, vi, cam_xyz = [], [], []
    for f, R in enumerate(rotations(poses)):
        Xc = (V - poses[f, :3]) @ R
        for v in np.flatnonzero(Xc[:, 2] > 2.0):
            fr.append(f)
            vi.append(v)
            cam_xyz.append(Xc[v] * bias[v] * (1.0 + rng.normal(0, 0.03)))
    return V, np.array(fr), np.array(vi), np.array(cam_xyz)


def odometry_start(truth: np.ndarray, rng: np.random.Generator, scale: float, step_scale: float = 1.0) -> np.ndarray:
    """A drifting frame-to-frame estimate in the scale ``scale`` of the world: steps off by a further
    ``step_scale`` plus noise, pitch unknown."""
    P = truth.copy()
    steps = np.diff(truth[:, :2], axis=0) * scale * step_scale * (1.0 + rng.normal(0, 0.05, (len(truth) - 1, 1)))
    P[1:, :2] = truth[0, :2] + np.cumsum(steps, axis=0)
    P[:, 2] = HEIGHT * scale
    P[:, 3] += rng.normal(0, 0.003, len(P))
    P[:, 4] = 0.0
    return P


def problem(rng, truth, X, road, start, height_m, with_cars: bool, height_free: bool = False):
    f, p, uv = observe(truth, X, rng)
    free = np.ones(truth.shape, bool)
    free[0, [0, 1, 3]] = False  # frame 0 fixes the world's origin and heading
    kw = {}
    if with_cars:
        V, vf, vi, vc = parked_cars(truth, rng)
        kw = {"vehicles": V * [height_m / HEIGHT, height_m / HEIGHT, 1.0] + rng.normal(0, 0.3, V.shape),
              "vobs_frame": vf, "vobs_vehicle": vi, "vobs_cam": vc}
    X0 = X * (height_m / HEIGHT) + rng.normal(0, 0.2, X.shape)
    X0[road, 2] = 0.0
    return BundleProblem(poses=start, free=free, points=X0, road=road, obs_frame=f, obs_point=p, obs_uv=uv,
                         height_m=height_m, height_free=height_free, **kw), (f, p, uv)


def path_error(sol_poses: np.ndarray, truth: np.ndarray) -> float:
    """Largest camera position error over the path, as a fraction of the distance travelled."""
    travelled = np.sum(np.linalg.norm(np.diff(truth[:, :3], axis=0), axis=1))
    return float(np.max(np.linalg.norm(sol_poses[:, :3] - truth[:, :3], axis=1)) / travelled)


def test_pose_parameters_round_trip():
    p = np.array([3.0, -1.0, 1.6, 0.3, np.radians(2.0), np.radians(-1.0)])
    np.testing.assert_allclose(params_from_T(T_from_params(p)), p, atol=1e-12)
    np.testing.assert_allclose(T_from_params(np.array([0, 0, 1.65, 0, 0.02, 0.01])), camera_pose(1.65, 0.02, 0.01),
                               atol=1e-12)


@pytest.mark.parametrize("with_cars", [False, True])
def test_analytic_jacobian_matches_finite_differences(with_cars):
    rng = np.random.default_rng(4)
    truth = true_path(6)
    X, road = scene(rng)
    start = odometry_start(truth, rng, scale=1.1)
    pb, _ = problem(rng, truth, X, road, start, 1.8, with_cars=with_cars, height_free=with_cars)
    cfg, lay = BundleConfig(), _Layout(pb)
    x = lay.pack(pb) + rng.normal(0, 1e-3, lay.n)
    J = _jacobian(x, pb, lay, CAM, cfg).toarray()
    fd = np.zeros_like(J)
    for j in range(lay.n):
        e = np.zeros(lay.n)
        e[j] = 1e-6
        fd[:, j] = (_residuals(x + e, pb, lay, CAM, cfg) - _residuals(x - e, pb, lay, CAM, cfg)) / 2e-6
    assert J.shape == fd.shape and np.abs(fd).max() > 1.0
    np.testing.assert_allclose(J, fd, atol=1e-4 * np.abs(fd).max())


def test_known_height_recovers_path_and_braking_pitch():
    rng = np.random.default_rng(0)
    truth = true_path()
    X, road = scene(rng)
    start = odometry_start(truth, rng, scale=1.0, step_scale=0.9)
    pb, _ = problem(rng, truth, X, road, start, HEIGHT, with_cars=False)
    assert path_error(start, truth) > 0.03  # the drifting start is off
    sol = adjust_bundle(pb, CAM, BundleConfig())
    assert path_error(sol.poses, truth) < 0.03
    # The road plane per frame: the pitch step of braking shows up (0.8 degrees).
    np.testing.assert_allclose(np.degrees(sol.poses[:, 4]), np.degrees(truth[:, 4]), atol=0.15)


@pytest.mark.parametrize("start_height", [1.45, 1.85])
def test_height_self_calibrated_from_parked_cars(start_height):
    rng = np.random.default_rng(1)
    truth = true_path()
    X, road = scene(rng)
    scale = start_height / HEIGHT
    start = odometry_start(truth, rng, scale=scale)
    pb, _ = problem(rng, truth, X, road, start, start_height, with_cars=True, height_free=True)
    sol = adjust_bundle(pb, CAM, BundleConfig())
    assert abs(sol.height_m - HEIGHT) < 0.03 * HEIGHT
    assert path_error(sol.poses, truth) < 0.03


def test_outliers_are_absorbed():
    rng = np.random.default_rng(2)
    truth = true_path()
    X, road = scene(rng)
    start = odometry_start(truth, rng, scale=1.0, step_scale=0.9)
    pb, (f, p, uv) = problem(rng, truth, X, road, start, HEIGHT, with_cars=False)
    bad_obs = rng.choice(len(uv), len(uv) // 20, replace=False)
    uv = uv.copy()
    uv[bad_obs] += rng.normal(0, 40.0, (len(bad_obs), 2))  # mismatched corners
    Xk = pb.points.copy()
    kerb = np.flatnonzero(road)[:5]
    X2 = X.copy()
    X2[kerb, 2] = 0.3  # 'road' corners that are really on a kerb or a car
    f2, p2, uv2 = observe(truth, X2, np.random.default_rng(3))
    keep = ~np.isin(p, kerb)
    obs = (np.r_[f[keep], f2[np.isin(p2, kerb)]], np.r_[p[keep], p2[np.isin(p2, kerb)]],
           np.r_[uv[keep], uv2[np.isin(p2, kerb)]])
    pb = BundleProblem(poses=start, free=pb.free, points=Xk, road=road, obs_frame=obs[0], obs_point=obs[1],
                       obs_uv=obs[2], height_m=HEIGHT)
    sol = adjust_bundle(pb, CAM, BundleConfig())
    assert path_error(sol.poses, truth) < 0.03
    assert np.all(np.isfinite(sol.point_error_px[kerb]))


def test_trajectory_gives_the_road_plane_of_every_frame():
    from tracking.bundle import BundleEgoMotion

    b = BundleEgoMotion(CAM, camera_pose(HEIGHT, 0.01))
    b.poses = [p.copy() for p in true_path(4)]
    tr = b.trajectory()
    assert tr.T_world_from_cam.shape == (4, 4, 4) and tr.height_source == "given"
    assert tr.height_m == pytest.approx(HEIGHT, abs=1e-12)  # read from the start pose
    np.testing.assert_allclose(tr.road_offset_m, HEIGHT)
    np.testing.assert_allclose(tr.pitch_rad, true_path(4)[:, 4])
    # A road point below each camera satisfies n . X + d = 0 in that camera's frame.
    for T, n, d in zip(tr.T_world_from_cam, tr.road_normal_cam, tr.road_offset_m):
        X_cam = np.linalg.inv(T) @ np.array([T[0, 3] + 5.0, T[1, 3], 0.0, 1.0])
        assert n @ X_cam[:3] + d == pytest.approx(0.0, abs=1e-9)
