"""The peer benchmark of the tracker: KITTI tracking val with PointRCNN car detections, scored with
TrackEval's KITTI 2D-box protocol (:mod:`benchmarks.tracking.trackeval_kitti`), as AB3DMOT and others report it.

The detections are tracked as the peers track them: in each frame's camera frame, without ego-motion
(the camera frame stands in for the world frame, so parked cars appear to move while the car drives).
The camera frame is only turned Z up (:data:`core.geometry.R_WORLD_FROM_CAM_LEVEL`), the frame the
tracker works in. The result's 2D boxes are the tracked 3D boxes projected with the sequence's full
P2 (intrinsics and the translation of camera 2 from the reference camera) and clipped to the image.

Detection files (AB3DMOT's ``pointrcnn_Car_val/SEQ.txt``), one detection per line, comma separated::

    frame, type (2 = car), x1, y1, x2, y2, score, h, w, l, x, y, z, ry, alpha

``x y z`` the bottom centre in the rectified camera-2 frame (metres), ``score`` the detector's logit.
Without KITTI calib files P2 is estimated per sequence from the detections themselves: their 2D boxes
are their 3D boxes projected with P2 (clipped at the image border), so the unclipped ones give P2 by
linear least squares, exact to about 0.01 px on these files.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.fsio import read_input_text
from core.geometry import (
    R_WORLD_FROM_CAM_LEVEL,
    T_cam_from_vehicle_to_kitti,
    kitti_box_to_T_cam_from_vehicle,
)
from perceive.formats.kitti_tracking import KittiTrackingRow, box_corners_vehicle, write_kitti_tracking
from tracking.config import TrackerConfig
from tracking.finalize import finalize
from tracking.tracker import Tracker
from tracking.types import TrackObservation

DET_COLUMNS = 15
T_WORLD_FROM_CAM = np.eye(4)
T_WORLD_FROM_CAM[:3, :3] = R_WORLD_FROM_CAM_LEVEL
"""(4, 4) the tracker's frame: the camera frame turned Z up (x forward, y left), same origin."""
T_CAM_FROM_WORLD = np.linalg.inv(T_WORLD_FROM_CAM)
MAX_P2_RESIDUAL_PX = 1.0
"""An estimated P2 whose RMS box-edge error exceeds this is refused (give calib files instead)."""


@dataclass(frozen=True)
class SequenceDetections:
    """One sequence's detections."""

    name: str
    n_frames: int
    rows: np.ndarray
    """(N, 15) float64 detection rows (columns as in the module docstring), sorted by frame."""

    def frame(self, f: int) -> np.ndarray:
        lo, hi = np.searchsorted(self.rows[:, 0], [f, f + 1])
        return self.rows[lo:hi]


@dataclass(frozen=True)
class Projection:
    """How a sequence's camera-frame boxes become image boxes."""

    P2: np.ndarray
    """(3, 4) float64 projection of the rectified camera-2 frame to pixels."""
    width: int
    """Image width, pixels (boxes are clipped to [0, width - 1])."""
    height: int
    residual_px: float
    """RMS box-edge error of P2 on the unclipped detections, pixels (0 where read from calib)."""
    estimated: bool


def read_detections(path: str | os.PathLike, name: str, n_frames: int) -> SequenceDetections:
    """The detections of one sequence; frames at or past ``n_frames`` are an error."""
    p = Path(path)
    text = read_input_text(p, missing=f"no detection file for sequence {name}")
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        f = line.replace(",", " ").split()
        if len(f) != DET_COLUMNS:
            raise InputError(f"{p}:{n}: expected {DET_COLUMNS} comma-separated fields (frame, type, x1, y1, x2, "
                             f"y2, score, h, w, l, x, y, z, ry, alpha), found {len(f)}")
        try:
            v = [float(x) for x in f]
        except ValueError:
            raise InputError(f"{p}:{n}: not a number in {line.strip()!r}") from None
        if not np.all(np.isfinite(v)):
            raise InputError(f"{p}:{n}: non-finite number in {line.strip()!r}")
        if not (v[0] == int(v[0]) and 0 <= v[0] < n_frames):
            raise InputError(f"{p}:{n}: frame {f[0]} is outside the sequence's {n_frames} frames")
        if min(v[7:10]) <= 0:
            raise InputError(f"{p}:{n}: box dimensions must be positive")
        rows.append(v)
    a = np.array(rows, dtype=np.float64).reshape(-1, DET_COLUMNS)
    return SequenceDetections(name, int(n_frames), a[np.argsort(a[:, 0], kind="stable")])


def read_calib_P2(path: str | os.PathLike) -> np.ndarray:
    """(3, 4) P2 of a KITTI calib file (a line ``P2: 12 numbers``; ``P2`` without colon as in tracking)."""
    p = Path(path)
    lines = read_input_text(p, missing="no such calib file").splitlines()
    for line in lines:
        f = line.replace(":", " ").split()
        if f and f[0] == "P2":
            try:
                P = np.array([float(x) for x in f[1:13]]).reshape(3, 4)
            except ValueError:
                break
            if np.all(np.isfinite(P)) and len(f) >= 13:
                return P
            break
    raise InputError(f"{p}: no line 'P2: 12 numbers'")


def box_corners_cam(rows: np.ndarray) -> np.ndarray:
    """(N, 8, 3) corners of KITTI boxes (rows with h w l x y z ry in columns 7..13) in the camera frame."""
    h, w, l, x, y, z, ry = (rows[:, k] for k in range(7, 14))
    cx = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * 0.5
    cz = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * 0.5
    cy = np.array([0, 0, 0, 0, -1, -1, -1, -1])
    px, py, pz = l[:, None] * cx, h[:, None] * cy, w[:, None] * cz
    c, s = np.cos(ry)[:, None], np.sin(ry)[:, None]
    return np.stack([c * px + s * pz + x[:, None], py + y[:, None], -s * px + c * pz + z[:, None]], axis=2)


def project_boxes(P2: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """(N, 4) x1 y1 x2 y2 of the projections of (N, 8, 3) camera-frame corners (all in front)."""
    h = corners @ P2[:, :3].T + P2[:, 3]
    uv = h[..., :2] / h[..., 2:3]
    return np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)


def estimate_projection(dets: SequenceDetections, P2: np.ndarray | None = None) -> Projection:
    """P2 (unless given) and the image size of a sequence from its detections (see the module docstring)."""
    rows = dets.rows
    if not len(rows):
        if P2 is None:
            raise InputError(f"sequence {dets.name}: no detections to estimate P2 from; give calib files")
        return Projection(np.asarray(P2, np.float64), 1242, 375, 0.0, False)
    # clipped boxes touch the border, so the largest corner seen is the last pixel of the image
    width, height = int(np.ceil(rows[:, 4].max())) + 1, int(np.ceil(rows[:, 5].max())) + 1
    if P2 is not None:
        return Projection(np.asarray(P2, np.float64), width, height, 0.0, False)
    C = box_corners_cam(rows)
    box = rows[:, 2:6]
    inside = ((box[:, 0] > 1) & (box[:, 1] > 1) & (box[:, 2] < width - 2) & (box[:, 3] < height - 2)
              & np.all(C[:, :, 2] > 1.0, axis=1))
    if inside.sum() < 10:
        raise InputError(f"sequence {dets.name}: too few unclipped detections to estimate P2; give calib files")
    C, box = C[inside], box[inside]
    P = np.array([[700.0, 0, width / 2, 0], [0, 700.0, height / 2, 0], [0, 0, 1, 0]])
    idx = np.arange(len(C))
    for _ in range(5):
        # the extreme corners under the current P; u (z + p23) = fx x + cx z + p03 is linear in P
        h = C @ P[:, :3].T + P[:, 3]
        uv = h[..., :2] / h[..., 2:3]
        ext = [uv[:, :, 0].argmin(1), uv[:, :, 1].argmin(1), uv[:, :, 0].argmax(1), uv[:, :, 1].argmax(1)]
        A, b = [], []
        for k, e in enumerate(ext):
            X = C[idx, e]
            m = box[:, k]
            zero = np.zeros(len(X))
            if k % 2 == 0:  # u: fx, cx, p03, p23
                A.append(np.stack([X[:, 0], X[:, 2], np.ones(len(X)), zero, zero, zero, -m], 1))
            else:           # v: fy, cy, p13, p23
                A.append(np.stack([zero, zero, zero, X[:, 1], X[:, 2], np.ones(len(X)), -m], 1))
            b.append(m * X[:, 2])
        sol = np.linalg.lstsq(np.concatenate(A), np.concatenate(b), rcond=None)[0]
        fx, cx, p03, fy, cy, p13, p23 = sol
        P = np.array([[fx, 0, cx, p03], [0, fy, cy, p13], [0, 0, 1, p23]])
    res = float(np.sqrt(np.mean((project_boxes(P, C) - box) ** 2)))
    if res > MAX_P2_RESIDUAL_PX:
        raise InputError(f"sequence {dets.name}: the detections' 2D boxes are not projections of their 3D boxes "
                         f"(P2 fit error {res:.1f} px); give calib files")
    return Projection(P, width, height, res, True)


def observations(rows: np.ndarray) -> list[TrackObservation]:
    """The tracker's input from one frame's detection rows (payload = row index)."""
    out = []
    for i, r in enumerate(rows):
        T_cv = kitti_box_to_T_cam_from_vehicle(r[10:13], float(r[13]))
        out.append(TrackObservation(
            T_world_from_vehicle=T_WORLD_FROM_CAM @ T_cv, confidence=float(1.0 / (1.0 + np.exp(-r[6]))),
            box_xyxy=r[2:6], dimensions_lwh=np.array([r[9], r[8], r[7]]), payload=i, camera_xyz=np.zeros(3)))
    return out


def track_sequence(dets: SequenceDetections, config: TrackerConfig, proj: Projection,
                   fps: float = 10.0) -> list[KittiTrackingRow]:
    """Track one sequence and return its KITTI result rows (states in front of the camera and in view)."""
    from benchmarks.tracking.scenario import box_mesh

    tr = Tracker(config)
    for f in range(dets.n_frames):
        tr.update(observations(dets.frame(f)), f, f / fps)
    tracks = finalize(tr, box_mesh)
    rows = []
    for t in tracks:
        l, w, h = (float(x) for x in t.dimensions_lwh)
        corners_v = box_corners_vehicle(t.dimensions_lwh)
        for k, f in enumerate(t.frame_indices):
            q = t.quaternions_xyzw[k]
            yaw = 2.0 * np.arctan2(q[2], q[3])
            c, s = np.cos(yaw), np.sin(yaw)
            T_wv = np.eye(4)
            T_wv[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
            T_wv[:3, 3] = t.translations[k]
            T_cv = T_CAM_FROM_WORLD @ T_wv
            pts = corners_v @ T_cv[:3, :3].T + T_cv[:3, 3]
            if np.any(pts[:, 2] < 0.1):
                continue
            raw = project_boxes(proj.P2, pts[None])[0]
            box = np.clip(raw, 0, [proj.width - 1, proj.height - 1] * 2)
            if box[2] <= box[0] or box[3] <= box[1]:
                continue
            loc, ry = T_cam_from_vehicle_to_kitti(T_cv)
            alpha = float((ry - np.arctan2(loc[0], loc[2]) + np.pi) % (2 * np.pi) - np.pi)
            rows.append(KittiTrackingRow(frame=int(f), track_id=t.track_id, type="Car", truncated=0.0, occluded=0,
                                         alpha=alpha, bbox_xyxy=box, dims_hwl=np.array([h, w, l]), location=loc,
                                         rotation_y=ry, score=t.confidence))
    return rows


TrackFn = Callable[[SequenceDetections, Projection], list[KittiTrackingRow]]
"""``track_fn(detections, projection) -> result rows`` of one sequence."""


def permo_tracker(config: TrackerConfig) -> TrackFn:
    """This project's tracker with ``config``."""
    return lambda dets, proj: track_sequence(dets, config, proj)


@dataclass(frozen=True)
class BenchmarkRun:
    """Result rows of a tracker on every sequence of a seqmap, and its speed."""

    sequences: tuple[str, ...]
    frames: int
    tracker_seconds: float
    """CPU time of this process spent tracking (association, filtering, smoothing, output boxes; no
    file I/O), seconds. CPU time rather than wall time: on a shared machine the wall time mostly
    measures the other processes (the tracker is single-threaded, so on an idle core they agree)."""
    tracker_wall_seconds: float
    """Wall-clock time of the same work, seconds."""
    max_p2_residual_px: float
    p2_estimated: bool
    rows: dict[str, list[KittiTrackingRow]]
    """Sequence -> every result row the tracker gave (before ``output_filter``: the 3D protocol's
    confidence sweep ranks them all)."""

    @property
    def fps(self) -> float:
        """Frames per CPU second of the tracker."""
        return self.frames / max(self.tracker_seconds, 1e-9)

    @property
    def fps_wall(self) -> float:
        return self.frames / max(self.tracker_wall_seconds, 1e-9)


def load_sequences(det_dir: str | os.PathLike, seqmap: list[tuple[str, int]],
                   calib_dir: str | os.PathLike | None = None) -> list[tuple[SequenceDetections, Projection]]:
    """Read and check every sequence's detections (and P2) before any is tracked."""
    loaded = []
    for seq, n in seqmap:
        dets = read_detections(Path(det_dir) / f"{seq}.txt", seq, n)
        P2 = None if calib_dir is None else read_calib_P2(Path(calib_dir) / f"{seq}.txt")
        loaded.append((dets, estimate_projection(dets, P2)))
    return loaded


def run_sequences(loaded: list[tuple[SequenceDetections, Projection]], track_fn: TrackFn,
                  out_dir: str | os.PathLike,
                  output_filter: Callable[[list[KittiTrackingRow]], list[KittiTrackingRow]] | None = None,
                  timing_repeats: int = 3) -> BenchmarkRun:
    """Track every loaded sequence and write ``out_dir/SEQ.txt`` (the rows ``output_filter`` keeps).

    Each sequence is tracked ``timing_repeats`` times and the fastest run's CPU and wall time count:
    a tracker takes a few milliseconds a frame, so one run's time is mostly the machine's jitter (two
    single runs on the idle development machine differed by a factor of 2). The rows are the first
    run's (the trackers are deterministic)."""
    if timing_repeats < 1:
        raise ValueError("timing_repeats must be at least 1")
    cpu, wall, frames, rows_by_seq = 0.0, 0.0, 0, {}
    for dets, proj in loaded:
        best_cpu = best_wall = math.inf
        for k in range(timing_repeats):
            c0, t0 = time.process_time(), time.perf_counter()
            rows = track_fn(dets, proj)
            best_cpu = min(best_cpu, time.process_time() - c0)
            best_wall = min(best_wall, time.perf_counter() - t0)
            if k == 0:
                rows_by_seq[dets.name] = rows
        cpu += best_cpu
        wall += best_wall
        frames += dets.n_frames
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for seq, rows in rows_by_seq.items():
        write_kitti_tracking(out_dir / f"{seq}.txt", rows if output_filter is None else output_filter(rows))
    return BenchmarkRun(tuple(d.name for d, _ in loaded), frames, cpu, wall,
                        max(p.residual_px for _, p in loaded), any(p.estimated for _, p in loaded), rows_by_seq)
