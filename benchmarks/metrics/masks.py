"""Instance-mask metrics: COCO mAP (IoU 0.50:0.95), AP50 and AP75 through pycocotools.

The COCO evaluation itself is not re-implemented: masks are RLE-encoded with ``pycocotools.mask``
and scored by ``pycocotools.cocoeval.COCOeval(iouType="segm")`` with its defaults (101 recall points,
up to 100 detections per image, area "all"). One category ("car") unless categories are given.

Definitions: docs/design.md#instance-mask-ap.
"""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import InputError


@dataclass(frozen=True)
class MaskInstance:
    """One instance mask: ground truth (score unused) or prediction."""

    mask: np.ndarray
    """(H, W) bool mask of the instance in its image."""
    score: float = 1.0
    """Detection confidence."""
    category_id: int = 1
    """Category (1 = car)."""

    def __post_init__(self) -> None:
        m = np.asarray(self.mask).astype(bool)
        if m.ndim != 2:
            raise ValueError(f"mask must be (H, W), got shape {m.shape}")
        m = m.view()
        m.flags.writeable = False  # frozen all the way down
        object.__setattr__(self, "mask", m)
        object.__setattr__(self, "score", float(self.score))


@dataclass(frozen=True)
class MaskAPResult:
    """COCO segmentation AP, percent (NaN where COCOeval reports -1: no ground truth)."""

    map: float
    """mAP over IoU 0.50:0.05:0.95."""
    ap50: float
    """AP at IoU 0.50."""
    ap75: float
    """AP at IoU 0.75."""
    num_gt: int
    """Ground-truth instances."""
    num_det: int
    """Detections."""

    def to_dict(self) -> dict:
        return {"mAP": self.map, "AP50": self.ap50, "AP75": self.ap75, "num_gt": self.num_gt,
                "num_det": self.num_det}


def encode_mask(mask: np.ndarray) -> dict:
    """COCO RLE of a (H, W) bool mask, with ``counts`` as str (JSON-ready)."""
    from pycocotools import mask as mask_utils

    rle = mask_utils.encode(np.asfortranarray(np.asarray(mask, dtype=np.uint8)))
    rle["counts"] = rle["counts"].decode("ascii")
    return rle


def masks_from_instance_map(instance_map: np.ndarray, ids=None, label_div: int | None = 1000,
                            label: int | None = 26, score: float = 1.0) -> list[MaskInstance]:
    """Instance masks from an (H, W) integer instance-id map (e.g. Cityscapes ``*_instanceIds.png``).

    ``ids``: the instance ids to take; by default every id with ``id // label_div == label``
    (Cityscapes encodes instances as ``label * 1000 + k``; 26 = car). ``label_div=None`` takes every
    non-zero id.
    """
    m = np.asarray(instance_map)
    if ids is None:
        ids = [int(i) for i in np.unique(m) if i != 0 and (label_div is None or i // label_div == label)]
    return [MaskInstance(m == i, score=score) for i in ids]


def _pct(x: float) -> float:
    return float("nan") if x < 0 else float(x * 100.0)


def coco_eval_segm(gt_dataset: dict, detections: list[dict]) -> MaskAPResult:
    """Run COCOeval (segm) on a COCO ground-truth dict and a COCO results list (RLE segmentations)."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    quiet = io.StringIO()
    with contextlib.redirect_stdout(quiet):  # pycocotools prints progress on stdout
        coco_gt = COCO()
        coco_gt.dataset = gt_dataset
        coco_gt.createIndex()
        num_gt = len(gt_dataset.get("annotations", []))
        if not detections:
            return MaskAPResult(map=0.0 if num_gt else float("nan"), ap50=0.0 if num_gt else float("nan"),
                                ap75=0.0 if num_gt else float("nan"), num_gt=num_gt, num_det=0)
        coco_dt = coco_gt.loadRes(detections)
        ev = COCOeval(coco_gt, coco_dt, iouType="segm")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    s = ev.stats
    return MaskAPResult(map=_pct(s[0]), ap50=_pct(s[1]), ap75=_pct(s[2]), num_gt=num_gt, num_det=len(detections))


def mask_ap(preds: Mapping[str, Sequence[MaskInstance]], gts: Mapping[str, Sequence[MaskInstance]],
            categories: Sequence[int] = (1,)) -> MaskAPResult:
    """COCO mask mAP / AP50 / AP75 over images keyed by name (an image missing from ``preds`` has none)."""
    names = sorted(set(gts) | set(preds))
    images, anns, dets = [], [], []
    ann_id = 1
    for img_id, name in enumerate(names, start=1):
        g = list(gts.get(name, ()))
        p = list(preds.get(name, ()))
        shapes = {x.mask.shape for x in g + p}
        if len(shapes) > 1:
            raise ValueError(f"image {name}: masks of different sizes {sorted(shapes)}")
        h, w = shapes.pop() if shapes else (1, 1)
        images.append({"id": img_id, "file_name": name, "height": int(h), "width": int(w)})
        for inst in g:
            from pycocotools import mask as mask_utils

            rle = encode_mask(inst.mask)
            x, y, bw, bh = mask_utils.toBbox(rle).tolist()
            anns.append({"id": ann_id, "image_id": img_id, "category_id": int(inst.category_id),
                         "segmentation": rle, "area": float(inst.mask.sum()), "bbox": [x, y, bw, bh],
                         "iscrowd": 0})
            ann_id += 1
        for inst in p:
            dets.append({"image_id": img_id, "category_id": int(inst.category_id),
                         "segmentation": encode_mask(inst.mask), "score": inst.score})
    dataset = {"images": images, "annotations": anns,
               "categories": [{"id": int(c), "name": "car" if c == 1 else str(c)} for c in categories]}
    return coco_eval_segm(dataset, dets)


def mask_ap_from_files(gt_json: str | Path, pred_json: str | Path) -> MaskAPResult:
    """COCO mask AP from a COCO instances file (ground truth) and a COCO results file (predictions)."""
    def _load(p: Path):
        try:
            return json.loads(Path(p).read_text())
        except FileNotFoundError:
            raise InputError(f"file {p} not found") from None
        except (OSError, UnicodeDecodeError, ValueError) as e:
            raise InputError(f"cannot read {p}: {e}") from None

    gt = _load(Path(gt_json))
    dt = _load(Path(pred_json))
    if not isinstance(gt, dict) or not {"images", "annotations", "categories"} <= set(gt):
        raise InputError(f"{gt_json}: expected a COCO instances file with images, annotations, categories")
    if not isinstance(dt, list):
        raise InputError(f"{pred_json}: expected a COCO results list [{{image_id, category_id, segmentation, "
                         "score}}, ...]")
    img_ids = {im.get("id") for im in gt["images"]}
    for i, d in enumerate(dt):
        if not isinstance(d, dict) or not {"image_id", "category_id", "segmentation", "score"} <= set(d):
            raise InputError(f"{pred_json} entry {i}: needs image_id, category_id, segmentation, score")
        if d["image_id"] not in img_ids:
            raise InputError(f"{pred_json} entry {i}: image_id {d['image_id']!r} is not in {gt_json}")
    for a in gt["annotations"]:
        a.setdefault("iscrowd", 0)
    try:
        return coco_eval_segm(gt, dt)
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise InputError(f"malformed COCO data in {gt_json} or {pred_json}: {e!r}") from None
