"""Real part labels: the Car Parts dataset (COCO polygons) mapped onto the project's parts.

The Car Parts Dataset (Pasupa et al., "Evaluation of deep learning algorithms for semantic
segmentation of car parts", Complex & Intelligent Systems 2021, doi 10.1007/s40747-021-00397-8)
annotates 18 panel classes of real car photos. Its panels are coarser or finer than ours and some of
ours (roof, fenders, quarters, chassis) are not annotated at all, so its labels become *merged
classes*: each is a set of our part ids, and a prediction of any member counts as that class.
Unannotated car pixels are unknown (neither a part nor background).

Left and right are the vehicle's own in both (checked on the photos: ``front_left_door`` is on
the image's right in front views), as in the project's vehicle frame (y to the vehicle's left).

Metric: docs/design.md#real-parts-miou.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError
from core.types import PART_NAMES

MERGED_CLASSES: tuple[str, ...] = ("front_face", "hood", "front_windshield", "rear_windshield", "trunk",
                                   "rear_face", "left_doors", "right_doors", "wheel")
"""The 9 classes real labels are scored on; label value k + 1 in a merged label map is class k."""

MERGED_MEMBERS: tuple[tuple[int, ...], ...] = tuple(
    tuple(PART_NAMES.index(p) + 1 for p in members) for members in (
        ("front_face",), ("hood",), ("front_windshield",), ("rear_windshield",), ("trunk",), ("rear_face",),
        ("left_doors",), ("right_doors",),
        ("wheel_front_left", "wheel_front_right", "wheel_rear_left", "wheel_rear_right")))
"""Per merged class, the per-pixel part classes (PART_NAMES index + 1) that count as it."""

SOURCE_TO_MERGED: dict[str, str] = {
    "front_bumper": "front_face", "front_left_light": "front_face", "front_right_light": "front_face",
    "hood": "hood", "front_glass": "front_windshield", "back_glass": "rear_windshield",
    "trunk": "trunk", "tailgate": "trunk",
    "back_bumper": "rear_face", "back_left_light": "rear_face", "back_right_light": "rear_face",
    "front_left_door": "left_doors", "back_left_door": "left_doors", "left_mirror": "left_doors",
    "front_right_door": "right_doors", "back_right_door": "right_doors", "right_mirror": "right_doors",
    "wheel": "wheel",
}
"""Car Parts class name -> merged class name (classes not listed, e.g. ``_background_``, are dropped)."""

DEFAULT_SPLIT = Path(__file__).resolve().parents[1] / "perceive" / "data" / "car_parts_split.json"
"""The shipped train/val split of the Car Parts photos (``{"train": [...], "val": [...]}`` stems)."""

UNANNOTATED = 0
"""Value of pixels without a label in a merged label map."""


def part_to_merged_lut() -> np.ndarray:
    """(19,) uint8: per-pixel part class -> merged label (0 for parts no merged class holds)."""
    lut = np.zeros(len(PART_NAMES) + 1, np.uint8)
    for k, members in enumerate(MERGED_MEMBERS):
        lut[list(members)] = k + 1
    return lut


@dataclass(frozen=True)
class RealPartsImage:
    """One photo with merged part labels."""

    stem: str
    """Image file name without its suffix."""
    image: np.ndarray
    """(H, W, 3) uint8 RGB."""
    labels: np.ndarray
    """(H, W) uint8 merged label: 0 unannotated, k + 1 = MERGED_CLASSES[k]."""
    box_xyxy: np.ndarray
    """(4,) float64 tight box of all the car's polygons, pixels (x2, y2 exclusive edges)."""


def _polygons(seg) -> list[np.ndarray]:
    if not isinstance(seg, list):
        raise InputError("only polygon segmentations are supported (found RLE)")
    polys = []
    for p in seg:
        a = np.asarray(p, np.float64).reshape(-1, 2)
        if len(a) >= 3 and np.isfinite(a).all():
            polys.append(a)
    return polys


def rasterize(annotations: list[dict], categories: dict[int, str], height: int, width: int) -> np.ndarray:
    """Merged label map of one image's COCO polygon annotations (later annotations win overlaps).

    Polygons are rasterised by pycocotools, so pixels are labelled exactly as COCO's own tools do."""
    from pycocotools import mask as mask_utils

    labels = np.zeros((height, width), np.uint8)
    for a in annotations:
        name = SOURCE_TO_MERGED.get(categories.get(a["category_id"], ""))
        if name is None:
            continue
        polys = [p.ravel().tolist() for p in _polygons(a.get("segmentation", []))]
        if not polys:
            continue
        m = mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(polys, height, width))).astype(bool)
        labels[m] = MERGED_CLASSES.index(name) + 1
    return labels


def load_annotations(path: str | Path) -> tuple[dict, dict[int, str], dict[int, list[dict]]]:
    """(images by id, category names by id, annotations by image id) of a COCO file; InputError if not one."""
    path = Path(path)
    try:
        coco = json.loads(path.read_text())
        images = {int(i["id"]): i for i in coco["images"]}
        cats = {int(c["id"]): str(c["name"]) for c in coco["categories"]}
        anns: dict[int, list[dict]] = {}
        for a in coco["annotations"]:
            anns.setdefault(int(a["image_id"]), []).append(a)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"{path}: not a readable COCO annotation file ({e})") from None
    if not set(cats.values()) & set(SOURCE_TO_MERGED):
        raise InputError(f"{path}: none of its categories is a Car Parts class ({sorted(SOURCE_TO_MERGED)[:3]}...)")
    return images, cats, anns


def iter_real_parts(annotations: str | Path, images_dir: str | Path, stems: set[str] | None = None,
                    min_labelled_px: int = 200):
    """Yield :class:`RealPartsImage` for each annotated image (in file-name order), optionally only ``stems``."""
    images, cats, anns = load_annotations(annotations)
    root = Path(images_dir)
    for iid, info in sorted(images.items(), key=lambda kv: kv[1]["file_name"]):
        stem = Path(info["file_name"]).stem
        if stems is not None and stem not in stems:
            continue
        if iid not in anns:
            continue
        bgr = cv2.imread(str(root / info["file_name"]), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(f"{root / info['file_name']}: missing or unreadable image")
        h, w = bgr.shape[:2]
        labels = rasterize(anns[iid], cats, h, w)
        if int((labels > 0).sum()) < min_labelled_px:
            continue
        ys, xs = np.nonzero(labels)
        box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], np.float64)
        yield RealPartsImage(stem=stem, image=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), labels=labels, box_xyxy=box)


def split_stems(all_stems: list[str], n_val: int, seed: int) -> tuple[list[str], list[str]]:
    """A fixed (train, val) split of image stems: a seeded permutation of the sorted stems."""
    stems = sorted(all_stems)
    order = np.random.default_rng(seed).permutation(len(stems))
    val = sorted(stems[i] for i in order[:n_val])
    train = sorted(stems[i] for i in order[n_val:])
    return train, val


def read_split(path: str | Path) -> dict[str, list[str]]:
    """``{"train": [...], "val": [...]}`` stems of a split file; InputError if it is not one."""
    try:
        d = json.loads(Path(path).read_text())
        split = {"train": [str(s) for s in d["train"]], "val": [str(s) for s in d["val"]]}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"{path}: not a split file with 'train' and 'val' lists ({e})") from None
    return split


def confusion(pred_merged: np.ndarray, gt_merged: np.ndarray) -> np.ndarray:
    """(10, 10) int64 counts over annotated pixels: rows ground truth 1..9, columns prediction 0..9.

    Row 0 stays zero (unannotated pixels are not scored); prediction 0 means "none of the classes"
    (background or an unannotated part such as the roof)."""
    n = len(MERGED_CLASSES) + 1
    m = gt_merged > 0
    idx = gt_merged[m].astype(np.int64) * n + pred_merged[m].astype(np.int64)
    return np.bincount(idx, minlength=n * n).reshape(n, n)


def scores(conf: np.ndarray) -> dict:
    """Per-class IoU (percent), their mean over classes present in the ground truth, pixel accuracy."""
    inter = np.diag(conf)[1:].astype(np.float64)
    gt = conf[1:, :].sum(1).astype(np.float64)
    pred = conf[:, 1:].sum(0).astype(np.float64)
    union = gt + pred - inter
    per_class = {}
    for k, name in enumerate(MERGED_CLASSES):
        per_class[name] = float(100.0 * inter[k] / union[k]) if gt[k] > 0 else None
    present = [v for v in per_class.values() if v is not None]
    total = conf[1:].sum()
    return {"miou": float(np.mean(present)) if present else float("nan"), "per_class": per_class,
            "pixel_accuracy": float(100.0 * inter.sum() / total) if total else float("nan")}
