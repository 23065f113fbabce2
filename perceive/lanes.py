"""Lane lines seen in a video: the lane width and the lanes around the camera, for the scene's road.

Per examined frame (:meth:`LaneAccumulator.add`):

1. Bird's-eye warp: the road band ahead (``LaneConfig.ahead_m``, ``half_width_m`` either side) is
   sampled on a grid of the camera's road frame (:func:`core.road.road_points_in_camera`: lateral t
   to the left, distance b ahead, on the frame's road plane) and projected into the image, so road
   paint has its metric width and spacing.
2. Painted lines are bright, narrow ridges across the lateral axis: a white top-hat along each grid
   row with an element of ``line_max_width_m`` keeps what is brighter than its surroundings and
   narrower than the element (wider bright areas, a zebra's stripes, a pale verge, drop out). Cells
   under a detected vehicle's box (grown) and outside the image never count.
3. The ridge cells vote for the line they lie on, ``t = t0 (1 + fan b) + b tan(yaw) + curvature b^2 / 2``,
   over small grids of yaws, curvatures and fans (the camera is not quite parallel to its lane, the
   road bends, and a road plane pitched a little wrong spreads or narrows parallel lines with the
   distance while keeping where they pass the camera); the model whose lateral histogram of ``t0`` is
   sharpest wins. ``t0`` is where the line passes the
   camera: offsets relative to the camera, which drives along its lane, so they hold while it moves.
   The frame's profile is, per ``t0`` bin, the share of the rows where that line is in view (at
   least ``min_open_rows`` of them) with a ridge cell within one bin of it.

Over the frames (:meth:`LaneAccumulator.estimate`, :func:`estimate_lanes`): the lines are the peaks
of the mean profile (at least ``min_line_share``). The width starts from the camera's own lane, the
pair of lines either side of t = 0 a lane width (``width_range_m``) apart whose weaker line is
strongest: the nearest, sharpest lines, in view in every frame. Without such a pair it starts from
the lag of the peak of the summed autocorrelations of the frames' profiles (shift-invariant, so a
lane change does not blur it; lines are a comb of that period, with no line at half of it), and three
lines are needed. A comb ``t_k = phase + k width`` fitted to the lines by weighted least squares
refines the width; only lines on an unbroken run of comb positions through the camera's lane are
kept (a kerb, a barrier's foot or a parking bay's edge beyond a missing line is no lane line). The
camera's lane lies between the comb's lines on either side of t = 0; lanes seen left and right are
the comb's intervals out to the outermost line kept. None where the lines do not make a lane.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.camera import project
from core.road import road_points_in_camera
from core.types import LANE_WIDTH_RANGE_M, CameraIntrinsics, GroundPlane, LaneEstimate


@dataclass(frozen=True)
class LaneConfig:
    """Options of the lane-line measurement (lengths in metres on the road)."""

    width_range_m: tuple[float, float] = (2.5, 4.8)
    """Lane widths searched, metres: narrow urban lanes to wide motorway ones (a parking strip or a
    shoulder between two lines is often 5 m and more). Inside :data:`core.types.LANE_WIDTH_RANGE_M`."""
    half_width_m: float = 12.0
    """Lateral extent of the bird's-eye grid either side of the camera."""
    ahead_m: tuple[float, float] = (6.0, 30.0)
    """Nearest and farthest distance ahead sampled (near: below most bonnets; far: lines still a few
    pixels wide)."""
    lateral_step_m: float = 0.05
    """Grid cell across the road."""
    ahead_step_m: float = 0.25
    """Grid cell along the road."""
    line_max_width_m: float = 0.4
    """Widest bright ridge taken for a painted line (lines are 0.10-0.30 m)."""
    min_contrast: float = 10.0
    """Least ridge height, grey levels (0-255), over the local road surface."""
    noise_sigmas: float = 5.0
    """Least ridge height in robust standard deviations of the frame's top-hat over the road."""
    along_cells: int = 3
    """Grid rows averaged along the road before the ridge filter (odd)."""
    box_margin: float = 0.1
    """Vehicle boxes grown by this share of their size before masking."""
    max_yaw_deg: float = 6.0
    """Largest yaw of the camera to its lane searched, degrees."""
    max_curvature: float = 1.0 / 150.0
    """Largest curvature of the lane searched, 1/m."""
    max_fan: float = 0.0
    """Largest fan of the lines searched, 1/m: a pitch error of the road plane (radians over the
    camera height) spreads parallel lines by ``t0 fan b`` at distance b; 0.016 is about 1.5 degrees
    at 1.65 m. Off (0) by default: with one strong line in view a fan and a yaw look alike, and the
    search then bends the width (measured: 3.25 m for 3.66 m on a clip with true poses)."""
    min_open_rows: float = 0.2
    """Least share of the grid's rows a line's place is counted over (rows where it is in view and off
    every vehicle, when more)."""
    min_line_share: float = 0.06
    """Least mean share of the rows on which a line is found for it to count."""
    comb_tolerance_m: float = 0.3
    """Largest distance of a line from the fitted comb."""
    bottom_frac: float = 0.92
    """Image rows below this share of the height are not road (a dashcam's bonnet)."""

    def __post_init__(self) -> None:
        lo, hi = self.width_range_m
        if not LANE_WIDTH_RANGE_M[0] <= lo < hi <= LANE_WIDTH_RANGE_M[1]:
            raise ValueError(f"LaneConfig.width_range_m must lie in {LANE_WIDTH_RANGE_M} m")
        if not (0 < self.ahead_m[0] < self.ahead_m[1] and self.lateral_step_m > 0 and self.ahead_step_m > 0
                and self.half_width_m > hi and self.line_max_width_m > 2 * self.lateral_step_m):
            raise ValueError("LaneConfig: the grid must be positive and wider than a lane")


@dataclass(frozen=True)
class BirdsEye:
    """The road band of one frame on the bird's-eye grid (rows: distance ahead, columns: lateral t)."""

    grey: np.ndarray
    """(R, C) float32 luminance, 0-255."""
    valid: np.ndarray
    """(R, C) bool: cell inside the image, on the road band and off every vehicle box."""
    t: np.ndarray
    """(C,) float64 lateral offset of each column, metres (left positive, increasing)."""
    b: np.ndarray
    """(R,) float64 distance ahead of each row, metres (increasing)."""


def grid_axes(cfg: LaneConfig) -> tuple[np.ndarray, np.ndarray]:
    """(t, b): the grid's lateral offsets and distances ahead, metres."""
    n_t = round(2 * cfg.half_width_m / cfg.lateral_step_m) + 1
    n_b = round((cfg.ahead_m[1] - cfg.ahead_m[0]) / cfg.ahead_step_m) + 1
    return (np.linspace(-cfg.half_width_m, cfg.half_width_m, n_t),
            np.linspace(cfg.ahead_m[0], cfg.ahead_m[1], n_b))


def birdseye(image_rgb: np.ndarray, cam: CameraIntrinsics, plane: GroundPlane, boxes=(),
             cfg: LaneConfig = LaneConfig()) -> BirdsEye:
    """The frame's road band warped onto the bird's-eye grid of the camera's road frame on ``plane``
    (camera frame); ``boxes``: (4,) vehicle boxes x1, y1, x2, y2 (pixels) kept out."""
    t, b = grid_axes(cfg)
    pts = road_points_in_camera(plane, t[None, :], b[:, None])
    uv, z = project(cam, pts.reshape(-1, 3))
    uv = uv.reshape(len(b), len(t), 2)
    H, W = image_rgb.shape[:2]
    with np.errstate(invalid="ignore"):
        inside = ((uv[..., 0] >= 0) & (uv[..., 0] <= W - 1) & (uv[..., 1] >= 0)
                  & (uv[..., 1] <= cfg.bottom_frac * (H - 1)) & (z.reshape(uv.shape[:2]) > 0))
    maps = np.where(inside[..., None], uv, -1.0).astype(np.float32)
    grey = cv2.cvtColor(np.ascontiguousarray(image_rgb), cv2.COLOR_RGB2GRAY)
    bev = cv2.remap(grey, maps[..., 0], maps[..., 1], interpolation=cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0).astype(np.float32)
    free = np.ones((H, W), np.uint8)
    for x1, y1, x2, y2 in (np.asarray(bx, np.float64) for bx in boxes):
        gx, gy = cfg.box_margin * (x2 - x1), cfg.box_margin * (y2 - y1)
        free[max(0, int(y1 - gy)):max(0, int(np.ceil(y2 + gy)) + 1),
             max(0, int(x1 - gx)):max(0, int(np.ceil(x2 + gx)) + 1)] = 0
    off_box = cv2.remap(free, maps[..., 0], maps[..., 1], interpolation=cv2.INTER_NEAREST,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
    return BirdsEye(grey=bev, valid=inside & off_box, t=t, b=b)


def ridge_cells(bev: BirdsEye, cfg: LaneConfig = LaneConfig()) -> np.ndarray:
    """(R, C) bool: cells on a bright ridge narrower than ``line_max_width_m`` (a painted line), at
    least ``min_contrast`` and ``noise_sigmas`` robust deviations of the frame's top-hat above the
    road around it (a coarse asphalt makes ridges of its own)."""
    k = round(cfg.line_max_width_m / cfg.lateral_step_m) | 1
    element = np.ones((1, k), np.uint8)
    # Invalid cells are set to the row's road level, so a box or the image edge makes no ridge.
    level = np.array([np.median(r[v]) if v.any() else 0.0 for r, v in zip(bev.grey, bev.valid)], np.float32)
    grey = np.where(bev.valid, bev.grey, level[:, None]).astype(np.float32)
    # lines run along the road, the asphalt's grain does not: a short mean along it keeps the first
    grey = cv2.blur(grey, (1, cfg.along_cells))
    tophat = cv2.morphologyEx(grey, cv2.MORPH_TOPHAT, element)
    # an eroded validity keeps the cells whose whole element lies on valid road
    whole = cv2.erode(bev.valid.astype(np.uint8), np.ones((cfg.along_cells, k), np.uint8),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
    if not whole.any():
        return whole
    th = tophat[whole]
    med = float(np.median(th))
    spread = 1.4826 * float(np.median(np.abs(th - med)))
    return whole & (tophat >= max(cfg.min_contrast, med + cfg.noise_sigmas * spread))


def _search_grid(cfg: LaneConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The yaws (as tangents), curvatures (1/m) and fans (1/m) the line model is searched over."""
    yaws = np.tan(np.radians(np.arange(-cfg.max_yaw_deg, cfg.max_yaw_deg + 1e-9, 0.5)))
    curv = np.linspace(-cfg.max_curvature, cfg.max_curvature, 13)
    fans = np.linspace(-cfg.max_fan, cfg.max_fan, 17) if cfg.max_fan > 0 else np.zeros(1)
    return yaws, curv, fans


def line_profile(cells: np.ndarray, bev: BirdsEye, cfg: LaneConfig = LaneConfig()) -> np.ndarray:
    """(C,) float64 in [0, 1]: per lateral bin of ``bev.t``, the share of the rows where a line through
    that offset at the camera is in view with a ridge cell within one bin of it, for the sharpest line
    model (module docstring, step 3)."""
    rows, cols = np.nonzero(cells)
    n_t = len(bev.t)
    if len(rows) == 0:
        return np.zeros(n_t)
    step = bev.t[1] - bev.t[0]

    def bins(r: np.ndarray, c: np.ndarray, model: tuple[float, float, float]) -> np.ndarray:
        """The t0 bin of cells (rows r, columns c) on the line model (yaw tangent, curvature, fan)."""
        tan_yaw, k, fan = model
        b = bev.b[r]
        t0 = (bev.t[c] - b * tan_yaw - 0.5 * k * b * b) / (1.0 + fan * b)
        return np.round((t0 - bev.t[0]) / step).astype(np.int64)

    def sharpness(model: tuple[float, float, float]) -> float:
        idx = bins(rows, cols, model)
        hist = np.bincount(idx[(idx >= 0) & (idx < n_t)], minlength=n_t).astype(np.float64)
        return float(np.sum((hist[1:] + hist[:-1]) ** 2))  # pairs of bins: a line on a bin edge scores whole

    # one parameter at a time (yaw, fan, curvature, yaw again): they barely interact over 30 m
    yaws, curv, fans = _search_grid(cfg)
    best = (0.0, 0.0, 0.0)
    for axis, values in ((0, yaws), (2, fans), (1, curv), (0, yaws)):
        models = [tuple(float(v) if i == axis else best[i] for i in range(3)) for v in values]
        best = models[int(np.argmax([sharpness(m) for m in models]))]
    seen = _rows_per_bin(rows, bins(rows, cols, best), len(bev.b), n_t)
    # the rows on which the line's place was road in view: a line behind a vehicle in most rows but
    # found on all the others is a line (over at least min_open_rows of them, so a few specks are not)
    vrows, vcols = np.nonzero(bev.valid)
    open_rows = _rows_per_bin(vrows, bins(vrows, vcols, best), len(bev.b), n_t)
    return seen / np.maximum(open_rows, cfg.min_open_rows * len(bev.b))


def _rows_per_bin(rows: np.ndarray, idx: np.ndarray, n_rows: int, n_t: int) -> np.ndarray:
    """(n_t,) per lateral bin, the rows with a cell of ``rows``, ``idx`` within one bin of it."""
    keep = (idx >= 0) & (idx < n_t)
    occ = np.zeros((n_rows, n_t + 2), bool)
    occ[rows[keep], idx[keep] + 1] = True
    return (occ[:, :-2] | occ[:, 1:-1] | occ[:, 2:]).sum(axis=0).astype(np.float64)


class LaneAccumulator:
    """Lane evidence over the frames of a video; :meth:`estimate` at the end."""

    def __init__(self, cfg: LaneConfig = LaneConfig()) -> None:
        self.cfg = cfg
        self.t, _ = grid_axes(cfg)
        self.profiles: list[np.ndarray] = []
        """(C,) float32 line profile of every examined frame."""

    def add(self, image_rgb: np.ndarray, cam: CameraIntrinsics, plane: GroundPlane, boxes=()) -> np.ndarray:
        """Examine one frame (its road plane in the camera frame, its vehicle boxes); returns its
        line profile."""
        bev = birdseye(image_rgb, cam, plane, boxes, self.cfg)
        prof = line_profile(ridge_cells(bev, self.cfg), bev, self.cfg)
        self.profiles.append(prof.astype(np.float32))
        return prof

    def estimate(self) -> LaneEstimate | None:
        """The lanes seen (None: fewer than two lines a lane width apart)."""
        return estimate_lanes(np.asarray(self.profiles, np.float64).reshape(-1, len(self.t)), self.t, self.cfg)


def _width_from_autocorrelation(profiles: np.ndarray, step: float, width_range: tuple[float, float]) -> float | None:
    """The lag (metres, in ``width_range``) of the peak of the summed autocorrelations."""
    n = profiles.shape[1]
    spec = np.fft.rfft(profiles, 2 * n, axis=1)
    ac = np.fft.irfft(np.sum(np.abs(spec) ** 2, axis=0), 2 * n)[:n]
    lo, hi = (int(np.ceil(width_range[0] / step)), int(width_range[1] / step))
    if hi >= n - 1 or ac[lo:hi + 1].max() <= 0:
        return None
    i = lo + int(np.argmax(ac[lo:hi + 1]))
    a, c, e = ac[i - 1], ac[i], ac[i + 1]
    den = a - 2 * c + e
    return float((i + (0.5 * (a - e) / den if den < 0 else 0.0)) * step)


def _peaks(profile: np.ndarray, t: np.ndarray, min_share: float, min_gap_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(offsets, heights) of the profile's local maxima of at least ``min_share``, strongest first
    kept where no stronger one lies within ``min_gap_m`` (offsets refined by a parabola)."""
    p = profile
    cand = np.flatnonzero((p[1:-1] >= p[:-2]) & (p[1:-1] > p[2:]) & (p[1:-1] >= min_share)) + 1
    cand = cand[np.argsort(-p[cand])]
    kept: list[int] = []
    for i in cand:
        if all(abs(t[i] - t[j]) >= min_gap_m for j in kept):
            kept.append(int(i))
    kept.sort()
    step = t[1] - t[0]
    offs = []
    for i in kept:
        den = p[i - 1] - 2 * p[i] + p[i + 1]
        offs.append(t[i] + (0.5 * (p[i - 1] - p[i + 1]) / den * step if den < 0 else 0.0))
    return np.asarray(offs, np.float64), p[kept].astype(np.float64)


def fit_comb(offsets: np.ndarray, weights: np.ndarray, width: float, tol: float, phase: float | None = None,
             rounds: int = 3):
    """(width, phase, inlier mask) of the comb ``phase + k width`` fitted to line ``offsets`` by
    weighted least squares over the lines within ``tol`` of it, from ``width`` and ``phase`` (None:
    the weighted circular mean of the offsets); None where fewer than two lines at two different k fit."""
    if phase is None:
        phase = width / (2 * np.pi) * np.angle(np.sum(weights * np.exp(2j * np.pi * offsets / width)))
    inl = np.zeros(len(offsets), bool)
    for _ in range(rounds):
        k = np.round((offsets - phase) / width)
        inl = np.abs(offsets - phase - k * width) <= tol
        if len(np.unique(k[inl])) < 2:
            return None
        A = np.stack([np.ones(int(inl.sum())), k[inl]], axis=1) * np.sqrt(weights[inl])[:, None]
        phase, width = np.linalg.lstsq(A, offsets[inl] * np.sqrt(weights[inl]), rcond=None)[0]
    return float(width), float(phase), inl


def camera_lane_pair(offsets: np.ndarray, weights: np.ndarray, width_range: tuple[float, float]):
    """(t_right, t_left): the pair of lines either side of the camera a lane width apart whose weaker
    line is strongest (the camera's own lane: the nearest, sharpest lines, in view in every frame);
    None where there is no such pair."""
    best, best_w = None, 0.0
    for i in np.flatnonzero(offsets < 0):
        for j in np.flatnonzero(offsets > 0):
            w = min(weights[i], weights[j])
            if width_range[0] <= offsets[j] - offsets[i] <= width_range[1] and w > best_w:
                best, best_w = (float(offsets[i]), float(offsets[j])), w
    return best


def estimate_lanes(profiles: np.ndarray, t: np.ndarray, cfg: LaneConfig = LaneConfig()) -> LaneEstimate | None:
    """The lanes of the frames' line ``profiles`` (F, C) over lateral offsets ``t`` (module docstring)."""
    lo, hi = cfg.width_range_m
    if len(profiles) == 0:
        return None
    offs, heights = _peaks(profiles.mean(axis=0), t, cfg.min_line_share, 0.5 * lo)
    if len(offs) < 2:
        return None
    pair = camera_lane_pair(offs, heights, cfg.width_range_m)
    if pair is not None:
        width, phase = pair[1] - pair[0], pair[0]
    else:
        width, phase = _width_from_autocorrelation(profiles, float(t[1] - t[0]), cfg.width_range_m), None
        if width is None:
            return None
    fit = fit_comb(offs, heights, width, cfg.comb_tolerance_m, phase)
    if fit is None or not lo <= fit[0] <= hi:
        return None
    width, phase, inl = fit
    run = _contiguous(np.round((offs - phase) / width).astype(int), inl, int(np.floor(-phase / width)))
    # without the camera's own lane, two lines are too little to tell a lane from a shoulder or a bay
    if run.sum() < (2 if pair is not None else 3):
        return None
    refit = fit_comb(offs[run], heights[run], width, cfg.comb_tolerance_m, phase)
    if refit is None or not lo <= refit[0] <= hi:
        return None
    return _estimate(profiles, t, offs, heights, run, refit[:2], cfg)


def _estimate(profiles, t, offs, heights, inl, comb: tuple[float, float], cfg: LaneConfig) -> LaneEstimate:
    """The estimate of the lines ``offs[inl]`` on the fitted ``comb`` (width, phase)."""
    width, phase = comb
    k_lines = np.round((offs[inl] - phase) / width).astype(int)
    k_cam = int(np.floor(-phase / width))  # the camera's lane lies between lines k_cam and k_cam + 1
    good = _frames_with_lines(profiles, t, offs[inl], cfg)
    explained = float(heights[inl].sum() / heights.sum())
    return LaneEstimate(
        width_m=width, line_offsets_m=offs[inl], line_support=heights[inl],
        lanes_left=max(0, int(k_lines.max()) - (k_cam + 1)), lanes_right=max(0, k_cam - int(k_lines.min())),
        camera_lane_m=(phase + k_cam * width, phase + (k_cam + 1) * width), frames=len(profiles),
        frames_with_lines=good, confidence=float(np.clip(good / len(profiles) * explained, 0.0, 1.0)))


def _contiguous(k: np.ndarray, inliers: np.ndarray, k_cam: int) -> np.ndarray:
    """Mask of the inlier lines on an unbroken run of comb positions ``k`` through the camera's lane
    (lines ``k_cam``, ``k_cam + 1``): a line beyond a missing one is a kerb, a building's base or a
    parking bay's edge at a lane-like distance more often than a lane line."""
    present = set(k[inliers].tolist())
    keep = set()
    for start, stepk in ((k_cam, -1), (k_cam + 1, 1)):
        j = start
        if j not in present:  # one of the camera lane's lines unseen (a vehicle ahead): begin past it
            j += stepk
        while j in present:
            keep.add(j)
            j += stepk
    return inliers & np.isin(k, sorted(keep))


def _frames_with_lines(profiles: np.ndarray, t: np.ndarray, lines: np.ndarray, cfg: LaneConfig) -> int:
    """Frames whose own profile reaches ``min_line_share`` within ``comb_tolerance_m / 2`` of at least
    two of ``lines``."""
    near = np.abs(t[None, :] - lines[:, None]) <= 0.5 * cfg.comb_tolerance_m  # (L, C)
    seen = np.stack([(profiles[:, m].max(axis=1) if m.any() else np.zeros(len(profiles))) for m in near], axis=1)
    return int(np.sum(np.sum(seen >= cfg.min_line_share, axis=1) >= 2))
