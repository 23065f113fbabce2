"""The peer baseline of the KITTI tracking benchmark: AB3DMOT (Weng et al., "3D Multi-Object
Tracking: A Baseline and New Evaluation Metrics", IROS 2020), re-implemented from its paper and its
published KITTI settings so that it runs side by side with this project's tracker on the same
detections, in the same process and the same scorers.

The recipe (AB3DMOT v2, KITTI, PointRCNN, class Car):

- state ``x, y, z, theta, l, w, h, vx, vy, vz`` in the camera frame (KITTI box, bottom centre),
  constant velocity per frame (dt = 1 frame); initial covariance 10 I with 1e4 on the velocities,
  process noise I with 0.01 on the velocities, measurement noise I;
- orientation correction: before an update the state's theta is turned by pi where it is more than
  90 degrees from the detection's;
- association: 3D GIoU of each detection with each predicted box, Hungarian assignment
  (:func:`scipy.optimize.linear_sum_assignment`), pairs under GIoU -0.2 rejected;
- a track is reported while it has at least 3 hits (or in the sequence's first 3 frames) and missed
  fewer than 2 frames, and dies after 2 misses; every detection that matched nothing starts a track;
- reported per frame: the filtered 3D box, the 2D box and score of the track's last detection;
- for the KITTI 2D protocol, tracks whose mean reported score is under 3.240738 are removed
  (AB3DMOT's ``trk_conf_threshold.py`` for PointRCNN cars); the 3D protocol (sAMOTA) sweeps the
  threshold itself and gets every track.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from core.geometry import kitti_box3d_iou

SCORE_THRESHOLD = 3.240738
"""AB3DMOT's published threshold on the mean track score of PointRCNN cars on KITTI (its
``get_threshold``: the operating point of the highest MOTA on the val split)."""
GIOU_THRESHOLD = -0.2
MIN_HITS = 3
MAX_AGE = 2


def _wrap(a: float) -> float:
    """Angle in [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


_F = np.eye(10)
_F[0, 7] = _F[1, 8] = _F[2, 9] = 1.0
_Q = np.eye(10)
_Q[7:, 7:] *= 0.01
_H = np.eye(7, 10)
_R = np.eye(7)


@dataclass
class _Track:
    x: np.ndarray
    P: np.ndarray
    track_id: int
    row: np.ndarray
    """(15,) the last matched detection row (2D box in columns 2..5, score in 6)."""
    hits: int = 1
    time_since_update: int = 0

    def box(self) -> np.ndarray:
        """(7,) h w l x y z ry of the current state."""
        x = self.x
        return np.array([x[6], x[5], x[4], x[0], x[1], x[2], x[3]])


@dataclass
class AB3DMOT:
    """AB3DMOT's tracker for one sequence: ``update(detection rows) -> reported rows``."""

    frame_count: int = 0
    tracks: list[_Track] = field(default_factory=list)
    next_id: int = 1

    def update(self, rows: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """One frame: ``rows`` (N, 15) detection rows of the benchmark's files; returns
        (track id, (7,) h w l x y z ry box, (15,) last matched detection row) per reported track."""
        self.frame_count += 1
        for t in self.tracks:
            t.x = _F @ t.x
            t.P = _F @ t.P @ _F.T + _Q
            t.x[3] = _wrap(t.x[3])
            t.time_since_update += 1
        dets = np.asarray(rows, dtype=np.float64).reshape(-1, 15)
        boxes = dets[:, 7:14]  # h w l x y z ry
        matches, unmatched = self._associate(boxes)
        for d, ti in matches:
            self._update(self.tracks[ti], boxes[d], dets[d])
        for d in unmatched:
            h, w, l, x, y, z, ry = boxes[d]
            P = np.eye(10) * 10.0
            P[7:, 7:] *= 1000.0
            self.tracks.append(_Track(np.array([x, y, z, ry, l, w, h, 0, 0, 0]), P, self.next_id, dets[d]))
            self.next_id += 1
        out = [(t.track_id, t.box(), t.row) for t in self.tracks
               if t.time_since_update < MAX_AGE and (t.hits >= MIN_HITS or self.frame_count <= MIN_HITS)]
        self.tracks = [t for t in self.tracks if t.time_since_update < MAX_AGE]
        return out

    def _associate(self, boxes: np.ndarray) -> tuple[list[tuple[int, int]], list[int]]:
        if not self.tracks or not len(boxes):
            return [], list(range(len(boxes)))
        pred = [t.box() for t in self.tracks]
        aff = np.array([[kitti_box3d_iou(b, p)[1] for p in pred] for b in boxes])
        rows, cols = linear_sum_assignment(-aff)
        matches = [(int(r), int(c)) for r, c in zip(rows, cols) if aff[r, c] >= GIOU_THRESHOLD]
        used = {r for r, _ in matches}
        return matches, [d for d in range(len(boxes)) if d not in used]

    @staticmethod
    def _update(t: _Track, box: np.ndarray, row: np.ndarray) -> None:
        h, w, l, x, y, z, ry = box
        d = abs(_wrap(ry - t.x[3]))
        if np.pi / 2 < d < 3 * np.pi / 2:
            t.x[3] = _wrap(t.x[3] + np.pi)
        z_meas = np.array([x, y, z, ry, l, w, h])
        # the measured theta on the state's branch, so the innovation is the small angle
        z_meas[3] = t.x[3] + _wrap(ry - t.x[3])
        S = _H @ t.P @ _H.T + _R
        K = np.linalg.solve(S, _H @ t.P).T
        t.x = t.x + K @ (z_meas - _H @ t.x)
        t.P = (np.eye(10) - K @ _H) @ t.P
        t.x[3] = _wrap(t.x[3])
        t.hits += 1
        t.time_since_update = 0
        t.row = row


def track_sequence(dets) -> list:
    """AB3DMOT on one :class:`benchmarks.tracking.kitti_benchmark.SequenceDetections`: KITTI result
    rows, each with the score of its track's last detection (logit, as the detection files)."""
    from perceive.formats.kitti_tracking import KittiTrackingRow

    tr, out = AB3DMOT(), []
    for f in range(dets.n_frames):
        for tid, (h, w, l, x, y, z, ry), row in tr.update(dets.frame(f)):
            out.append(KittiTrackingRow(
                frame=f, track_id=tid, type="Car", truncated=0.0, occluded=0, alpha=float(row[14]),
                bbox_xyxy=row[2:6], dims_hwl=np.array([h, w, l]), location=np.array([x, y, z]),
                rotation_y=float(ry), score=float(row[6])))
    return out


def threshold_mean_score(rows: list, threshold: float = SCORE_THRESHOLD) -> list:
    """``rows`` without the tracks whose mean row score is under ``threshold`` (AB3DMOT's
    post-processing for the single operating point of the 2D protocol)."""
    scores: dict[int, list[float]] = {}
    for r in rows:
        scores.setdefault(r.track_id, []).append(r.score)
    keep = {k for k, v in scores.items() if np.mean(v) >= threshold}
    return [r for r in rows if r.track_id in keep]
