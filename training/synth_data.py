"""Read a ``permo synth images`` folder (layout ``permo-synth/1``) as labelled images for training."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError
from core.types import VEHICLE_TYPES
from training.data import LabelledImage, VehicleLabel


def sample_ids(folder: str | Path) -> list[str]:
    """Stems of the complete samples in a synthetic dataset folder (sorted)."""
    root = Path(folder)
    if not (root / "manifest.json").is_file():
        raise InputError(f"{root} is not a synthetic dataset (no manifest.json); make one with `permo synth images`")
    stems = sorted(p.stem for p in (root / "labels").glob("*.json"))
    if not stems:
        raise InputError(f"{root} holds no labelled samples")
    return stems


def read_sample(folder: str | Path, stem: str) -> LabelledImage:
    root = Path(folder)
    bgr = cv2.imread(str(root / "image_2" / f"{stem}.png"), cv2.IMREAD_COLOR)
    inst = cv2.imread(str(root / "instance" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
    part = cv2.imread(str(root / "part" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
    if bgr is None or inst is None or part is None:
        raise InputError(f"sample {stem} of {root} is incomplete or unreadable")
    with np.load(root / "dense" / f"{stem}.npz", allow_pickle=False) as d:
        uv = d["uv"]
    meta = json.loads((root / "labels" / f"{stem}.json").read_text())
    vehicles = []
    for v in meta["vehicles"]:
        if v.get("visible_px", 0) <= 0:
            continue
        vehicles.append(VehicleLabel(instance_id=int(v["instance_id"]), type_index=VEHICLE_TYPES.index(v["type"]),
                                     box_visible_xyxy=np.asarray(v["box2d_visible_xyxy"], np.float64),
                                     visible_px=int(v["visible_px"])))
    return LabelledImage(image=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), instance=inst.astype(np.int32),
                         part=part.astype(np.uint8), uv=uv, vehicles=tuple(vehicles))


def iter_samples(folder: str | Path, limit: int | None = None) -> Iterator[LabelledImage]:
    for stem in sample_ids(folder)[:limit]:
        yield read_sample(folder, stem)
