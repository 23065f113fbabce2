"""Track-guided search: look again, closer, where a vehicle is expected and none was detected.

In video the tracker predicts where each known vehicle is in the next frame. A single-frame
detector misses a small or partly hidden car in some frames (a score just under the threshold, a
car of 20 px seen at 0.8x by the wide pass), and every missed frame is a hole in its track. So
where a predicted box has no detection, the region around it (grown by ``context`` of its size on
each side) is cut out, enlarged ``scale`` times and detected again: a 20-px car becomes 40 px, the
size the SSD sees. Boxes found there are mapped back and kept when they overlap the prediction.

Optionally (``dense_head``) a region where even the enlarged search finds nothing is handed to the
dense head with the predicted box as its detection: when its instance mask is one confident blob
that agrees with the prediction, the mask's tight box is the detection (score ``mask_score``).

The caller owns the prediction (``scenes`` joins ``tracking`` and ``perceive``); this module sees
only boxes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.geometry import box_iou
from core.types import Detection
from perceive.detect.base import Detector

SEARCH_SUFFIX = "+search"
"""Appended to ``Detection.detector`` of a box the search found (``ssd-mobilenet+search``)."""


@dataclass(frozen=True)
class SearchConfig:
    """How far and how close the search looks."""

    scale: float = 2.0
    """Enlargement of the searched region (2: the region at twice the image's scale)."""
    context: float = 1.0
    """The region is the predicted box grown by this fraction of its width and height on each side."""
    min_region_px: int = 64
    """Regions are at least this many pixels wide and tall (before enlargement)."""
    matched_iou: float = 0.3
    """A predicted box that overlaps a detection by at least this IoU is already detected."""
    accept_iou: float = 0.3
    """A box found by the search must overlap the predicted box by at least this IoU."""
    mask_score: float = 0.3
    """Score given to a box that comes from the dense head's mask alone."""
    mask_iou: float = 0.5
    """... which must overlap the predicted box by at least this IoU."""

    def __post_init__(self) -> None:
        if not (self.scale >= 1.0 and self.context >= 0.0 and self.min_region_px >= 8):
            raise ValueError("scale >= 1, context >= 0 and min_region_px >= 8 are required")
        for name in ("matched_iou", "accept_iou", "mask_score", "mask_iou"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")


def search_region(box: np.ndarray, width: int, height: int, cfg: SearchConfig) -> np.ndarray | None:
    """(4,) int64 region (x1, y1, x2, y2), exclusive x2/y2, around a predicted box, clipped to the
    image; None when nothing of it is in the image."""
    x1, y1, x2, y2 = (float(v) for v in box)
    gw = max((x2 - x1) * (1 + 2 * cfg.context), cfg.min_region_px) / 2
    gh = max((y2 - y1) * (1 + 2 * cfg.context), cfg.min_region_px) / 2
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    r = np.array([np.floor(cx - gw), np.floor(cy - gh), np.ceil(cx + gw), np.ceil(cy + gh)])
    r = np.clip(r, 0, [width, height, width, height]).astype(np.int64)
    return r if r[2] - r[0] >= 2 and r[3] - r[1] >= 2 else None


def _search_one(image: np.ndarray, box: np.ndarray, detector: Detector, cfg: SearchConfig) -> Detection | None:
    """The best detection in the enlarged region around one predicted box (or None)."""
    h, w = image.shape[:2]
    region = search_region(box, w, h, cfg)
    if region is None:
        return None
    x1, y1, x2, y2 = (int(v) for v in region)
    crop = np.ascontiguousarray(image[y1:y2, x1:x2])
    size = (max(1, round((x2 - x1) * cfg.scale)), max(1, round((y2 - y1) * cfg.scale)))
    big = cv2.resize(crop, size, interpolation=cv2.INTER_LINEAR)
    sx, sy = (x2 - x1) / size[0], (y2 - y1) / size[1]
    best, best_iou = None, cfg.accept_iou
    for d in detector.detect(big):
        b = np.asarray(d.box_xyxy, np.float64) * [sx, sy, sx, sy] + [x1, y1, x1, y1]
        iou = float(box_iou(b[None], np.asarray(box, np.float64)[None])[0, 0])
        if iou >= best_iou:
            best, best_iou = Detection(box_xyxy=b.astype(np.float32), score=d.score, label=d.label,
                                       detector=d.detector + SEARCH_SUFFIX), iou
    return best


def _from_mask(image: np.ndarray, box: np.ndarray, label: str, detector_name: str, dense_head,
               cfg: SearchConfig) -> Detection | None:
    """The dense head's mask box over the predicted box, where the mask is confident and agrees."""
    from perceive.fitting.boxes import tight_box

    h, w = image.shape[:2]
    probe = Detection(box_xyxy=np.asarray(box, np.float32), score=cfg.mask_score, label=label,
                      detector=detector_name + SEARCH_SUFFIX)
    dense = dense_head.predict(image, [probe])
    if not dense:
        return None
    tb = tight_box(dense[0], (w, h))
    if not tb.from_mask.any():
        return None  # the mask is not one confident blob where the car should be
    iou = float(box_iou(tb.box_xyxy[None], np.asarray(box, np.float64)[None])[0, 0])
    return Detection(box_xyxy=tb.box_xyxy.astype(np.float32), score=cfg.mask_score, label=label,
                     detector=probe.detector) if iou >= cfg.mask_iou else None


def search_predicted(image: np.ndarray, predicted_boxes: list[np.ndarray] | np.ndarray, detector: Detector,
                     detections: list[Detection] = (), cfg: SearchConfig = SearchConfig(), *,
                     labels: list[str] | None = None, dense_head=None) -> list[Detection]:
    """New detections where a predicted box (image pixels, one per expected vehicle) has none.

    ``detections``: what the detector already found in ``image`` (a prediction they match is not
    searched again). ``labels``: the expected vehicles' labels (for boxes taken from the dense
    head's mask; default 'car'). Returns at most one detection per unmatched prediction, in the
    order of ``predicted_boxes``; none of them duplicates another or an existing detection.
    """
    image = np.asarray(image)
    preds = np.asarray(predicted_boxes, np.float64).reshape(-1, 4)
    if len(preds) == 0:
        return []
    have = [np.asarray(d.box_xyxy, np.float64) for d in detections]
    out: list[Detection] = []
    for k, box in enumerate(preds):
        if have and box_iou(box[None], np.stack(have)).max() >= cfg.matched_iou:
            continue
        found = _search_one(image, box, detector, cfg)
        if found is None and dense_head is not None:
            found = _from_mask(image, box, labels[k] if labels else "car", detector.name, dense_head, cfg)
        if found is not None and not (have and box_iou(found.box_xyxy[None].astype(np.float64),
                                                       np.stack(have)).max() >= cfg.matched_iou):
            out.append(found)
            have.append(np.asarray(found.box_xyxy, np.float64))
    return out
