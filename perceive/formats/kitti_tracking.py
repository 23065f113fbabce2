"""KITTI tracking label files (one object per line), read and written at the I/O edge.

Line format (KITTI tracking devkit)::

    frame track_id type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]

``x y z`` is the bottom centre of the 3D box in the rectified camera frame of that frame (metres),
``rotation_y`` the yaw about camera y; ``track_id`` -1 (with type DontCare) marks ignore regions.
Also: a camera-pose file with one 3x4 ``T_world_from_cam`` per line (12 numbers, row major, as
KITTI odometry ``poses/NN.txt``), and conversion of :class:`core.types.Track` objects to rows.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.camera import project
from core.errors import InputError
from core.fsio import read_input_text, write_text_atomic
from core.geometry import (
    T_cam_from_vehicle_to_kitti,
    invert_T,
    kitti_box_to_T_cam_from_vehicle,
    make_T,
    matrix_from_quat,
)
from core.types import CameraIntrinsics, Track, _freeze_fields
from core.vehicle_class import KITTI_CLASS, body_type_class


@dataclass(frozen=True)
class KittiTrackingRow:
    """One line of a KITTI tracking label or result file."""

    frame: int
    track_id: int
    type: str
    truncated: float
    occluded: int
    alpha: float
    bbox_xyxy: np.ndarray
    """(4,) float64 2D box, pixels (-1 where unknown)."""
    dims_hwl: np.ndarray
    """(3,) float64 height, width, length, metres."""
    location: np.ndarray
    """(3,) float64 bottom centre in the camera frame, metres."""
    rotation_y: float
    score: float | None = None

    def __post_init__(self) -> None:
        _freeze_fields(self, {"bbox_xyxy": np.float64, "dims_hwl": np.float64, "location": np.float64})

    @property
    def has_box(self) -> bool:
        return bool(np.all(self.bbox_xyxy >= 0) and self.bbox_xyxy[2] > self.bbox_xyxy[0])

    def to_line(self) -> str:
        v = [f"{self.frame}", f"{self.track_id}", self.type, f"{self.truncated:.6g}", f"{self.occluded}",
             f"{self.alpha:.6f}", *(f"{x:.2f}" for x in self.bbox_xyxy), *(f"{x:.4f}" for x in self.dims_hwl),
             *(f"{x:.4f}" for x in self.location), f"{self.rotation_y:.6f}"]
        if self.score is not None:
            v.append(f"{self.score:.6f}")
        return " ".join(v)


def parse_line(line: str, where: str = "") -> KittiTrackingRow:
    """One tracking row: ``frame track_id`` followed by a KITTI object line (parsed by the object reader)."""
    from perceive.formats.kitti import parse_line as parse_object_line

    f = line.split()
    if len(f) not in (17, 18):
        raise InputError(f"{where}: expected 17 or 18 fields (frame id type trunc occ alpha x1 y1 x2 y2 "
                         f"h w l x y z ry [score]), found {len(f)}")
    try:
        frame, track_id = int(f[0]), int(f[1])
    except ValueError:
        raise InputError(f"{where}: frame and track id must be integers in {line.strip()!r}") from None
    o = parse_object_line(" ".join(f[2:]), where)
    return KittiTrackingRow(frame=frame, track_id=track_id, type=o.type, truncated=o.truncated, occluded=o.occluded,
                            alpha=o.alpha, bbox_xyxy=np.array(o.bbox), dims_hwl=np.array(o.dimensions),
                            location=np.array(o.location), rotation_y=o.rotation_y, score=o.score)


def read_kitti_tracking(path: str | os.PathLike) -> list[KittiTrackingRow]:
    """All rows of a KITTI tracking file (blank lines skipped)."""
    p = Path(path)
    text = read_input_text(p)
    return [parse_line(line, f"{p}:{n}") for n, line in enumerate(text.splitlines(), 1) if line.strip()]


def write_kitti_tracking(path: str | os.PathLike, rows: Iterable[KittiTrackingRow]) -> Path:
    """Write rows (sorted by frame, then track ID) atomically."""
    rows = sorted(rows, key=lambda r: (r.frame, r.track_id))
    return write_text_atomic(path, "".join(r.to_line() + "\n" for r in rows))


def read_poses(path: str | os.PathLike) -> np.ndarray:
    """(N, 4, 4) camera poses ``T_world_from_cam``, one 3x4 row-major matrix per line (frame = line)."""
    p = Path(path)
    try:
        lines = [ln for ln in p.read_text(encoding="utf-8").splitlines() if ln.strip()]
        vals = np.array([[float(x) for x in ln.split()] for ln in lines], dtype=np.float64)
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise InputError(f"{p}: not a pose file of 12 numbers per line ({e})") from None
    if vals.ndim != 2 or vals.shape[1] != 12:
        raise InputError(f"{p}: expected 12 numbers per line (a 3x4 T_world_from_cam)")
    T = np.tile(np.eye(4), (len(vals), 1, 1))
    T[:, :3, :] = vals.reshape(-1, 3, 4)
    return T


def write_poses(path: str | os.PathLike, T_world_from_cam: np.ndarray) -> Path:
    T = np.asarray(T_world_from_cam, dtype=np.float64).reshape(-1, 4, 4)
    return write_text_atomic(path, "".join(" ".join(f"{v:.9g}" for v in t[:3, :].reshape(-1)) + "\n" for t in T))


def box_corners_vehicle(dims_lwh: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the 3D box in the vehicle frame (origin at the bottom centre)."""
    l, w, h = (float(x) for x in dims_lwh)
    xs, ys, zs = np.meshgrid([-l / 2, l / 2], [-w / 2, w / 2], [0.0, h], indexing="ij")
    return np.stack([xs.ravel(), ys.ravel(), zs.ravel()], axis=1)


def pose_row(frame: int, track_id: int, T_cam_from_vehicle: np.ndarray, dims_lwh: np.ndarray, kitti_type: str,
             camera: CameraIntrinsics | None = None, score: float | None = None) -> KittiTrackingRow:
    """A row from a vehicle pose in the camera frame; the 2D box is the clipped projection of the 3D
    box when ``camera`` is given (else -1)."""
    loc, ry = T_cam_from_vehicle_to_kitti(T_cam_from_vehicle)
    box = np.full(4, -1.0)
    trunc = 0.0
    if camera is not None:
        pts = box_corners_vehicle(dims_lwh) @ T_cam_from_vehicle[:3, :3].T + T_cam_from_vehicle[:3, 3]
        if np.all(pts[:, 2] > 0.1):
            uv, _ = project(camera, pts)
            raw = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
            clipped = np.clip(raw, 0, [camera.width - 1, camera.height - 1] * 2)
            if clipped[2] > clipped[0] and clipped[3] > clipped[1]:
                box = clipped
                area = (raw[2] - raw[0]) * (raw[3] - raw[1])
                trunc = float(1.0 - (clipped[2] - clipped[0]) * (clipped[3] - clipped[1]) / max(area, 1e-9))
    alpha = float(ry - np.arctan2(loc[0], loc[2]))
    alpha = float((alpha + np.pi) % (2 * np.pi) - np.pi)
    l, w, h = (float(x) for x in dims_lwh)
    return KittiTrackingRow(frame=int(frame), track_id=int(track_id), type=kitti_type, truncated=trunc,
                            occluded=0, alpha=alpha, bbox_xyxy=box, dims_hwl=np.array([h, w, l]),
                            location=loc, rotation_y=ry, score=score)


def row_T_cam_from_vehicle(row: KittiTrackingRow) -> np.ndarray:
    """(4, 4) vehicle pose in the camera frame of a row."""
    return kitti_box_to_T_cam_from_vehicle(row.location, row.rotation_y)


def tracks_to_rows(tracks: Sequence[Track], T_world_from_cam: Mapping[int, np.ndarray] | np.ndarray,
                   camera: CameraIntrinsics | None = None, max_depth_m: float | None = None,
                   with_score: bool = True) -> list[KittiTrackingRow]:
    """KITTI rows of tracks, one per track and frame where a camera pose is known (``T_world_from_cam``:
    a mapping frame -> (4, 4), or an (N, 4, 4) array indexed by frame). Vehicles behind the camera
    (or beyond ``max_depth_m``) are left out."""
    rows = []
    for t in tracks:
        ktype = KITTI_CLASS[t.vehicle_class or body_type_class(t.vehicle_type)]
        for k, f in enumerate(t.frame_indices):
            f = int(f)
            if isinstance(T_world_from_cam, Mapping):
                if f not in T_world_from_cam:
                    continue
                T_wc = T_world_from_cam[f]
            else:
                if f >= len(T_world_from_cam):
                    continue
                T_wc = T_world_from_cam[f]
            T_wv = make_T(matrix_from_quat(t.quaternions_xyzw[k]), t.translations[k])
            T_cv = invert_T(T_wc) @ T_wv
            z = T_cv[2, 3]
            if z <= 0 or (max_depth_m is not None and z > max_depth_m):
                continue
            rows.append(pose_row(f, t.track_id, T_cv, t.dimensions_lwh, ktype, camera,
                                 t.confidence if with_score else None))
    return rows
