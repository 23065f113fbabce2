"""Camera ego-motion from the static background, so trajectories live in a world frame.

Per frame pair: corners outside the vehicle masks are tracked with pyramidal Lucas-Kanade, the
essential matrix (RANSAC) gives the rotation and the direction of travel, and the metric scale comes
from the ground: inlier points triangulated below the horizon are assumed to lie on the road, whose
distance below the camera is the known camera height. The world frame is the one of
:func:`static_camera_pose` at the first frame (ground below the first camera centre, Z up).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perceive.geometry import R_WORLD_FROM_CAM_LEVEL, invert_T, make_T, rot_x
from perceive.log import get_logger
from perceive.types import CameraIntrinsics

log = get_logger(__name__)

def static_camera_pose(height_m: float, pitch_rad: float = 0.0) -> np.ndarray:
    """T_world_from_cam of a camera ``height_m`` above the world origin, pitched down by ``pitch_rad``."""
    return make_T(R_WORLD_FROM_CAM_LEVEL @ rot_x(-pitch_rad), [0.0, 0.0, height_m])


@dataclass(frozen=True)
class EgoMotionConfig:
    """Settings of the visual odometry."""

    max_corners: int = 800
    """Corners tracked per frame pair."""
    min_parallax_px: float = 2.0
    """Below this median flow of road points the camera is taken as standing still."""
    min_inliers: int = 30
    """Fewer essential-matrix inliers: keep the previous motion (constant velocity) for this frame."""
    ransac_px: float = 1.0
    """Essential-matrix RANSAC threshold, pixels."""
    min_inlier_ratio: float = 0.5
    """Below this fraction of essential-matrix inliers the frame pair is not trusted."""
    ground_min_below_horizon_px: float = 20.0
    """Ground candidates lie at least this far below the horizon row."""


class EgoMotion:
    """Thin state: the previous grey frame and the accumulated camera pose."""

    def __init__(self, cam: CameraIntrinsics, height_m: float, pitch_rad: float = 0.0,
                 cfg: EgoMotionConfig = EgoMotionConfig()):
        self.cam, self.height, self.cfg = cam, height_m, cfg
        self.K = cam.K
        self.T_world_from_cam = static_camera_pose(height_m, pitch_rad)
        # Ground normal pointing down, in the camera frame (fixed relative to the camera).
        self.n_down_cam = self.T_world_from_cam[:3, :3].T @ np.array([0.0, 0.0, -1.0])
        self._prev = None
        self._last_motion = np.eye(4)

    def update(self, image_rgb: np.ndarray, vehicle_mask: np.ndarray | None = None) -> np.ndarray:
        """Feed the next frame; returns its T_world_from_cam (4, 4)."""
        grey = cv2.cvtColor(np.asarray(image_rgb), cv2.COLOR_RGB2GRAY)
        mask = None if vehicle_mask is None else np.where(vehicle_mask, 0, 255).astype(np.uint8)
        if self._prev is not None:
            T_cur_from_prev = self._relative(self._prev[0], grey, self._prev[1])
            self.T_world_from_cam = self.T_world_from_cam @ invert_T(T_cur_from_prev)
        self._prev = (grey, mask)
        return self.T_world_from_cam.copy()

    def _relative(self, prev: np.ndarray, cur: np.ndarray, prev_mask: np.ndarray | None) -> np.ndarray:
        cfg = self.cfg
        p0 = cv2.goodFeaturesToTrack(prev, cfg.max_corners, 0.01, 8, mask=prev_mask)
        if p0 is None or len(p0) < cfg.min_inliers:
            return self._last_motion
        p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, None, winSize=(21, 21), maxLevel=3)
        ok = st.ravel() == 1
        a, b = p0.reshape(-1, 2)[ok], p1.reshape(-1, 2)[ok]
        if len(a) < cfg.min_inliers:
            return self._last_motion
        flow = np.linalg.norm(b - a, axis=1)
        # Standing still: the road in front of the camera does not move (it flows by several pixels
        # per frame as soon as the camera drives); image noise alone moves corners by about a pixel.
        road = a[:, 1] > self.cam.cy + 0.35 * (self.cam.height - self.cam.cy)
        ref = flow[road] if road.sum() >= 20 else flow
        if np.median(ref) < cfg.min_parallax_px:
            self._last_motion = np.eye(4)
            return self._last_motion
        E, inl = cv2.findEssentialMat(a, b, self.K, cv2.RANSAC, 0.999, cfg.ransac_px)
        if (E is None or E.shape != (3, 3) or inl is None or int(inl.sum()) < cfg.min_inliers
                or inl.mean() < cfg.min_inlier_ratio):
            # Too few consistent tracks (blur, exposure change, a view full of traffic): assume the
            # motion of the previous frame rather than a random one.
            return self._last_motion
        _, R, t, inl2 = cv2.recoverPose(E, a, b, self.K, mask=inl.copy())
        good = inl2.ravel() > 0
        scale = self._ground_scale(a[good], b[good], R, t.ravel())
        if scale is None:
            # No ground seen: keep the previous speed along the new direction.
            prev_speed = np.linalg.norm(self._last_motion[:3, 3])
            scale = prev_speed
        self._last_motion = make_T(R, t.ravel() * scale)
        return self._last_motion

    def _ground_scale(self, a: np.ndarray, b: np.ndarray, R: np.ndarray, t: np.ndarray) -> float | None:
        """Metric length of the unit translation: ground points must sit ``height`` below the camera."""
        if len(a) < 8:
            return None
        P0 = self.K @ np.hstack([np.eye(3), np.zeros((3, 1))])
        P1 = self.K @ np.hstack([R, t.reshape(3, 1)])
        X = cv2.triangulatePoints(P0, P1, a.T.astype(np.float64), b.T.astype(np.float64))
        X = (X[:3] / X[3]).T
        # The road fills the image bottom: points well below the horizon row, in the central band.
        v0 = self.cam.cy + max(self.cfg.ground_min_below_horizon_px, 0.35 * (self.cam.height - self.cam.cy))
        u_lo, u_hi = 0.15 * self.cam.width, 0.85 * self.cam.width
        road = (a[:, 1] > v0) & (a[:, 0] > u_lo) & (a[:, 0] < u_hi)
        h_unit = X @ self.n_down_cam  # height below the camera for a unit-length translation
        cand = road & (X[:, 2] > 0) & (h_unit > 0)
        if cand.sum() < 8:
            return None
        h = float(np.median(h_unit[cand]))
        return self.height / h if h > 1e-6 else None
