"""``permo eval dense``: the dense head on a held-out synthetic split (another seed).

Boxes are the ground-truth visible boxes (so the numbers measure the dense head, not the detector);
predicted maps are painted back into the image and compared with the exact labels:

* mask mAP / AP50 / AP75: COCO (pycocotools) over instance masks, one per box;
* part mIoU: per-pixel IoU of the 18 part classes over all pixels of the image;
* UV error: atlas distance in texels where the predicted part is right;
* type accuracy, with its confusion matrix and by visible size (a crop of a car half hidden behind
  another shows too little to tell a coupe from a notchback); error of the initial position, metres: the learned regressor (paper §6.5,
  :mod:`perceive.network.position_net`) and the geometric estimate on the same boxes.

Definitions: docs/design.md#part-miou.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.log import progress
from core.types import NUM_PART_CLASSES, VEHICLE_TYPES

CLEAR = 0.1
"""A vehicle is *clear* with at most this fraction occluded and at most this fraction outside the image."""
VISIBLE_PX_BINS: tuple[int, ...] = (500, 2000, 8000)
"""Edges of the visible-pixel bins of the type accuracy (a box of 2000 px is about 60 x 35 px)."""


def type_scores(true: np.ndarray, pred: np.ndarray, visible_px: np.ndarray, clear: np.ndarray | None = None) -> dict:
    """Type accuracy (percent), the confusion matrix (rows: true type, columns: predicted, in
    VEHICLE_TYPES order) and the accuracy per visible-pixel bin (:data:`VISIBLE_PX_BINS`).

    true, pred: (N,) type indices; visible_px: (N,) visible pixels of each vehicle; clear: (N,) bool, the
    vehicles neither occluded nor truncated (:data:`CLEAR`), scored apart as ``type_accuracy_clear``."""
    k = len(VEHICLE_TYPES)
    conf = np.bincount(true * k + pred, minlength=k * k).reshape(k, k) if true.size else np.zeros((k, k), int)
    edges = (0, *VISIBLE_PX_BINS, None)
    bins = []
    for lo, hi in itertools.pairwise(edges):
        sel = (visible_px >= lo) & (visible_px < hi if hi is not None else True)
        n = int(sel.sum())
        bins.append({"visible_px": f"{lo}-{hi}" if hi is not None else f"{lo}+", "boxes": n,
                     "type_accuracy": 100.0 * float(np.mean(true[sel] == pred[sel])) if n else float("nan")})
    clear = np.zeros(true.shape, bool) if clear is None else clear
    return {"type_accuracy": 100.0 * float(np.mean(true == pred)) if true.size else float("nan"),
            "type_accuracy_clear": 100.0 * float(np.mean(true[clear] == pred[clear])) if clear.any() else float("nan"),
            "clear_boxes": int(clear.sum()),
            "type_confusion": {"types": list(VEHICLE_TYPES), "rows_true_cols_pred": conf.tolist()},
            "type_accuracy_by_visible_px": bins}


@dataclass(frozen=True)
class EvalDenseJob:
    """``permo eval dense``: held-out synthetic data and the networks to score."""

    data: str
    """A ``permo synth images`` folder."""
    weights: str | None
    """Dense-network weights; None: the shipped ones."""
    position_weights: str | None
    """Learned position regressor; None: the shipped one."""
    max_images: int
    """Images scored at most."""
    min_visible_px: int
    """Vehicles with fewer visible pixels are not scored."""


def _paint(d, cam, part_pred: np.ndarray, uv_pred: np.ndarray) -> np.ndarray:
    """Paint one vehicle's dense maps into the image-sized ``part_pred`` (H, W) and ``uv_pred``
    (H, W, 2) where no nearer vehicle painted yet; its (H, W) bool mask in the image."""
    m = np.zeros(part_pred.shape, bool)
    cells = d.image_cells(cam.height, cam.width)
    if cells is not None:
        rs, cs, rows, cols = cells
        m[rs, cs] = d.mask[rows[:, None], cols[None, :]]
        pp = d.part[rows[:, None], cols[None, :]]
        reg = part_pred[rs, cs]
        free = (reg == 0) & (pp > 0)
        reg[free] = pp[free]
        uvr = uv_pred[rs, cs]
        uvr[free] = d.uv[rows[:, None], cols[None, :]][free]
    return m


def run(job: EvalDenseJob) -> dict:
    """Mask AP, part mIoU, UV and type errors and position errors of the dense network on ``job.data``."""
    from benchmarks.metrics.masks import MaskInstance, mask_ap
    from core.types import CameraIntrinsics, Detection
    from perceive.network.infer import DenseHead
    from perceive.network.position import geometric_position
    from perceive.network.position_net import LearnedPosition
    from perceive.vehicle_model import load_default_model
    from training.synth_data import read_sample, sample_ids

    model = load_default_model()
    head = DenseHead(job.weights, "cpu", model.template.mesh)
    learned = LearnedPosition(job.position_weights, model.template.mesh, model.basis.mean_vertices)
    heights = np.asarray(model.basis.type_dims_mean)[:, 2]
    atlas = model.template.atlas_size
    root = Path(job.data)
    conf = np.zeros((NUM_PART_CLASSES, NUM_PART_CLASSES), np.int64)
    preds, gts = {}, {}
    uv_err, type_true, type_pred, visible, clear, pos_err, learned_err = [], [], [], [], [], [], []
    n_boxes = 0
    for stem in progress(sample_ids(root)[: job.max_images], desc="eval dense", unit="img"):
        meta = json.loads((root / "labels" / f"{stem}.json").read_text())
        c = meta["camera"]
        cam = CameraIntrinsics(fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"], width=c["width"], height=c["height"])
        s = read_sample(root, stem)
        vehicles = [v for v in meta["vehicles"] if v.get("visible_px", 0) >= job.min_visible_px]
        gts[stem] = [MaskInstance(s.instance == int(v["instance_id"])) for v in vehicles]
        dets = [Detection(np.asarray(v["box2d_visible_xyxy"], np.float64), 1.0, "car", "gt") for v in vehicles]
        dense = head.predict(s.image, dets)
        part_pred = np.zeros(s.part.shape, np.int64)
        uv_pred = np.full(s.uv.shape, np.nan, np.float32)
        preds[stem] = []
        lps = learned.predict_many(dense, cam)
        # Paint nearest first (by the learned depth) so overlaps go to the front vehicle, as in the labels.
        order = np.argsort([lp[2] if lp is not None else np.inf for lp in lps], kind="stable")
        for v, d, lp in ((vehicles[i], dense[i], lps[i]) for i in order):
            n_boxes += 1
            m = _paint(d, cam, part_pred, uv_pred)
            preds[stem].append(MaskInstance(m, score=float(d.mask.mean())))
            type_true.append(VEHICLE_TYPES.index(v["type"]))
            type_pred.append(int(np.argmax(d.type_probs)))
            visible.append(int(v.get("visible_px", 0)))
            clear.append(v.get("occlusion", 1.0) <= CLEAR and v.get("truncation", 1.0) <= CLEAR)
            pos = geometric_position(d, cam, float(heights[int(np.argmax(d.type_probs))]), c.get("height_m"))
            truth = np.asarray(v["T_cam_from_vehicle"])[:3, 3]
            # A method that gives no estimate counts as an infinite error, so both medians are taken
            # over the same vehicles.
            pos_err.append(float(np.linalg.norm(pos - truth)) if pos is not None else float("inf"))
            learned_err.append(float(np.linalg.norm(lp - truth)) if lp is not None else float("inf"))
        gt_part = s.part.astype(np.int64)
        conf += np.bincount((gt_part * NUM_PART_CLASSES + part_pred).ravel(),
                            minlength=NUM_PART_CLASSES ** 2).reshape(NUM_PART_CLASSES, NUM_PART_CLASSES)
        ok = (part_pred > 0) & (part_pred == gt_part) & np.isfinite(uv_pred).all(-1) & np.isfinite(s.uv).all(-1)
        if ok.any():
            uv_err.append(np.linalg.norm(uv_pred[ok] - s.uv[ok], axis=1) * atlas)
    if not gts:
        raise InputError(f"{root}: no samples")
    ap = mask_ap(preds, gts)
    inter = np.diag(conf)[1:].astype(float)
    union = conf[1:, :].sum(1) + conf[:, 1:].sum(0) - np.diag(conf)[1:]
    miou = float(np.mean(inter[union > 0] / union[union > 0])) * 100
    uv = np.concatenate(uv_err) if uv_err else np.array([np.nan])
    res = {"data": str(root), "images": len(gts), "boxes": n_boxes, "weights": str(head.path),
           "mask_map": ap.map, "mask_ap50": ap.ap50, "mask_ap75": ap.ap75, "part_miou": miou,
           "uv_error_texels_median": float(np.median(uv)), "uv_error_texels_mean": float(np.mean(uv)),
           "atlas_size": int(atlas), **type_scores(np.asarray(type_true, int), np.asarray(type_pred, int),
                                                     np.asarray(visible, int), np.asarray(clear, bool)),
           "position_error_m_median_geometric": float(np.median(pos_err)) if pos_err else float("nan"),
           "position_error_m_median_learned": float(np.median(learned_err)) if learned_err else float("nan"),
           "position_weights": str(learned.path)}
    return res
