"""KITTI object label files (``label_2/*.txt``): read and write one object per line.

Line format (KITTI object devkit ``readme.txt``)::

    type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]

``truncated`` in [0, 1]; ``occluded`` 0 visible, 1 partly, 2 largely occluded, 3 unknown; ``alpha``
observation angle (radians); ``x1 y1 x2 y2`` 2D box in pixels; ``h w l`` metres; ``x y z`` bottom
centre of the 3D box in the rectified camera-2 frame (metres); ``rotation_y`` yaw about camera y.
Results files carry a 16th column ``score``. DontCare lines use -1 / -1000 / -10 placeholders.
This is the I/O edge where KITTI's box convention stays as is; conversion to the project's vehicle
frame is :func:`core.geometry.kitti_box_to_T_cam_from_vehicle`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.fsio import write_text_atomic


@dataclass(frozen=True)
class KittiObject:
    """One KITTI label line."""

    type: str
    """Class name as written ('Car', 'Van', 'Pedestrian', 'DontCare', ...)."""
    truncated: float
    """Truncation in [0, 1] (-1 for DontCare)."""
    occluded: int
    """Occlusion state 0..3 (-1 for DontCare)."""
    alpha: float
    """Observation angle, radians in [-pi, pi] (-10 = not given: AOS is then skipped)."""
    bbox: tuple[float, float, float, float]
    """2D box (x1, y1, x2, y2), pixels."""
    dimensions: tuple[float, float, float]
    """(h, w, l), metres."""
    location: tuple[float, float, float]
    """Bottom centre (x, y, z) in the rectified camera frame, metres."""
    rotation_y: float
    """Yaw about camera y, radians."""
    score: float | None = None
    """Detection score (results files only)."""

    @property
    def height_px(self) -> float:
        return self.bbox[3] - self.bbox[1]


def parse_line(line: str, where: str = "") -> KittiObject:
    f = line.split()
    if len(f) not in (15, 16):
        raise InputError(f"{where}: expected 15 or 16 fields (type trunc occ alpha x1 y1 x2 y2 h w l x y z ry "
                         f"[score]), got {len(f)}")
    try:
        nums = [float(x) for x in f[1:]]
    except ValueError:
        raise InputError(f"{where}: non-numeric field in {line.strip()!r}") from None
    if not all(math.isfinite(x) for x in nums):
        raise InputError(f"{where}: non-finite number in {line.strip()!r}")
    return KittiObject(type=f[0], truncated=nums[0], occluded=int(nums[1]), alpha=nums[2],
                       bbox=(nums[3], nums[4], nums[5], nums[6]), dimensions=(nums[7], nums[8], nums[9]),
                       location=(nums[10], nums[11], nums[12]), rotation_y=nums[13],
                       score=nums[14] if len(nums) == 15 else None)


def format_line(o: KittiObject) -> str:
    parts = [o.type, f"{o.truncated:.2f}", str(int(o.occluded)), f"{o.alpha:.6f}",
             *(f"{v:.2f}" for v in o.bbox), *(f"{v:.6f}" for v in o.dimensions),
             *(f"{v:.6f}" for v in o.location), f"{o.rotation_y:.6f}"]
    if o.score is not None:
        parts.append(f"{o.score:.6f}")
    return " ".join(parts)


def read_label_file(path: str | Path) -> list[KittiObject]:
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise InputError(f"label file {p} not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read label file {p}: {e}") from None
    return [parse_line(line, f"{p} line {i + 1}") for i, line in enumerate(text.splitlines()) if line.strip()]


def write_label_file(path: str | Path, objects: Iterable[KittiObject]) -> Path:
    text = "".join(format_line(o) + "\n" for o in objects)
    return write_text_atomic(path, text)


def read_label_folder(folder: str | Path) -> dict[str, list[KittiObject]]:
    """{frame name (file stem): objects} for every ``*.txt`` in ``folder`` (a ``label_2`` folder)."""
    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"label folder {d} not found")
    return {f.stem: read_label_file(f) for f in sorted(d.glob("*.txt"))}


def read_pred_gt(pred_dir: str | Path, gt_dir: str | Path) -> tuple[list[str], list[list[KittiObject]],
                                                                     list[list[KittiObject]]]:
    """(frame names, gt per frame, detections per frame) for the frames of ``gt_dir``.

    As the KITTI devkit, a frame without a result file is an error (an empty file means no detections).
    A ``label_2`` subfolder is used when the given folder has one.
    """
    gt_dir, pred_dir = Path(gt_dir), Path(pred_dir)
    if (gt_dir / "label_2").is_dir():
        gt_dir = gt_dir / "label_2"
    if (pred_dir / "label_2").is_dir() and not any(pred_dir.glob("*.txt")):
        pred_dir = pred_dir / "label_2"
    gts = read_label_folder(gt_dir)
    if not gts:
        raise InputError(f"no ground-truth *.txt label files in {gt_dir}")
    if not pred_dir.is_dir():
        raise InputError(f"prediction folder {pred_dir} not found")
    names = sorted(gts)
    missing = [n for n in names if not (pred_dir / f"{n}.txt").is_file()]
    if missing:
        raise InputError(f"{len(missing)} frame(s) have no result file in {pred_dir} (e.g. {missing[0]}.txt); "
                         "write an empty file for frames without detections")
    dets = [read_label_file(pred_dir / f"{n}.txt") for n in names]
    for n, ds in zip(names, dets):
        for o in ds:
            if o.score is None:
                raise InputError(f"{pred_dir / (n + '.txt')}: result lines need a 16th column (score)")
    return names, [gts[n] for n in names], dets


def objects_to_arrays(objs: list[KittiObject]) -> dict[str, np.ndarray]:
    """Column arrays: names (N,) str, bbox (N, 4), alpha (N,), dims (N, 3) hwl, loc (N, 3), ry (N,),
    score (N,), truncated (N,), occluded (N,)."""
    n = len(objs)
    return {
        "names": np.array([o.type for o in objs], dtype=object),
        "bbox": np.array([o.bbox for o in objs], dtype=np.float64).reshape(n, 4),
        "alpha": np.array([o.alpha for o in objs], dtype=np.float64),
        "dims": np.array([o.dimensions for o in objs], dtype=np.float64).reshape(n, 3),
        "loc": np.array([o.location for o in objs], dtype=np.float64).reshape(n, 3),
        "ry": np.array([o.rotation_y for o in objs], dtype=np.float64),
        "score": np.array([1.0 if o.score is None else o.score for o in objs], dtype=np.float64),
        "truncated": np.array([o.truncated for o in objs], dtype=np.float64),
        "occluded": np.array([o.occluded for o in objs], dtype=np.int64),
    }
