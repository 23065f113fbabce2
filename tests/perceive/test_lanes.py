"""Lane lines measured from rendered roads: the width, the lines and the lanes seen, or nothing."""

from __future__ import annotations

import numpy as np
import pytest

from core.camera import pixel_rays
from core.road import ground_plane, road_axes
from core.types import CameraIntrinsics
from perceive.lanes import LaneAccumulator, birdseye, estimate_lanes, fit_comb, ridge_cells

CAM = CameraIntrinsics(fx=500.0, fy=500.0, cx=319.5, cy=119.5, width=640, height=240)
PLANE = ground_plane(1.5, np.radians(2.0))


def road_image(lines_t, frame: int, yaw_deg: float = 1.0, seed: int = 0, box=None) -> np.ndarray:
    """(H, W, 3) uint8 view of a flat asphalt road from ``CAM`` over ``PLANE``: dashed white lines
    0.15 m wide at lateral offsets ``lines_t`` (left of the camera, metres), turned by ``yaw_deg``
    against the camera, moved 1.2 m along per frame; ``box`` (x1, y1, x2, y2): a white van's back."""
    rng = np.random.default_rng(seed + frame)
    v, u = np.mgrid[0:CAM.height, 0:CAM.width]
    rays = pixel_rays(CAM, np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64))
    foot, forward, left = road_axes(PLANE)
    n = np.asarray(PLANE.normal)
    down = rays @ n
    depth = np.where(down < -1e-6, -PLANE.offset / np.minimum(down, -1e-6), np.nan)
    pts = rays * depth[:, None] - foot
    t, b = pts @ left, pts @ forward
    a = np.radians(yaw_deg)
    t_lane = t * np.cos(a) - b * np.sin(a)  # the road turned by the yaw
    b_lane = b * np.cos(a) + t * np.sin(a) + 1.2 * frame
    grey = 70.0 + rng.normal(0.0, 6.0, len(t))
    paint = np.zeros(len(t), bool)
    for lt in lines_t:
        paint |= (np.abs(t_lane - lt) < 0.075) & ((b_lane % 9.0) < 4.5)
    grey[paint] = 200.0
    grey[~np.isfinite(depth)] = 150.0  # sky
    img = np.clip(grey, 0, 255).reshape(CAM.height, CAM.width)
    if box is not None:
        x1, y1, x2, y2 = box
        img[y1:y2, x1:x2] = 230.0
        img[y1:y2, x1 + 10:x2 - 10:14] = 60.0  # dark seams on the van: bright narrow ridges between
    return np.repeat(img[..., None], 3, axis=2).astype(np.uint8)


def test_lines_3_2_m_apart_give_3_2_m_and_the_lanes_around_the_camera():
    lines = [-4.6, -1.4, 1.8, 5.0]  # the camera 0.2 m right of its lane's centre, one lane right, one left
    acc = LaneAccumulator()
    box = (300, 122, 360, 160)
    for f in range(8):
        acc.add(road_image(lines, f, box=box), CAM, PLANE, [box])
    est = acc.estimate()
    assert est is not None and est.width_m == pytest.approx(3.2, abs=0.15)
    assert len(est.line_offsets_m) == 4 and np.allclose(est.line_offsets_m, lines, atol=0.15)
    assert (est.lanes_left, est.lanes_right) == (1, 1)
    assert est.camera_lane_m == pytest.approx((-1.4, 1.8), abs=0.15)
    assert est.frames == 8 and est.frames_with_lines == 8 and est.confidence > 0.5


def test_a_road_without_lines_gives_no_estimate():
    acc = LaneAccumulator()
    for f in range(5):
        acc.add(road_image([], f), CAM, PLANE)
    assert acc.estimate() is None
    assert LaneAccumulator().estimate() is None  # nothing examined


def test_a_vehicle_box_is_no_line():
    box = (200, 110, 440, 200)
    bev = birdseye(road_image([], 0, box=box), CAM, PLANE, [box])
    assert ridge_cells(bev).sum() <= 5  # a stray speck of the asphalt's noise at most
    unmasked = birdseye(road_image([], 0, box=box), CAM, PLANE)
    assert ridge_cells(unmasked).sum() > 1000  # the van's seams would be ridges without its box


def test_a_single_line_or_lines_no_lane_apart_give_nothing():
    t = np.linspace(-12, 12, 481)
    one = np.exp(-0.5 * ((t - 1.5) / 0.05) ** 2)[None] * 0.5
    assert estimate_lanes(np.repeat(one, 4, axis=0), t) is None
    close = (np.exp(-0.5 * ((t - 1.5) / 0.05) ** 2) + np.exp(-0.5 * ((t - 2.4) / 0.05) ** 2))[None] * 0.5
    assert estimate_lanes(np.repeat(close, 4, axis=0), t) is None


def test_the_comb_fit_recovers_width_and_phase_and_drops_an_outlier():
    offsets = np.array([-4.7, -1.5, 1.7, 3.0, 4.9])
    width, phase, inl = fit_comb(offsets, np.ones(5), 3.1, 0.3)
    assert width == pytest.approx(3.2, abs=1e-9) and inl.tolist() == [True, True, True, False, True]
    assert (phase + 1e-9) % width == pytest.approx(1.7 % 3.2, abs=1e-6)
