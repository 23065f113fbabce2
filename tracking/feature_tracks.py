"""Multi-frame corner tracks of the static background, the landmarks of :mod:`tracking.bundle`.

Corners (OpenCV ``goodFeaturesToTrack``) are followed frame to frame with pyramidal Lucas-Kanade and
kept while the backward track returns to its start; where tracks are lost, new corners top the set
up, with an extra low-quality set in the road band (weakly textured asphalt would otherwise lose
every corner to buildings and vehicles). Pixels under the given mask (vehicles) neither start nor
continue a track: a parked car is a landmark of its own, given to the bundle as an observation.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class FeatureTrackConfig:
    """Settings of the corner tracks."""

    max_corners: int = 400
    """Corners kept alive per frame (background and road together)."""
    road_corners: int = 200
    """Of which at most this many are low-quality corners of the road band."""
    min_distance_px: float = 10.0
    """New corners start at least this far from a live track."""
    fb_max_px: float = 1.0
    """Forward-backward LK check: a track whose back-tracked point misses its start by more ends."""
    win_px: int = 21
    """LK window side, pixels."""
    levels: int = 3
    """LK pyramid levels above the image."""
    min_isotropy: float = 0.2
    """A new corner needs the smaller eigenvalue of its structure tensor to be at least this fraction
    of the larger (0: no check). Low-quality corners on a lane line or a kerb edge slide along it
    under LK and pass the forward-backward check."""


@dataclass(frozen=True)
class FeatureObservations:
    """The corners seen in one frame."""

    frame: int
    """Position of the frame in the stream (0, 1, ...)."""
    ids: np.ndarray
    """(N,) int64 track ids, unique over the stream."""
    uv: np.ndarray
    """(N, 2) float64 pixel positions (OpenCV pixel centres)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "ids", np.asarray(self.ids, np.int64).reshape(-1))
        object.__setattr__(self, "uv", np.asarray(self.uv, np.float64).reshape(-1, 2))
        for a in (self.ids, self.uv):
            a.flags.writeable = False


def _detect(grey: np.ndarray, mask: np.ndarray, n: int, quality: float, min_dist: float,
            min_isotropy: float = 0.0) -> np.ndarray:
    """(M, 2) float32 new corners under ``mask`` (uint8, 255 = allowed), edge-like ones left out
    (:attr:`FeatureTrackConfig.min_isotropy`)."""
    if n <= 0 or not mask.any():
        return np.zeros((0, 2), np.float32)
    p = cv2.goodFeaturesToTrack(grey, n, quality, min_dist, mask=mask)
    if p is None:
        return np.zeros((0, 2), np.float32)
    p = p.reshape(-1, 2).astype(np.float32)
    if min_isotropy > 0:
        ev = cv2.cornerEigenValsAndVecs(grey, 5, 3)
        ui, vi = np.round(p[:, 0]).astype(int), np.round(p[:, 1]).astype(int)
        l1, l2 = np.abs(ev[vi, ui, 0]), np.abs(ev[vi, ui, 1])
        p = p[np.minimum(l1, l2) >= min_isotropy * np.maximum(np.maximum(l1, l2), 1e-12)]
    return p


class FeatureTracks:
    """Thin state: the previous grey frame and the live tracks (id, pixel)."""

    def __init__(self, road_row: float, cfg: FeatureTrackConfig = FeatureTrackConfig()):
        self.cfg, self.road_row = cfg, float(road_row)
        self._prev: np.ndarray | None = None
        self._ids = np.zeros(0, np.int64)
        self._pts = np.zeros((0, 2), np.float32)
        self._next_id = 0
        self._frame = -1

    def update(self, image_rgb: np.ndarray, blocked: np.ndarray | None = None) -> FeatureObservations:
        """Feed the next frame (``blocked``: (H, W) bool, True where no corner may be, e.g. vehicles);
        returns the corners seen in it."""
        grey = cv2.cvtColor(np.asarray(image_rgb), cv2.COLOR_RGB2GRAY)
        allowed = np.full(grey.shape, 255, np.uint8) if blocked is None else np.where(blocked, 0, 255).astype(np.uint8)
        self._frame += 1
        if self._prev is not None and len(self._pts):
            self._follow(grey, allowed)
        self._top_up(grey, allowed)
        self._prev = grey
        return FeatureObservations(self._frame, self._ids.copy(), self._pts.astype(np.float64))

    def _follow(self, grey: np.ndarray, allowed: np.ndarray) -> None:
        """LK from the previous frame, forward and back; tracks that fail or enter ``allowed == 0`` end."""
        cfg = self.cfg
        lk = {"winSize": (cfg.win_px, cfg.win_px), "maxLevel": cfg.levels}
        p0 = self._pts.reshape(-1, 1, 2)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(self._prev, grey, p0, None, **lk)
        pb, stb, _ = cv2.calcOpticalFlowPyrLK(grey, self._prev, p1, None, **lk)
        p1 = p1.reshape(-1, 2)
        ok = (st.ravel() == 1) & (stb.ravel() == 1)
        ok &= np.linalg.norm(pb.reshape(-1, 2) - self._pts, axis=1) < cfg.fb_max_px
        h, w = grey.shape
        inside = (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
        ok &= inside
        ui = np.clip(np.round(p1[:, 0]).astype(int), 0, w - 1)
        vi = np.clip(np.round(p1[:, 1]).astype(int), 0, h - 1)
        ok &= allowed[vi, ui] > 0
        self._ids, self._pts = self._ids[ok], p1[ok].astype(np.float32)

    def _top_up(self, grey: np.ndarray, allowed: np.ndarray) -> None:
        """New corners away from the live ones: the road band first (low quality), then the rest."""
        cfg = self.cfg
        free = allowed.copy()
        for u, v in self._pts:
            cv2.circle(free, (round(u), round(v)), int(cfg.min_distance_px), 0, -1)
        h, w = grey.shape
        road = np.zeros_like(free)
        r0 = int(min(max(self.road_row, 0), h - 1))
        road[r0:, int(0.1 * w):int(0.9 * w)] = free[r0:, int(0.1 * w):int(0.9 * w)]
        n_road = int(np.sum(self._pts[:, 1] >= self.road_row)) if len(self._pts) else 0
        new = [_detect(grey, road, cfg.road_corners - n_road, 0.001, cfg.min_distance_px * 0.6, cfg.min_isotropy)]
        for u, v in new[0]:
            cv2.circle(free, (round(u), round(v)), int(cfg.min_distance_px), 0, -1)
        n_left = cfg.max_corners - len(self._pts) - len(new[0])
        new.append(_detect(grey, free, n_left, 0.01, cfg.min_distance_px, cfg.min_isotropy))
        pts = np.concatenate(new)
        if len(pts):
            ids = np.arange(self._next_id, self._next_id + len(pts), dtype=np.int64)
            self._next_id += len(pts)
            self._ids = np.concatenate([self._ids, ids])
            self._pts = np.concatenate([self._pts, pts]).astype(np.float32)
