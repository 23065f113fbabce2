"""Box arithmetic for merging detections: class-aware NMS, joining and suppressing boxes cut by tile borders
(plain numpy)."""

from __future__ import annotations

import numpy as np

from core.geometry import box_area, box_intersection, box_iou


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float, labels=None) -> np.ndarray:
    """Indices kept by greedy NMS, highest score first.

    A box is suppressed by a higher-scoring kept box whose IoU with it is > ``iou_threshold``; with
    ``labels`` only boxes of the same label suppress each other (class-aware NMS). Ties in score keep
    the earlier index.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    scores = np.asarray(scores, np.float64).reshape(-1)
    if len(boxes) == 0:
        return np.zeros(0, np.int64)
    order = np.argsort(-scores, kind="stable")
    iou = box_iou(boxes, boxes)
    same = np.ones_like(iou, bool) if labels is None else (np.asarray(labels)[:, None] == np.asarray(labels)[None, :])
    suppressed = np.zeros(len(boxes), bool)
    keep = []
    for i in order:
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= (iou[i] > iou_threshold) & same[i]
    return np.array(keep, np.int64)


def cut_by_tile_border(boxes: np.ndarray, tiles: np.ndarray, tile_index: np.ndarray, width: int, height: int,
                       margin: float) -> np.ndarray:
    """(N,) bool: the box from tile ``tile_index[i]`` (-1: whole-image pass) touches an internal border.

    An internal border is a tile edge that is not also an image edge: a car crossing it is cut.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    out = np.zeros(len(boxes), bool)
    for i, (b, t) in enumerate(zip(boxes, tile_index)):
        if t < 0:
            continue
        x1, y1, x2, y2 = tiles[t]
        out[i] = ((x1 > 0 and b[0] <= x1 + margin) or (y1 > 0 and b[1] <= y1 + margin)
                  or (x2 < width and b[2] >= x2 - margin) or (y2 < height and b[3] >= y2 - margin))
    return out


def join_cut_pairs(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, tile_index: np.ndarray,
                   candidates: np.ndarray, min_row_overlap: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    """Join the two halves of a vehicle cut by the border between two tiles into one box.

    Two ``candidates`` (cut boxes) of the same label from different tiles whose columns overlap (the
    tiles overlap, so both halves see the strip between them) and whose rows overlap by at least
    ``min_row_overlap`` of the shorter one are the same vehicle: the higher-scoring one becomes their
    union, the other is dropped. Returns (boxes, dropped), new arrays.
    """
    boxes = boxes.copy()
    dropped = np.zeros(len(boxes), bool)
    idx = np.flatnonzero(candidates)
    idx = idx[np.argsort(-scores[idx], kind="stable")]
    for pos, i in enumerate(idx):
        if dropped[i]:
            continue
        for j in idx[pos + 1:]:
            if dropped[j] or tile_index[j] == tile_index[i] or labels[j] != labels[i]:
                continue
            bi, bj = boxes[i], boxes[j]
            cols = min(bi[2], bj[2]) - max(bi[0], bj[0])
            rows = min(bi[3], bj[3]) - max(bi[1], bj[1])
            if cols > 0 and rows >= min_row_overlap * min(bi[3] - bi[1], bj[3] - bj[1]):
                boxes[i] = [min(bi[0], bj[0]), min(bi[1], bj[1]), max(bi[2], bj[2]), max(bi[3], bj[3])]
                dropped[j] = True
    return boxes, dropped


def merge_detections(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, tile_index: np.ndarray,
                     tiles: np.ndarray, width: int, height: int, iou_threshold: float,
                     margin: float = 3.0, cover_frac: float = 0.7,
                     cross_class_iou: float = 0.7) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the detections kept after merging passes, highest score first, and the boxes they index
    (the input boxes, with joined halves replaced by their union).

    1. A box cut by an internal tile border is dropped when a larger box of the same label (from any
       pass) covers at least ``cover_frac`` of it: the larger box is the whole car. A cut box nobody
       covers is kept (it is the best evidence there is), after joining it with the other half of the
       same vehicle in the neighbouring tile (:func:`join_cut_pairs`), so a car on a tile border is
       one box, not two.
    2. Class-aware NMS at ``iou_threshold`` over what is left.
    3. Class-agnostic NMS at ``cross_class_iou``: one vehicle seen as both 'car' and 'truck' (COCO
       often splits SUVs and vans) keeps only its higher-scoring label.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    scores = np.asarray(scores, np.float64).reshape(-1)
    labels = np.asarray(labels)
    tile_index = np.asarray(tile_index, np.int64).reshape(-1)
    if len(boxes) == 0:
        return np.zeros(0, np.int64), boxes
    cut = cut_by_tile_border(boxes, tiles, tile_index, width, height, margin)
    area = box_area(boxes)
    inter = box_intersection(boxes, boxes)
    alive = np.ones(len(boxes), bool)
    for i in np.flatnonzero(cut):
        covered = ((inter[i] >= cover_frac * max(area[i], 1e-12)) & (area > area[i]) & (labels == labels[i])
                   & (tile_index != tile_index[i]))
        if covered.any():
            alive[i] = False
    boxes, dropped = join_cut_pairs(boxes, scores, labels, tile_index, cut & alive)
    idx = np.flatnonzero(alive & ~dropped)
    idx = idx[nms(boxes[idx], scores[idx], iou_threshold, labels[idx])]
    return idx[nms(boxes[idx], scores[idx], cross_class_iou)], boxes
