"""``gt``: oracle boxes from labels, for evaluating the later stages without detector errors.

Reads KITTI-format ``label_2`` files (one ``<frame_id>.txt`` per image; fields
``type trunc occ alpha x1 y1 x2 y2 h w l x y z ry [score]``). The synthetic dataset writes the same
format beside its per-vehicle JSON, so this backend serves both.

Class mapping (KITTI type -> Detection.label):

* ``Car`` -> ``car``
* ``Van`` -> ``car`` (a van is a car-like vehicle for reconstruction; the PerMO model has a van type)
* ``Truck`` -> ``truck``
* ``Tram``, ``Pedestrian``, ``Person_sitting``, ``Cyclist``, ``Misc``, ``DontCare`` -> not a vehicle, dropped

Lower-case synthetic types (``car``, ``bus``, ``truck`` and the vehicle types ``coupe`` ...
``van``) are accepted too and map to ``car`` except ``bus``/``truck``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.types import VEHICLE_TYPES, Detection

KITTI_TO_LABEL: dict[str, str] = {"Car": "car", "Van": "car", "Truck": "truck"}
"""KITTI object types that are vehicles for the detector, and the label they get."""


@dataclass(frozen=True)
class KittiObject:
    """One row of a KITTI label file (the 2D part and the difficulty fields)."""

    type: str
    """KITTI type as written ('Car', 'Van', 'DontCare', ...)."""
    truncation: float
    """Fraction of the object outside the image, 0..1 (-1 for DontCare)."""
    occlusion: int
    """0 fully visible, 1 partly occluded, 2 largely occluded, 3 unknown (-1 for DontCare)."""
    box_xyxy: np.ndarray
    """(4,) float64 2D box (x1, y1, x2, y2), image pixels."""
    score: float = 1.0
    """Optional 16th column (result files); 1.0 for ground truth."""

    @property
    def height_px(self) -> float:
        return float(self.box_xyxy[3] - self.box_xyxy[1])


def _vehicle_label(kitti_type: str) -> str | None:
    if kitti_type in KITTI_TO_LABEL:
        return KITTI_TO_LABEL[kitti_type]
    t = kitti_type.lower()
    if t in ("bus", "truck"):
        return t
    if t == "car" or t in VEHICLE_TYPES:
        return "car"
    return None


def read_kitti_labels(path: str | os.PathLike) -> list[KittiObject]:
    """All rows of a KITTI label file; raises InputError naming the file and line when malformed."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise InputError(f"label file {p} not found") from None
    except OSError as e:
        raise InputError(f"cannot read label file {p}: {e.strerror or e}") from None
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        f = line.split()
        if not f:
            continue
        if len(f) < 15:
            raise InputError(f"{p}:{n}: a KITTI label row has 15 fields (16 with a score), got {len(f)}")
        try:
            vals = [float(v) for v in f[1:]]
        except ValueError:
            raise InputError(f"{p}:{n}: non-numeric field in {line.strip()!r}") from None
        out.append(KittiObject(type=f[0], truncation=vals[0], occlusion=int(vals[1]),
                               box_xyxy=np.array(vals[3:7], np.float64),
                               score=vals[14] if len(vals) > 14 else 1.0))
    return out


class GtDetector:
    """Boxes from a folder of KITTI-format label files (or one file), as Detections with score 1."""

    name = "gt"

    def __init__(self, labels: str | os.PathLike):
        self.labels = Path(labels)
        if not self.labels.exists():
            raise InputError(f"gt detector: labels {self.labels} not found (give a label_2 folder or a .txt file)")

    def label_file(self, frame_id: str | None) -> Path:
        if self.labels.is_file():
            return self.labels
        if frame_id is None:
            raise InputError("the gt detector needs the frame id (image file stem) to find its label file")
        return self.labels / f"{Path(frame_id).stem}.txt"

    def detect(self, image_rgb: np.ndarray | None = None, frame_id: str | None = None) -> list[Detection]:
        dets = []
        for obj in read_kitti_labels(self.label_file(frame_id)):
            label = _vehicle_label(obj.type)
            if label is None:
                continue
            dets.append(Detection(box_xyxy=obj.box_xyxy.astype(np.float32), score=1.0, label=label,
                                  detector=self.name))
        return dets
