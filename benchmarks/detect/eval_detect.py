"""Measure a detector on KITTI-format data: Car recall / precision / AP50 by difficulty, and speed.

Protocol (KITTI 2D detection, Car, IoU 0.5):

* Difficulty of a ground-truth ``Car``: easy / moderate / hard = box height >= 40 / 25 / 25 px,
  occlusion <= 0 / 1 / 2, truncation <= 0.15 / 0.30 / 0.50. ``all`` counts every Car.
  A Car outside the difficulty is *ignored*: neither hit nor miss.
* ``Van`` and ``Truck`` ground truth is ignored for Car (a detection on it is neither TP nor FP),
  as KITTI ignores Van; we also ignore Truck because the detector's vehicle classes are pooled.
* Detections: by default every vehicle label (car, bus, truck) counts as a Car detection, because
  the pipeline reconstructs all of them (``det_labels=('car',)`` is the strict variant).
* Per image, detections (score order) are matched greedily to the unmatched valid Car with the
  highest IoU >= 0.5 (TP); else a detection with IoU >= 0.5 to an ignored box, lower than the
  difficulty's minimum height, or lying more than half inside a ``DontCare`` region is ignored;
  the rest are FP.
* Recall and precision at the detector's score threshold, and the median IoU of the true positives
  with the Cars they matched (how tight the boxes are); AP50 pooled over images, 40-point
  interpolated (KITTI R40: mean of the monotone precision at recall 1/40 .. 1).
* Speed: each image is detected ``repeats`` times (after one warm-up); the median is its time, and
  the mean over images is reported.

Definitions: docs/design.md#2d-detection.
"""

from __future__ import annotations

import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.frames import IMAGE_SUFFIXES, _read_image_rgb
from core.geometry import box_intersection, box_iou
from core.types import Detection
from perceive.detect.base import Detector
from perceive.detect.gt import KittiObject, read_kitti_labels

DIFFICULTIES: dict[str, tuple[float, int, float]] = {
    "easy": (40.0, 0, 0.15),
    "moderate": (25.0, 1, 0.30),
    "hard": (25.0, 2, 0.50),
    "all": (0.0, 3, 1.0),
}
"""name -> (min box height px, max occlusion, max truncation)."""

IOU_THRESHOLD = 0.5
IGNORED_TYPES = ("Van", "Truck")


@dataclass(frozen=True)
class ImageMatch:
    """Per-image matching result for one difficulty."""

    n_gt: int
    """Valid Car boxes."""
    scores: np.ndarray
    """(K,) scores of the non-ignored detections."""
    tp: np.ndarray
    """(K,) bool, True for a true positive."""
    missed: tuple[int, ...]
    """Indices (into the label rows) of valid Cars not found."""
    ious: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """(TP,) IoU of each true positive with the Car it matched."""


def match_image(dets: list[Detection], gt: list[KittiObject], difficulty: str,
                det_labels: tuple[str, ...] = ("car", "bus", "truck"), iou_threshold: float = IOU_THRESHOLD,
                ) -> ImageMatch:
    """Match one image's detections to its labels (protocol in the module docstring)."""
    min_h, max_occ, max_trunc = DIFFICULTIES[difficulty]
    valid, ignored, dontcare, valid_rows = [], [], [], []
    for r, o in enumerate(gt):
        if o.type == "Car":
            ok = o.height_px >= min_h and o.occlusion <= max_occ and o.truncation <= max_trunc
            (valid if ok else ignored).append(o.box_xyxy)
            if ok:
                valid_rows.append(r)
        elif o.type in IGNORED_TYPES:
            ignored.append(o.box_xyxy)
        elif o.type == "DontCare":
            dontcare.append(o.box_xyxy)
    valid = np.array(valid, np.float64).reshape(-1, 4)
    ignored = np.array(ignored, np.float64).reshape(-1, 4)
    dontcare = np.array(dontcare, np.float64).reshape(-1, 4)
    dets = sorted((d for d in dets if d.label in det_labels), key=lambda d: -d.score)
    boxes = np.array([d.box_xyxy for d in dets], np.float64).reshape(-1, 4)
    iou_v = box_iou(boxes, valid)
    iou_i = box_iou(boxes, ignored)
    area = np.maximum((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]), 1e-12)
    in_dc = (box_intersection(boxes, dontcare) / area[:, None]).max(axis=1, initial=0.0) > 0.5
    taken = np.zeros(len(valid), bool)
    scores, tp, ious = [], [], []
    for k, d in enumerate(dets):
        cand = np.where(taken, -1.0, iou_v[k]) if len(valid) else np.zeros(0)
        if len(cand) and cand.max() >= iou_threshold:
            taken[int(np.argmax(cand))] = True
            scores.append(d.score)
            tp.append(True)
            ious.append(float(cand.max()))
            continue
        h = boxes[k, 3] - boxes[k, 1]
        if (len(ignored) and iou_i[k].max() >= iou_threshold) or h < min_h or in_dc[k]:
            continue
        scores.append(d.score)
        tp.append(False)
    missed = tuple(valid_rows[i] for i in np.flatnonzero(~taken))
    return ImageMatch(len(valid), np.array(scores, np.float64), np.array(tp, bool), missed,
                      np.array(ious, np.float64))


def average_precision_r40(scores: np.ndarray, tp: np.ndarray, n_gt: int) -> float:
    """KITTI R40 AP: mean of the monotone (max-to-the-right) precision at recall 1/40 .. 40/40."""
    if n_gt == 0:
        return float("nan")
    if len(scores) == 0:
        return 0.0
    order = np.argsort(-scores, kind="stable")
    tp = tp[order].astype(np.float64)
    ctp = np.cumsum(tp)
    cfp = np.cumsum(1.0 - tp)
    recall = ctp / n_gt
    precision = ctp / np.maximum(ctp + cfp, 1e-12)
    mono = np.maximum.accumulate(precision[::-1])[::-1]
    total = 0.0
    for r in np.linspace(1 / 40, 1, 40):
        hit = np.flatnonzero(recall >= r - 1e-12)
        total += mono[hit[0]] if len(hit) else 0.0
    return float(total / 40)


def summarize(matches: list[ImageMatch]) -> dict[str, float | int]:
    """Pool per-image matches into recall, precision (at the threshold) and AP50 (R40)."""
    n_gt = sum(m.n_gt for m in matches)
    scores = np.concatenate([m.scores for m in matches]) if matches else np.zeros(0)
    tp = np.concatenate([m.tp for m in matches]) if matches else np.zeros(0, bool)
    ious = np.concatenate([m.ious for m in matches]) if matches else np.zeros(0)
    n_tp, n_det = int(tp.sum()), len(tp)
    return {"n_gt": n_gt, "tp": n_tp, "fp": n_det - n_tp,
            "recall": n_tp / n_gt if n_gt else float("nan"),
            "precision": n_tp / n_det if n_det else float("nan"),
            "median_iou": float(np.median(ious)) if len(ious) else float("nan"),
            "ap50_r40": average_precision_r40(scores, tp, n_gt)}


def list_pairs(images: str | os.PathLike, labels: str | os.PathLike) -> list[tuple[Path, Path]]:
    """(image, label file) pairs matched by file stem; InputError when a folder is missing or empty."""
    idir, ldir = Path(images), Path(labels)
    for d, what in ((idir, "--images"), (ldir, "--labels")):
        if not d.is_dir():
            raise InputError(f"{what} {d} is not a folder")
    imgs = sorted(f for f in idir.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    pairs = [(f, ldir / f"{f.stem}.txt") for f in imgs if (ldir / f"{f.stem}.txt").is_file()]
    if not pairs:
        raise InputError(f"no image in {idir} has a label file <stem>.txt in {ldir}")
    return pairs


def evaluate_detector(detector: Detector, images: str | os.PathLike, labels: str | os.PathLike,
                      repeats: int = 1, det_labels: tuple[str, ...] = ("car", "bus", "truck"),
                      max_images: int | None = None, iou_threshold: float = IOU_THRESHOLD,
                      refine_boxes=None) -> dict:
    """Run ``detector`` on every labelled image and report the metrics (see the module docstring).

    ``refine_boxes(image, detections) -> detections``, when given, replaces the boxes after detection
    (e.g. by the instance masks' tight boxes); its time is not counted as the detector's."""
    pairs = list_pairs(images, labels)[:max_images]
    per_diff: dict[str, list[ImageMatch]] = {d: [] for d in DIFFICULTIES}
    times, per_image = [], []
    warmed = False
    for img_path, lab_path in pairs:
        img = _read_image_rgb(img_path)
        if img is None:
            raise InputError(f"image {img_path} cannot be decoded")
        gt = read_kitti_labels(lab_path)
        if not warmed:
            detector.detect(img, frame_id=img_path.stem)
            warmed = True
        ts = []
        for _ in range(max(1, repeats)):
            t0 = time.perf_counter()
            dets = detector.detect(img, frame_id=img_path.stem)
            ts.append(time.perf_counter() - t0)
        times.append(statistics.median(ts))
        if refine_boxes is not None:
            dets = refine_boxes(img, dets)
        m_all = None
        for d in DIFFICULTIES:
            m = match_image(dets, gt, d, det_labels, iou_threshold)
            per_diff[d].append(m)
            if d == "all":
                m_all = m
        per_image.append({"image": img_path.name, "n_det": len(dets), "n_car": m_all.n_gt,
                          "found": m_all.n_gt - len(m_all.missed),
                          "missed_car_heights_px": [round(gt[r].height_px, 1) for r in m_all.missed],
                          "time_s": round(times[-1], 4)})
    return {
        "detector": getattr(detector, "name", type(detector).__name__),
        "images": len(pairs),
        "iou_threshold": iou_threshold,
        "det_labels": list(det_labels),
        "metrics": {d: summarize(ms) for d, ms in per_diff.items()},
        "time_per_image_s": float(np.mean(times)),
        "median_time_per_image_s": float(np.median(times)),
        "per_image": per_image,
    }
