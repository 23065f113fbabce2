"""The road's vanishing point from lane lines, and the captured camera's horizon row."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.road import camera_pose
from core.types import CameraIntrinsics
from scenes.horizon import horizon_row, road_segments, vanishing_point, video_vanishing_point

CAM = CameraIntrinsics(fx=700.0, fy=700.0, cx=639.5, cy=359.5, width=1280, height=720)


def road_image(vp=(655.0, 402.0), seed=0) -> np.ndarray:
    """Grey road with four painted lines meeting at ``vp``, a tree-like clutter line and noise."""
    rng = np.random.default_rng(seed)
    img = np.full((720, 1280, 3), 70, np.uint8)
    img[:300] = (150, 180, 220)
    for x_bottom in (-300.0, 250.0, 1050.0, 1600.0):
        # from the bottom row towards the vanishing point, stopping well short of it
        t = 0.75
        p0 = np.array([x_bottom, 719.0])
        p1 = p0 + t * (np.array(vp) - p0)
        cv2.line(img, tuple(np.round(p0).astype(int)), tuple(np.round(p1).astype(int)), (235, 235, 235), 6)
    cv2.line(img, (900, 300), (1200, 560), (40, 90, 30), 4)  # clutter leaning the other way, off the point
    noise = rng.normal(0, 4, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def test_vanishing_point_of_painted_lines():
    vp = vanishing_point(road_segments(road_image()), (1280, 720))
    assert vp is not None and vp.segments >= 4
    assert np.hypot(*(vp.xy - (655.0, 402.0))) < 2.0


def test_video_vanishing_point_is_the_median_over_frames():
    frames = [road_image(seed=s) for s in range(4)] + [np.full((720, 1280, 3), 90, np.uint8)]
    vp = video_vanishing_point(frames, (1280, 720))
    assert vp["frames"] == 4 and abs(vp["v"] - 402.0) < 2.0 and vp["spread_v_px"] < 1.5
    assert video_vanishing_point([np.full((720, 1280, 3), 90, np.uint8)], (1280, 720)) is None


@pytest.mark.parametrize("pitch_deg", [-2.0, 0.0, 3.0])
def test_horizon_row_of_a_pitched_camera(pitch_deg):
    T = camera_pose(1.5, math.radians(pitch_deg), 0.0)
    # pitched down, the horizon moves up the image by fy tan(pitch)
    assert horizon_row(T, CAM) == pytest.approx(CAM.cy - CAM.fy * math.tan(math.radians(pitch_deg)), abs=1e-6)


def test_rolled_camera_horizon_tilts():
    T = camera_pose(1.5, 0.0, math.radians(2.0))
    left, right = horizon_row(T, CAM, 0.0), horizon_row(T, CAM, 1279.0)
    assert abs((right - left) / 1279.0) == pytest.approx(math.tan(math.radians(2.0)), rel=1e-3)
