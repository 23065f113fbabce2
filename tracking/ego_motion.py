"""Camera ego-motion from the static background, so trajectories live in a world frame.

Per frame pair: corners outside the vehicle masks (and, from :mod:`scenes.capture`, outside every grown
detection box), plus low-quality corners of the weakly textured road band, are tracked with pyramidal
Lucas-Kanade and kept where the backward track returns to the start (motion blur, occlusion edges); the
essential matrix (RANSAC) gives the rotation and the direction of travel, which must lie near the
camera's forward axis on the ground plane (a car moves along its heading), and the metric scale comes
from the ground: inlier points triangulated below the horizon are assumed to lie on the road, whose
distance below the camera is the known camera height. The world frame is the one of
:func:`core.road.camera_pose` at the first frame (ground below the first camera centre, Z up).
"""

from __future__ import annotations

import cv2
import numpy as np

from core.geometry import invert_T, make_T
from core.log import get_logger
from core.road import camera_pose
from core.types import CameraIntrinsics
from tracking.config import EGO_DEFAULT, EgoMotionConfig

log = get_logger(__name__)

def vehicle_box_mask(shape: tuple[int, int], boxes_xyxy, dilate: float = 0.15, pad_px: float = 4.0) -> np.ndarray:
    """(H, W) bool: the detection boxes, each grown by ``dilate`` of its width/height (plus ``pad_px``)
    per side. Masks of reconstructed vehicles alone leave vehicles that were detected but not
    reconstructed, and the misaligned edges of moving ones, to the odometry."""
    h, w = shape
    m = np.zeros((h, w), bool)
    for x0, y0, x1, y1 in boxes_xyxy:
        dx, dy = dilate * (x1 - x0) + pad_px, dilate * (y1 - y0) + pad_px
        m[max(0, int(y0 - dy)):max(0, int(y1 + dy) + 1), max(0, int(x0 - dx)):max(0, int(x1 + dx) + 1)] = True
    return m


def _densest_half_median(x: np.ndarray) -> float:
    """Median of the densest half of ``x`` (the shortest interval holding half the values): the
    height of the road points. LK tracks that slide along a lane line (radial, so they pass the
    epipolar check) flow too little and triangulate too far and too low, all on one side, and on
    a road with many markings they pulled the plain median 1.5x too deep."""
    x = np.sort(np.asarray(x, np.float64))
    k = (len(x) + 1) // 2
    i = int(np.argmin(x[k - 1:] - x[:len(x) - k + 1]))
    return float(np.median(x[i:i + k]))


class EgoMotion:
    """Thin state: the previous grey frame and the accumulated camera pose."""

    def __init__(self, cam: CameraIntrinsics, height_m: float, pitch_rad: float = 0.0,
                 cfg: EgoMotionConfig = EGO_DEFAULT, T_world_from_cam: np.ndarray | None = None):
        """``T_world_from_cam``: the (4, 4) start pose where it is known with more than height and
        pitch (a rolled camera, :func:`core.road.camera_pose`); default the level-roll pose of
        ``height_m`` and ``pitch_rad``."""
        self.cam, self.height, self.cfg = cam, height_m, cfg
        self.K = cam.K
        if T_world_from_cam is None:
            self.T_world_from_cam = camera_pose(height_m, pitch_rad)
            # Ground normal pointing down, in the camera frame (fixed relative to the camera).
            self.n_down_cam = self.T_world_from_cam[:3, :3].T @ np.array([0.0, 0.0, -1.0])
        else:
            self.T_world_from_cam = np.array(T_world_from_cam, dtype=np.float64)
            # The world's down axis seen from the camera: minus the third row of R_world_from_cam.
            self.n_down_cam = -self.T_world_from_cam[2, :3].copy()
        self._prev = None
        self._last_motion = np.eye(4)
        self._time_s: float | None = None
        self._dt_s: float | None = None
        """Interval of the current frame pair, seconds (None: frame times not given)."""
        self._speed_mps: float | None = None
        """Speed of the last frame pair, m/s (None before the first measured motion)."""
        self.band_row: float | None = None
        """Top row of the static band at the image bottom in the last frame pair, or None."""
        self.bundle = None
        """The :class:`tracking.bundle.BundleEgoMotion` refiner (``cfg.bundle``), made on the first
        frame from the start pose then in ``T_world_from_cam`` (a caller may set a rolled one)."""

    def update(self, image_rgb: np.ndarray, vehicle_mask: np.ndarray | None = None,
               time_s: float | None = None) -> np.ndarray:
        """Feed the next frame (``time_s``: its time, seconds, for the speed bound
        :attr:`EgoMotionConfig.max_accel_mps2`); returns its T_world_from_cam (4, 4)."""
        grey = cv2.cvtColor(np.asarray(image_rgb), cv2.COLOR_RGB2GRAY)
        mask = None if vehicle_mask is None else np.where(vehicle_mask, 0, 255).astype(np.uint8)
        T_cur_from_prev = None
        self._dt_s = (None if time_s is None or self._time_s is None or time_s <= self._time_s
                      else float(time_s - self._time_s))
        self._time_s = None if time_s is None else float(time_s)
        if self._prev is not None:
            before = self._last_motion
            T_cur_from_prev = self._bounded(self._relative(self._prev[0], grey, self._prev[1]), before)
            self._last_motion = T_cur_from_prev
            self.T_world_from_cam = self.T_world_from_cam @ invert_T(T_cur_from_prev)
        if self.cfg.bundle:
            if self.bundle is None:
                from tracking.bundle import BundleEgoMotion

                self.bundle = BundleEgoMotion(self.cam, self.T_world_from_cam)
            self.T_world_from_cam = self.bundle.update(image_rgb, T_cur_from_prev, vehicle_mask)
        self._prev = (grey, mask)
        return self.T_world_from_cam.copy()

    def _relative(self, prev: np.ndarray, cur: np.ndarray, prev_mask: np.ndarray | None,
                  band_top: float | None = None) -> np.ndarray:
        cfg = self.cfg
        cut = band_top
        if cut is not None:
            prev_mask = np.full(prev.shape, 255, np.uint8) if prev_mask is None else prev_mask.copy()
            prev_mask[int(cut):] = 0
        p0 = cv2.goodFeaturesToTrack(prev, cfg.max_corners, 0.01, 8, mask=prev_mask)
        if cfg.road_corners > 0:
            rmask = np.zeros_like(prev) if prev_mask is None else np.zeros_like(prev_mask)
            rmask[int(self._road_row()):, int(0.1 * self.cam.width):int(0.9 * self.cam.width)] = 255
            if prev_mask is not None:
                rmask &= prev_mask
            pr = cv2.goodFeaturesToTrack(prev, cfg.road_corners, 0.001, 6, mask=rmask)
            if pr is not None:
                p0 = pr if p0 is None else np.concatenate([p0, pr])
        if p0 is None or len(p0) < cfg.min_inliers:
            return self._last_motion
        p0 = p0.astype(np.float32)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, None, winSize=(21, 21), maxLevel=3)
        ok = st.ravel() == 1
        if cfg.fb_max_px > 0:
            pb, stb, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, winSize=(21, 21), maxLevel=3)
            ok &= (stb.ravel() == 1) & (np.linalg.norm((pb - p0).reshape(-1, 2), axis=1) < cfg.fb_max_px)
        a, b = p0.reshape(-1, 2)[ok], p1.reshape(-1, 2)[ok]
        if len(a) < cfg.min_inliers:
            return self._last_motion
        flow = np.linalg.norm(b - a, axis=1)
        # Standing still: the road in front of the camera does not move (it flows by several pixels
        # per frame as soon as the camera drives), nor does the background; image noise alone moves
        # corners by about a pixel.
        road = a[:, 1] > self.cam.cy + 0.35 * (self.cam.height - self.cam.cy)
        if cut is None:
            self.band_row = found = self._static_band(a, flow, road)
        else:
            found = None
        if found is not None:
            # A bonnet's corners do not move: they would make a driving camera look parked, and
            # triangulate at infinity in the ground scale; its texture also takes the road's corners.
            return self._relative(prev, cur, prev_mask, band_top=found)
        if cut is not None:
            keep = a[:, 1] < cut
            a, b, flow, road = a[keep], b[keep], flow[keep], road[keep]
            if len(a) < cfg.min_inliers:
                return self._last_motion
        ref = flow[road] if road.sum() >= 20 else flow
        if np.percentile(ref, 75) < cfg.min_parallax_px or np.median(flow) < cfg.still_median_px:
            self._last_motion = np.eye(4)
            return self._last_motion
        E, inl = cv2.findEssentialMat(a, b, self.K, cv2.RANSAC, 0.999, cfg.ransac_px)
        if (E is None or E.shape != (3, 3) or inl is None or int(inl.sum()) < cfg.min_inliers
                or inl.mean() < cfg.min_inlier_ratio):
            # Too few consistent tracks (blur, exposure change, a view full of traffic): assume the
            # motion of the previous frame rather than a random one.
            return self._fallback()
        _, R, t, inl2 = cv2.recoverPose(E, a, b, self.K, mask=inl.copy())
        good = inl2.ravel() > 0
        t = t.ravel()
        if cfg.max_heading_dev_deg < 180.0:
            fwd = self._forward_cam()
            # A road vehicle moves along its heading (non-holonomic): a direction of travel far off the
            # camera's forward axis (projected on the ground plane) is an artefact of noise or traffic.
            cosang = abs(float(t @ fwd)) / max(float(np.linalg.norm(t)), 1e-12)
            if cosang < np.cos(np.radians(cfg.max_heading_dev_deg)):
                return self._fallback()
        scale = self._ground_scale(a[good], b[good], R, t)
        if scale is None:
            # No ground seen: keep the previous speed along the new direction.
            prev_speed = np.linalg.norm(self._last_motion[:3, 3])
            scale = prev_speed
        self._last_motion = make_T(R, t * scale)
        return self._last_motion

    def _bounded(self, T_cur_from_prev: np.ndarray, before: np.ndarray) -> np.ndarray:
        """The frame pair's motion within the camera vehicle's bounds (:attr:`EgoMotionConfig.bounds`):
        backwards is standing still (:attr:`EgoMotionConfig.reverse`); a turn beyond the yaw-rate bound keeps the previous pair's motion ``before``; the speed is
        clamped within the acceleration bound of the previous pair's (not before the first measured
        motion). Unchanged without frame times."""
        if not self.cfg.reverse and float(T_cur_from_prev[:3, 3] @ self._forward_cam()) > 1e-9:
            # t is the previous camera's centre seen from the current one: ahead of it means backwards.
            # Standing still, as when the flow is below the noise: no turn either (a car does not turn
            # on the spot, and R of a near-zero baseline is as unreliable as t).
            T_cur_from_prev = np.eye(4)
        dt, b = self._dt_s, self.cfg.bounds
        if dt is None:
            return T_cur_from_prev
        step = float(np.linalg.norm(T_cur_from_prev[:3, 3]))
        speed = step / dt
        turn = float(np.linalg.norm(cv2.Rodrigues(T_cur_from_prev[:3, :3])[0]))
        fastest = max(speed, self._speed_mps or 0.0)
        if turn > float(b.max_yaw_rate(np.array([fastest]))[0]) * dt:
            T_cur_from_prev = before.copy()
            step = float(np.linalg.norm(T_cur_from_prev[:3, 3]))
            speed = step / dt
        if self._speed_mps is not None:
            dv = b.max_accel_mps2 * dt
            bounded = float(np.clip(speed, max(0.0, self._speed_mps - dv), self._speed_mps + dv))
            if step > 1e-9 and bounded != speed:
                T_cur_from_prev = T_cur_from_prev.copy()
                T_cur_from_prev[:3, 3] *= bounded / speed
            elif step <= 1e-9 and bounded > 0.0:
                # Standing still after driving: braking takes time too; the heading is the last one.
                last = before[:3, 3]
                n = float(np.linalg.norm(last))
                if n > 1e-9:
                    T_cur_from_prev = T_cur_from_prev.copy()
                    T_cur_from_prev[:3, 3] = last / n * bounded * dt
            speed = bounded
        if step > 1e-9 or self._speed_mps is not None:
            self._speed_mps = speed
        return T_cur_from_prev

    def _static_band(self, a: np.ndarray, flow: np.ndarray, road: np.ndarray) -> float | None:
        """Top row of this frame pair's static band at the image bottom (EgoMotionConfig.static_band),
        or None.

        Rows are scanned upwards in bins of H/72 from the image bottom: a bin with at least 3 corners,
        60 % of them flowing less than ``min_parallax_px``, belongs to the band; a sparse bin (plain
        asphalt) or a flowing one ends it. A band only counts if it ends within the bottom
        ``static_band_max_frac`` of the image, is ``static_band_min_frac`` tall or more, and has at
        least 5 flowing road corners above it: a parked camera's road stands still all the way up and
        gives no band."""
        cfg = self.cfg
        if not cfg.static_band:
            return None
        H = self.cam.height
        step = max(6.0, H / 72.0)
        slow = flow < cfg.min_parallax_px
        top, edge = None, float(H)
        while edge > H * (1.0 - cfg.static_band_max_frac):
            inside = (a[:, 1] >= edge - step) & (a[:, 1] < edge)
            n = int(inside.sum())
            if n < 3 or slow[inside].sum() < 0.6 * n:
                break
            top = float(a[inside, 1].min())
            edge -= step
        else:
            top = None  # static all the way up: no moving road above a bonnet
        if top is not None and H - top >= cfg.static_band_min_frac * H:
            above = road & (a[:, 1] < top - 2.0)
            if (above & ~slow).sum() >= 5:
                return top - 2.0
        return None

    def _forward_cam(self) -> np.ndarray:
        """The camera's optical axis projected on the ground plane (unit, camera frame)."""
        z = np.array([0.0, 0.0, 1.0])
        f = z - (z @ self.n_down_cam) * self.n_down_cam
        return f / np.linalg.norm(f)

    def _fallback(self) -> np.ndarray:
        """Motion of an untrusted frame pair: the previous one (constant velocity)."""
        return self._last_motion

    def _road_row(self) -> float:
        return self.cam.cy + max(self.cfg.ground_min_below_horizon_px, 0.35 * (self.cam.height - self.cam.cy))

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
        h = _densest_half_median(h_unit[cand])
        return self.height / h if h > 1e-6 else None
