"""The tracker's predicted poses as fitting priors (scenes.track_priors) and the prior's use in PnP."""

from __future__ import annotations

import numpy as np

from core.geometry import R_CAM_FROM_VEHICLE_RY0, make_T, rot_y, rot_z
from core.types import CameraIntrinsics
from scenes.track_priors import match_priors, predicted_camera_pose, projected_box

CAM = CameraIntrinsics(fx=700.0, fy=700.0, cx=620.0, cy=190.0, width=1240, height=375)


def _pose(x, z, yaw=0.0):
    # Camera <- vehicle for a vehicle on the ground 1.6 m below a level camera, turned by yaw.
    return make_T(rot_y(yaw) @ R_CAM_FROM_VEHICLE_RY0, [x, 1.6, z])


def test_projected_box_of_a_car_ahead():
    # Driving away from the camera at 20 m (heading camera +z): its rear face is 18 m away.
    b = projected_box(_pose(0.0, 20.0, -np.pi / 2), np.array([4.0, 1.8, 1.5]), CAM)
    assert abs((b[0] + b[2]) / 2 - CAM.cx) < 1.0
    assert abs(b[3] - (CAM.cy + 700 * 1.6 / 18.0)) < 1.0
    assert abs((b[2] - b[0]) - 700 * 1.8 / 18.0) < 1.0
    assert projected_box(_pose(0.0, -5.0), np.array([4.0, 1.8, 1.5]), CAM) is None  # behind the camera


def test_match_priors_one_to_one_by_iou():
    dims = [np.array([4.0, 1.8, 1.5])] * 2
    poses = [_pose(-3.0, 20.0), _pose(3.5, 15.0, np.pi / 2)]
    boxes = [projected_box(T, d, CAM) for T, d in zip(poses, dims)]
    dets = [boxes[1] + np.array([2, -1, 2, 1]), np.array([0, 0, 30, 30.0]), boxes[0] + 1.5]
    pri = match_priors(poses, dims, [0.5, 0.8], dets, CAM)
    assert pri[1] is None
    np.testing.assert_allclose(pri[0].T_cam_from_vehicle, poses[1])
    np.testing.assert_allclose(pri[2].T_cam_from_vehicle, poses[0])
    assert pri[0].sigma_t_m == 0.8 and pri[2].sigma_t_m == 0.5
    assert match_priors(poses, dims, [0.5, 0.8], [], CAM) == []


def test_predicted_camera_pose_is_constant_velocity():
    T0 = make_T(np.eye(3), [0.0, 0.0, 1.6])
    T1 = make_T(rot_z(0.02), [1.0, 0.0, 1.6])
    T2 = predicted_camera_pose([T0, T1])
    np.testing.assert_allclose(T2[:3, 3], [1.0 + np.cos(0.02), np.sin(0.02), 1.6], atol=1e-9)
    np.testing.assert_allclose(T2[:3, :3], rot_z(0.04), atol=1e-9)
    assert predicted_camera_pose([]) is None
    np.testing.assert_allclose(predicted_camera_pose([T1]), T1)


def test_pnp_keeps_the_prior_heading_when_the_views_are_ambiguous():
    """Correspondences that cannot tell front from back (half of them point at the mirrored model
    point, as a confused UV map does): both headings explain half the pixels. A prior facing either
    way decides; without one the result is whichever RANSAC found."""
    from perceive.fitting.init_pose import pnp_init

    rng = np.random.default_rng(0)
    X = np.stack([rng.uniform(-2.0, 2.0, 300), rng.uniform(-0.9, 0.9, 300), rng.uniform(0.0, 1.4, 300)], 1)
    T_true = _pose(1.0, 12.0, 0.6)
    seen = X.copy()
    seen[150:, :2] *= -1  # the second half is matched to the point turned by 180 degrees
    Xc = seen @ T_true[:3, :3].T + T_true[:3, 3]
    px = np.stack([700 * Xc[:, 0] / Xc[:, 2] + CAM.cx, 700 * Xc[:, 1] / Xc[:, 2] + CAM.cy], 1)
    T_flip = T_true @ make_T(rot_z(np.pi), [0, 0, 0])
    for prior in (T_true, T_flip):
        noisy = prior.copy()
        noisy[:3, 3] += [0.3, 0.0, -0.5]
        noisy[:3, :3] = noisy[:3, :3] @ rot_z(np.radians(8))
        init = pnp_init(X, px, CAM, 150.0, 0.03, 200, prior_T=noisy)
        assert init.median_px < 0.5 and 140 <= init.inliers.sum() <= 160
        assert init.R[:, 0] @ prior[:3, 0] > 0.99  # the prior's heading, not the flipped one
        np.testing.assert_allclose(init.t, prior[:3, 3], atol=0.05)


def test_pnp_prior_does_not_override_clear_evidence():
    from perceive.fitting.init_pose import pnp_init

    rng = np.random.default_rng(1)
    X = np.stack([rng.uniform(-2.0, 2.0, 300), rng.uniform(-0.9, 0.9, 300), rng.uniform(0.0, 1.4, 300)], 1)
    T_true = _pose(-2.0, 15.0, 1.0)
    Xc = X @ T_true[:3, :3].T + T_true[:3, 3]
    px = np.stack([700 * Xc[:, 0] / Xc[:, 2] + CAM.cx, 700 * Xc[:, 1] / Xc[:, 2] + CAM.cy], 1)
    wrong = T_true @ make_T(rot_z(np.pi), [0, 0, 0])  # a track that had the vehicle the wrong way round
    init = pnp_init(X, px, CAM, 150.0, 0.03, 200, prior_T=wrong)
    assert init.R[:, 0] @ T_true[:3, 0] > 0.999 and init.inliers.all()
