"""Camera intrinsics parsing, projection round trips and undistortion."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from core.camera import (
    Undistorter,
    back_project,
    intrinsics_from_fov,
    load_intrinsics_file,
    load_kitti_calib,
    pixel_rays,
    project,
    scaled,
)
from core.errors import InputError
from core.geometry import (
    T_cam_from_vehicle_to_kitti,
    invert_T,
    kitti_box_to_T_cam_from_vehicle,
    make_T,
    matrix_from_quat,
    quat_from_matrix,
    rot_z,
    transform_points,
)
from core.types import CameraIntrinsics


def test_projection_round_trip():
    cam = CameraIntrinsics(fx=721.5, fy=721.5, cx=609.6, cy=172.9, width=1242, height=375)
    rng = np.random.default_rng(0)
    pts = rng.uniform([-10, -2, 2], [10, 3, 80], size=(500, 3))
    uv, z = project(cam, pts)
    np.testing.assert_allclose(back_project(cam, uv, z), pts, atol=1e-9)
    # The principal point sees the optical axis; a point 1 m right at 10 m lands fx/10 px right of it.
    uv2, _ = project(cam, np.array([[0, 0, 5.0], [1.0, 0, 10.0]]))
    np.testing.assert_allclose(uv2, [[609.6, 172.9], [609.6 + 72.15, 172.9]])
    rays = pixel_rays(cam, uv)
    np.testing.assert_allclose(rays, pts / np.linalg.norm(pts, axis=1, keepdims=True), atol=1e-12)


def test_points_behind_camera_do_not_project():
    cam = intrinsics_from_fov(640, 480, 90.0)
    uv, z = project(cam, np.array([[0, 0, -1.0], [0, 0, 1.0]]))
    assert np.isnan(uv[0]).all() and not np.isnan(uv[1]).any()


def test_fov_intrinsics():
    cam = intrinsics_from_fov(1280, 720, 90.0)
    assert cam.fx == pytest.approx(640.0) and cam.cx == pytest.approx(639.5)
    assert cam.hfov_deg == pytest.approx(90.0)
    with pytest.raises(InputError):
        intrinsics_from_fov(640, 480, 0.0)


def test_scaled_camera_keeps_rays():
    cam = CameraIntrinsics(fx=1000, fy=1000, cx=639.5, cy=359.5, width=1280, height=720)
    half = scaled(cam, 640, 360)
    # The centre of the image stays the centre; focal length halves.
    assert half.cx == pytest.approx(319.5) and half.fx == pytest.approx(500)


def test_quaternion_and_transform_helpers():
    R = rot_z(0.3) @ matrix_from_quat([0.1, 0.2, 0.3, 0.9])
    q = quat_from_matrix(R)
    assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1)
    np.testing.assert_allclose(matrix_from_quat(q), R, atol=1e-12)
    T = make_T(R, [1, 2, 3])
    p = np.random.default_rng(1).normal(size=(10, 3))
    np.testing.assert_allclose(transform_points(invert_T(T), transform_points(T, p)), p, atol=1e-12)


def test_kitti_box_conversion():
    for ry in (-3.0, -1.57, 0.0, 0.5, 3.1):
        T = kitti_box_to_T_cam_from_vehicle(np.array([1.0, 1.6, 20.0]), ry)
        # Vehicle up is camera -y (KITTI boxes stand on the ground, y down).
        np.testing.assert_allclose(T[:3, :3] @ [0, 0, 1], [0, -1, 0], atol=1e-12)
        loc, ry2 = T_cam_from_vehicle_to_kitti(T)
        assert np.isclose(np.cos(ry2 - ry), 1.0)
        np.testing.assert_allclose(loc, [1.0, 1.6, 20.0])
    # ry = 0: the heading (vehicle +x) points along camera +x; a right-handed frame.
    T0 = kitti_box_to_T_cam_from_vehicle(np.zeros(3), 0.0)
    np.testing.assert_allclose(T0[:3, :3] @ [1, 0, 0], [1, 0, 0])
    assert np.linalg.det(T0[:3, :3]) == pytest.approx(1.0)


def test_json_and_yaml_intrinsics(tmp_path):
    j = tmp_path / "cam.json"
    j.write_text(json.dumps({"fx": 500, "fy": 510, "cx": 320, "cy": 240, "width": 640, "height": 480,
                             "dist": [0.1, 0.01, 0, 0, 0]}))
    cam = load_intrinsics_file(j)
    assert (cam.fx, cam.fy, cam.width, cam.height) == (500, 510, 640, 480) and cam.dist[0] == 0.1
    y = tmp_path / "cam.yaml"
    y.write_text("K: [[400, 0, 100], [0, 400, 80], [0, 0, 1]]\nimage_size_wh: [200, 160]\n")
    cam = load_intrinsics_file(y)
    assert (cam.fx, cam.cx, cam.width, cam.dist) == (400, 100, 200, None)


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", "not valid JSON"),
        ('{"fx": 1}', "needs K"),
        ('{"K": [[1, 2], [3, 4]], "width": 2, "height": 2}', "3x3"),
        ('{"fx": "a", "fy": 1, "cx": 1, "cy": 1, "width": 2, "height": 2}', "finite number"),
        ('{"fx": 1, "fy": 1, "cx": 1, "cy": 1}', "no image size"),
        ('[1, 2]', "must hold an object"),
    ],
)
def test_malformed_intrinsics(tmp_path, content, message):
    p = tmp_path / "bad.json"
    p.write_text(content)
    with pytest.raises(InputError, match=message):
        load_intrinsics_file(p)


def test_calib_without_p2(tmp_path):
    p = tmp_path / "calib.txt"
    p.write_text("P0: 1 0 0 0 0 1 0 0 0 0 1 0\nR0_rect: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(InputError, match="no P2"):
        load_kitti_calib(p)
    p.write_text("P2: 1 0 0\n")
    with pytest.raises(InputError, match="12"):
        load_kitti_calib(p)


def test_missing_intrinsics_file(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_intrinsics_file(tmp_path / "nope.json")


def test_undistortion_moves_points_to_pinhole():
    cam = CameraIntrinsics(fx=400, fy=400, cx=319.5, cy=239.5, width=640, height=480,
                           dist=(-0.3, 0.08, 0.0, 0.0, 0.0))
    # Draw a dot where a known 3D point lands through the distorted lens.
    X = np.array([[1.5, -1.0, 4.0]])
    distorted, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam.K, np.asarray(cam.dist))
    img = np.zeros((480, 640, 3), np.uint8)
    u, v = distorted.reshape(2)
    cv2.circle(img, (int(round(u)), int(round(v))), 4, (255, 255, 255), -1)
    und = Undistorter(cam)
    assert und.target.dist is None
    out = und(img)
    ys, xs = np.nonzero(out[..., 0] > 128)
    pinhole, _ = project(und.target, X)
    assert np.hypot(xs.mean() - pinhole[0, 0], ys.mean() - pinhole[0, 1]) < 1.0
    assert np.hypot(u - pinhole[0, 0], v - pinhole[0, 1]) > 5  # the lens really moved it


@pytest.mark.external
def test_parse_kitti_calib_files(testdata):
    files = sorted((testdata / "kitti_object" / "training" / "calib").glob("*.txt"))
    assert len(files) == 10
    for f in files:
        calib = load_kitti_calib(f)
        assert calib.P2.shape == (3, 4) and calib.K[2, 2] == pytest.approx(1.0)
        assert 600 < calib.K[0, 0] < 800 and calib.R0_rect.shape == (3, 3)
        # Camera 2 sits about 6 cm to the left of the reference camera 0 (x offset > 0 in P2 = K[I|t]).
        assert 0.03 < calib.t_cam2_from_rect[0] < 0.09
        cam = load_intrinsics_file(f, image_size=(1242, 375))
        assert cam.width == 1242 and cam.fx == pytest.approx(calib.K[0, 0])


@pytest.mark.external
def test_dashcam_intrinsics_file(testdata):
    cam = load_intrinsics_file(testdata / "dashcam_udacity" / "camera_intrinsics.json")
    assert (cam.width, cam.height) == (1280, 720)
    assert cam.fx == pytest.approx(1156.46, abs=0.01) and len(cam.dist) == 5
