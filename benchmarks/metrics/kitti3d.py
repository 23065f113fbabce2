"""KITTI 3D detection metrics: AP2D, AP_BEV, AP3D and AOS, R40 and R11 (docs/design.md#kitti-3d-detection).

Followed reference: the KITTI object devkit ``cpp/evaluate_object.cpp`` (3D version with
``N_SAMPLE_PTS = 41``), cross-checked against its python port (traveller59/kitti-object-eval-python,
``eval.py``). Concepts, not code, are taken over:

- ``clean_data``: per class and difficulty, ground truth is *valid* (counted), *ignored* (may absorb
  a detection, counts neither way: neighbouring class Van for Car / Person_sitting for Pedestrian, or
  the right class outside the difficulty) or *other* (skipped). Difficulty: easy / moderate / hard =
  box height >= 40 / 25 / 25 px, occlusion <= 0 / 1 / 2, truncation <= 0.15 / 0.30 / 0.50 (a box is
  outside when ``height < MIN_HEIGHT`` as the C++ devkit; the python port uses ``<=``). Detections of
  another class are skipped, detections lower than the difficulty's minimum height are ignored.
- ``compute_statistics``: first pass (no FP) collects, per valid ground truth, the score of the
  highest-scoring detection with overlap > threshold (strictly greater, as the devkit); ``get_thresholds``
  picks from those scores the ones closest to the recall steps 0, 1/(N-1), .., 1. Second pass per
  score threshold: each ground truth takes the unassigned detection of largest overlap (ignored
  detections only as a fallback); TP / FP / FN are summed over frames; unassigned detections whose
  2D box lies inside a DontCare region (intersection / detection area > threshold) are not FPs.
- precision per sampled recall, made monotone (max over the rest); AP_R40 = mean of samples 1..40 of
  the 41 (recall 0 dropped); AP_R11 = mean of the 11 samples of a separate 11-point run (the
  pre-2019 devkit with ``N_SAMPLE_PTS = 11``).
- AOS = orientation similarity ``(1 + cos(alpha_gt - alpha_det)) / 2`` summed over TPs (FPs add 0),
  divided by TP + FP, on the 2D-box matching, averaged like AP. It is computed only when every
  detection has a valid alpha (!= -10), as the devkit.
- Overlaps: 2D box IoU; BEV IoU of boxes rotated by ``ry`` in the camera x-z plane; 3D IoU = BEV
  intersection area x overlap of the vertical extents ``[y - h, y]`` (y points down, the location is
  the bottom centre). Rotated rectangles are intersected exactly by convex polygon clipping
  (Sutherland-Hodgman), written here so no geometry library is needed.

Deviations / choices (documented so numbers can be compared)
------------------------------------------------------------
- DontCare regions have no 3D box in KITTI labels (-1000 placeholders), so in the devkit they only
  absorb FPs in the 2D/AOS evaluation; BEV/3D follow that. ``dontcare_3d=True`` lets DontCare absorb
  BEV/3D FPs too (by the same 2D-box test), which the devkit does not do.
- The IoU threshold is applied to all of 2D, BEV and 3D: ``iou=0.7`` is the official Car setting;
  ``iou=0.5`` uses 0.5 for the 2D box as well (the python port keeps 0.7 for 2D in its "0.5" row).
  The thresholds apply to every class asked for (the devkit uses 0.5 for Pedestrian / Cyclist in
  its strict row); Car is the class this project reports.
- R11 here re-runs the threshold selection with 11 sample points (the old devkit); the python port
  instead reads every 4th of the 41 samples, which can differ slightly.
- A class/difficulty without valid ground truth gets NaN instead of the devkit's 0.
- The devkit's recall sampling assumes at least N - 1 (40) valid objects; on smaller sets it
  under-reports (perfect detections of 12 cars give R40 = 27.5). ``sampling="interp"`` gives the
  exact interpolated precision at the recall points instead (see ``_curve``); "devkit" is the default.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from perceive.formats.kitti import KittiObject, objects_to_arrays

DIFFICULTIES = ("easy", "moderate", "hard")
MIN_HEIGHT = (40.0, 25.0, 25.0)
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.30, 0.50)
NEIGHBOUR_CLASS = {"car": "van", "pedestrian": "person_sitting"}
"""Ground truth of the neighbouring class is ignored (neither hit nor miss)."""
INVALID_ALPHA = -10.0

# ----------------------------------------------------------------------------------------------
# Geometry
# ----------------------------------------------------------------------------------------------


def bev_corners(x: float, z: float, l: float, w: float, ry: float) -> np.ndarray:
    """(4, 2) corners (x, z) of a KITTI box seen from above, counter-clockwise in (x, z).

    The box is rotated by ``ry`` about camera y: its length axis points along (cos ry, -sin ry) in
    (x, z) (the devkit's ``toPolygon``).
    """
    c, s = np.cos(ry), np.sin(ry)
    local = np.array([[l / 2, w / 2], [l / 2, -w / 2], [-l / 2, -w / 2], [-l / 2, w / 2]])
    rot = np.array([[c, s], [-s, c]])
    pts = local @ rot.T + np.array([x, z])
    if polygon_area(pts) < 0:
        pts = pts[::-1]
    return pts


def polygon_area(p: np.ndarray) -> float:
    """Signed shoelace area (positive when counter-clockwise in the plane's own axes)."""
    if len(p) < 3:
        return 0.0
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def clip_convex(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Intersection of two convex counter-clockwise polygons (Sutherland-Hodgman); (K, 2), K may be 0."""
    out = np.asarray(subject, dtype=np.float64)
    n = len(clip)
    for i in range(n):
        if len(out) == 0:
            break
        a, b = clip[i], clip[(i + 1) % n]
        ex, ey = b[0] - a[0], b[1] - a[1]
        side = ex * (out[:, 1] - a[1]) - ey * (out[:, 0] - a[0])  # >= 0: left of a->b (inside)
        new = []
        m = len(out)
        for j in range(m):
            p, q = out[j], out[(j + 1) % m]
            sp, sq = side[j], side[(j + 1) % m]
            if sp >= 0:
                new.append(p)
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                new.append(p + t * (q - p))
        out = np.array(new) if new else np.zeros((0, 2))
    return out


def _bev_intersection(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection area of two BEV boxes given as (x, z, l, w, ry)."""
    ra = 0.5 * np.hypot(a[2], a[3])
    rb = 0.5 * np.hypot(b[2], b[3])
    if np.hypot(a[0] - b[0], a[1] - b[1]) > ra + rb:
        return 0.0
    inter = clip_convex(bev_corners(*a), bev_corners(*b))
    return max(polygon_area(inter), 0.0) if len(inter) >= 3 else 0.0


def _as_boxes3d(boxes: np.ndarray) -> np.ndarray:
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    return b


def bev_overlap(boxes_a: np.ndarray, boxes_b: np.ndarray, criterion: int = -1) -> np.ndarray:
    """(A, B) bird's-eye-view overlap of 3D boxes ``(x, y, z, h, w, l, ry)`` (KITTI label order).

    ``criterion`` -1: IoU; 0: intersection / area of a; 1: intersection / area of b.
    """
    a, b = _as_boxes3d(boxes_a), _as_boxes3d(boxes_b)
    out = np.zeros((len(a), len(b)))
    for i, bi in enumerate(a):
        pa = np.array([bi[0], bi[2], bi[5], bi[4], bi[6]])
        area_a = bi[5] * bi[4]
        for j, bj in enumerate(b):
            pb = np.array([bj[0], bj[2], bj[5], bj[4], bj[6]])
            inter = _bev_intersection(pa, pb)
            if inter <= 0:
                continue
            area_b = bj[5] * bj[4]
            denom = {-1: area_a + area_b - inter, 0: area_a, 1: area_b}[criterion]
            out[i, j] = inter / denom if denom > 0 else 0.0
    return out


def box3d_overlap(boxes_a: np.ndarray, boxes_b: np.ndarray, criterion: int = -1) -> np.ndarray:
    """(A, B) 3D overlap of boxes ``(x, y, z, h, w, l, ry)``; vertical extent ``[y - h, y]``."""
    a, b = _as_boxes3d(boxes_a), _as_boxes3d(boxes_b)
    out = np.zeros((len(a), len(b)))
    for i, bi in enumerate(a):
        pa = np.array([bi[0], bi[2], bi[5], bi[4], bi[6]])
        vol_a = bi[3] * bi[4] * bi[5]
        for j, bj in enumerate(b):
            dy = min(bi[1], bj[1]) - max(bi[1] - bi[3], bj[1] - bj[3])
            if dy <= 0:
                continue
            inter_area = _bev_intersection(pa, np.array([bj[0], bj[2], bj[5], bj[4], bj[6]]))
            if inter_area <= 0:
                continue
            inter = inter_area * dy
            vol_b = bj[3] * bj[4] * bj[5]
            denom = {-1: vol_a + vol_b - inter, 0: vol_a, 1: vol_b}[criterion]
            out[i, j] = inter / denom if denom > 0 else 0.0
    return out


def image_box_overlap(boxes_a: np.ndarray, boxes_b: np.ndarray, criterion: int = -1) -> np.ndarray:
    """(A, B) overlap of 2D boxes (x1, y1, x2, y2); criterion as :func:`bev_overlap`."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 4)
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.where((iw > 0) & (ih > 0), iw * ih, 0.0)
    area_a = ((a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]))[:, None]
    area_b = ((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]))[None, :]
    denom = {-1: area_a + area_b - inter, 0: np.broadcast_to(area_a, inter.shape),
             1: np.broadcast_to(area_b, inter.shape)}[criterion]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(inter > 0, inter / denom, 0.0)


# ----------------------------------------------------------------------------------------------
# Devkit evaluation
# ----------------------------------------------------------------------------------------------


def get_thresholds(scores: np.ndarray, num_gt: int, num_sample_pts: int) -> np.ndarray:
    """Scores closest to the recall steps k / (num_sample_pts - 1) (devkit ``getThresholds``)."""
    v = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    out = []
    current = 0.0
    for i, s in enumerate(v):
        l_recall = (i + 1) / num_gt
        r_recall = (i + 2) / num_gt if i < len(v) - 1 else l_recall
        if (r_recall - current) < (current - l_recall) and i < len(v) - 1:
            continue
        out.append(s)
        current += 1.0 / (num_sample_pts - 1.0)
    return np.array(out)


@dataclass(frozen=True)
class _Frame:
    """One frame prepared for one class and difficulty."""

    ignored_gt: list[int]  # (G,) -1 other, 0 valid, 1 ignored
    ignored_det: list[int]  # (D,) -1 other, 0 valid, 1 ignored (too small)
    det_scores: list[float]  # (D,)
    gt_alpha: list[float]  # (G,) radians
    det_alpha: list[float]  # (D,) radians
    n_gt: int  # valid ground truth


def clean_data(gt: dict, det: dict, class_name: str, difficulty: int) -> _Frame:
    """Ignore flags of one frame for ``class_name`` at ``difficulty`` (0 easy, 1 moderate, 2 hard)."""
    cls = class_name.lower()
    neighbour = NEIGHBOUR_CLASS.get(cls)
    g_names = [n.lower() for n in gt["names"]]
    height = gt["bbox"][:, 3] - gt["bbox"][:, 1]
    outside = ((gt["occluded"] > MAX_OCCLUSION[difficulty]) | (gt["truncated"] > MAX_TRUNCATION[difficulty])
               | (height < MIN_HEIGHT[difficulty]))
    ig_gt = np.full(len(g_names), -1, dtype=np.int64)
    for i, n in enumerate(g_names):
        if n == cls and not outside[i]:
            ig_gt[i] = 0
        elif n == neighbour or (n == cls and outside[i]):
            ig_gt[i] = 1
    d_names = [n.lower() for n in det["names"]]
    d_height = np.abs(det["bbox"][:, 3] - det["bbox"][:, 1])
    ig_det = np.full(len(d_names), -1, dtype=np.int64)
    for j, n in enumerate(d_names):
        if d_height[j] < MIN_HEIGHT[difficulty]:
            ig_det[j] = 1  # as the devkit: too-small detections are ignored whatever their class
        elif n == cls:
            ig_det[j] = 0
    return _Frame(ig_gt.tolist(), ig_det.tolist(), det["score"].tolist(), gt["alpha"].tolist(),
                  det["alpha"].tolist(), int((ig_gt == 0).sum()))


def compute_statistics(overlap, fr: _Frame, dc_overlap, min_overlap: float, thresh: float = 0.0,
                       compute_fp: bool = False, compute_aos: bool = False
                       ) -> tuple[int, int, int, float, list[float]]:
    """(tp, fp, fn, similarity sum or -1, TP scores) of one frame (devkit ``computeStatistics``).

    ``overlap`` (D, G) detection-vs-ground-truth overlaps; ``dc_overlap`` (D, K) detection-vs-DontCare
    overlap (intersection / detection area), or None when DontCare does not absorb in this metric.
    Arrays or nested lists; plain Python loops over lists because frames hold a handful of objects
    and this runs once per frame and score threshold (numpy's per-call cost would dominate).
    """
    ov = overlap.tolist() if isinstance(overlap, np.ndarray) else overlap
    dco = dc_overlap.tolist() if isinstance(dc_overlap, np.ndarray) else dc_overlap
    ig_gt, ig_det, scores = fr.ignored_gt, fr.ignored_det, fr.det_scores
    D, G = len(ig_det), len(ig_gt)
    assigned = [False] * D
    below = [s < thresh for s in scores] if compute_fp else [False] * D
    tp = fp = fn = 0
    tp_scores: list[float] = []
    deltas: list[float] = []
    NO_DET = -1e7
    for i in range(G):
        if ig_gt[i] == -1:
            continue
        det_idx = -1
        valid = NO_DET
        max_ov = 0.0
        assigned_ignored = False
        for j in range(D):
            if ig_det[j] == -1 or assigned[j] or below[j]:
                continue
            o = ov[j][i]
            if o <= min_overlap:
                continue
            if not compute_fp:
                if scores[j] > valid:  # first pass: highest score
                    det_idx, valid = j, scores[j]
            elif (o > max_ov or assigned_ignored) and ig_det[j] == 0:  # largest overlap
                max_ov, det_idx, valid, assigned_ignored = o, j, 1.0, False
            elif valid == NO_DET and ig_det[j] == 1:  # an ignored detection as fallback
                det_idx, valid, assigned_ignored = j, 1.0, True
        if valid == NO_DET:
            if ig_gt[i] == 0:
                fn += 1
        elif ig_gt[i] == 1 or ig_det[det_idx] == 1:
            assigned[det_idx] = True  # absorbed by an ignored object: neither TP nor FP
        else:
            tp += 1
            tp_scores.append(scores[det_idx])
            if compute_aos:
                deltas.append(fr.gt_alpha[i] - fr.det_alpha[det_idx])
            assigned[det_idx] = True
    similarity = -1.0
    if compute_fp:
        fp = sum(1 for j in range(D) if not (assigned[j] or ig_det[j] != 0 or below[j]))
        if dco is not None and D and len(dco[0]) > 0:
            nstuff = 0
            for k in range(len(dco[0])):
                for j in range(D):
                    if assigned[j] or ig_det[j] != 0 or below[j]:
                        continue
                    if dco[j][k] > min_overlap:
                        assigned[j] = True
                        nstuff += 1
            fp -= nstuff
        if compute_aos and (tp > 0 or fp > 0):  # FPs add similarity 0; neither TP nor FP: -1 (skipped)
            similarity = float(np.sum((1.0 + np.cos(np.array(deltas))) / 2.0)) if deltas else 0.0
    return tp, fp, fn, similarity, tp_scores


def _stats_at(frames, overlaps, dc_overlaps, min_overlap, thresholds, compute_aos) -> np.ndarray:
    """(T, 4) summed tp, fp, fn, similarity over frames at each score threshold."""
    pr = np.zeros((len(thresholds), 4))
    for fr, ov, dc in zip(frames, overlaps, dc_overlaps):
        ov = ov.tolist()
        dc = dc.tolist() if dc is not None else None
        for t, th in enumerate(thresholds):
            tp, fp, fn, sim, _ = compute_statistics(ov, fr, dc, min_overlap, th, True, compute_aos)
            pr[t, 0] += tp
            pr[t, 1] += fp
            pr[t, 2] += fn
            if sim != -1:
                pr[t, 3] += sim
    return pr


def _curve(frames: Sequence[_Frame], overlaps: Sequence[np.ndarray], dc_overlaps: Sequence[np.ndarray | None],
           min_overlap: float, n_pts: int, compute_aos: bool, sampling: str = "devkit"
           ) -> tuple[np.ndarray, np.ndarray | None, int]:
    """Precision (and AOS) at the n_pts sampled recalls k / (n_pts - 1), and the number of valid gt.

    ``sampling="devkit"``: the devkit's rule (sample k = the k-th threshold of :func:`get_thresholds`,
    then max over the rest). It assumes many ground-truth objects: with fewer than n_pts - 1 (e.g. a
    10-frame subset) every TP score becomes a threshold and sample k no longer sits at recall
    k / (n_pts - 1), so even perfect detections score below 100 on R40. ``sampling="interp"``:
    every TP score is a threshold and sample k is the best precision at recall >= k / (n_pts - 1)
    (the definition the devkit approximates; exact for any number of objects, slower on large sets).
    """
    n_gt = sum(f.n_gt for f in frames)
    if n_gt == 0:
        return np.full(n_pts, np.nan), (np.full(n_pts, np.nan) if compute_aos else None), 0
    scores: list[float] = []
    for fr, ov, dc in zip(frames, overlaps, dc_overlaps):
        scores += compute_statistics(ov, fr, dc, min_overlap)[4]
    prec = np.zeros(n_pts)
    aos = np.zeros(n_pts) if compute_aos else None
    if sampling == "devkit":
        thresholds = get_thresholds(np.array(scores), n_gt, n_pts)[:n_pts]
    elif sampling == "interp":
        thresholds = np.unique(np.array(scores))[::-1]
    else:
        raise ValueError(f"sampling must be 'devkit' or 'interp', got {sampling!r}")
    pr = _stats_at(frames, overlaps, dc_overlaps, min_overlap, thresholds, compute_aos)
    n = len(thresholds)
    denom = pr[:, 0] + pr[:, 1]
    safe = np.where(denom > 0, denom, 1.0)
    p_t = np.where(denom > 0, pr[:, 0] / safe, 0.0)
    a_t = np.where(denom > 0, pr[:, 3] / safe, 0.0)
    if sampling == "devkit":
        prec[:n] = p_t
        if aos is not None:
            aos[:n] = a_t
        for i in range(n):
            prec[i] = prec[i:].max()
            if aos is not None:
                aos[i] = aos[i:].max()
    else:
        recall_t = pr[:, 0] / n_gt
        for k in range(n_pts):
            r = k / (n_pts - 1.0)
            ok = recall_t >= r - 1e-12
            prec[k] = p_t[ok].max() if ok.any() else 0.0
            if aos is not None:
                aos[k] = a_t[ok].max() if ok.any() else 0.0
    return prec, aos, n_gt


def ap_r40(prec: np.ndarray) -> float:
    """Mean of the 40 samples at recall 1/40 .. 1 (the 41-point curve without recall 0), percent."""
    return float(np.sum(prec[1:41]) / 40.0 * 100.0)


def ap_r11(prec: np.ndarray) -> float:
    """Mean of the 11 samples at recall 0, 0.1, .., 1, percent."""
    return float(np.sum(prec[:11]) / 11.0 * 100.0)


@dataclass(frozen=True)
class KittiAP:
    """KITTI APs of one class at one IoU threshold and one difficulty (percent; NaN without gt)."""

    class_name: str
    """Evaluated class ('Car')."""
    iou: float
    """Overlap threshold (strictly exceeded) used for 2D, BEV and 3D."""
    difficulty: str
    """'easy', 'moderate' or 'hard'."""
    num_gt: int
    """Valid ground-truth objects at this difficulty."""
    ap2d_r40: float
    """2D box AP, 40 recall points."""
    ap2d_r11: float
    """2D box AP, 11 recall points."""
    bev_r40: float
    """Bird's-eye-view AP, R40."""
    bev_r11: float
    """Bird's-eye-view AP, R11."""
    ap3d_r40: float
    """3D AP, R40."""
    ap3d_r11: float
    """3D AP, R11."""
    aos_r40: float | None
    """Average orientation similarity on the 2D matching, R40 (None when a detection lacks alpha)."""
    aos_r11: float | None
    """AOS, R11."""

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class KittiResult:
    """All KITTI numbers of one evaluation."""

    entries: tuple[KittiAP, ...]
    """One entry per (class, IoU threshold, difficulty)."""
    num_frames: int
    """Frames evaluated."""
    dontcare_3d: bool
    """Whether DontCare absorbed BEV/3D false positives (not the devkit's behaviour)."""
    sampling: str = "devkit"
    """Recall sampling: 'devkit' (official getThresholds rule) or 'interp' (exact, small sets)."""

    def get(self, class_name: str = "Car", iou: float = 0.7, difficulty: str = "moderate") -> KittiAP:
        for e in self.entries:
            if e.class_name.lower() == class_name.lower() and abs(e.iou - iou) < 1e-9 and e.difficulty == difficulty:
                return e
        raise KeyError((class_name, iou, difficulty))

    def to_dict(self) -> dict:
        return {"num_frames": self.num_frames, "dontcare_3d": self.dontcare_3d, "sampling": self.sampling,
                "entries": [e.to_dict() for e in self.entries]}


def _boxes3d(a: dict) -> np.ndarray:
    # (x, y, z, h, w, l, ry)
    return np.concatenate([a["loc"], a["dims"], a["ry"][:, None]], axis=1) if len(a["ry"]) else np.zeros((0, 7))


def kitti_eval(gt_frames: Sequence[Sequence[KittiObject]], det_frames: Sequence[Sequence[KittiObject]],
               classes: Sequence[str] = ("Car",), iou_thresholds: Sequence[float] = (0.7, 0.5),
               dontcare_3d: bool = False, sampling: str = "devkit") -> KittiResult:
    """KITTI AP2D / AP_BEV / AP3D / AOS (R40 and R11; easy, moderate, hard) over aligned frame lists.

    ``gt_frames[i]`` and ``det_frames[i]`` are the label objects of frame i (detections need scores).
    ``sampling``: 'devkit' (default, matches the official numbers on full splits) or 'interp'
    (exact recall sampling, for small sets; see :func:`_curve`).
    """
    if len(gt_frames) != len(det_frames):
        raise ValueError(f"{len(gt_frames)} ground-truth frames but {len(det_frames)} detection frames")
    gts = [objects_to_arrays(list(g)) for g in gt_frames]
    dets = [objects_to_arrays(list(d)) for d in det_frames]
    compute_aos = all(np.all(d["alpha"] != INVALID_ALPHA) for d in dets)
    ov = {"2d": [image_box_overlap(d["bbox"], g["bbox"]) for g, d in zip(gts, dets)],
          "bev": [bev_overlap(_boxes3d(d), _boxes3d(g)) for g, d in zip(gts, dets)],
          "3d": [box3d_overlap(_boxes3d(d), _boxes3d(g)) for g, d in zip(gts, dets)]}
    dc_2d = []
    for g, d in zip(gts, dets):
        dc = g["bbox"][[n.lower() == "dontcare" for n in g["names"]]] if len(g["names"]) else np.zeros((0, 4))
        dc_2d.append(image_box_overlap(d["bbox"], dc, criterion=0))
    dc = {"2d": dc_2d, "bev": dc_2d if dontcare_3d else [None] * len(gts),
          "3d": dc_2d if dontcare_3d else [None] * len(gts)}
    entries = []
    for cls in classes:
        for iou in iou_thresholds:
            for di, dname in enumerate(DIFFICULTIES):
                frames = [clean_data(g, d, cls, di) for g, d in zip(gts, dets)]
                vals: dict[str, float | None] = {}
                n_gt = 0
                for metric in ("2d", "bev", "3d"):
                    aos_here = compute_aos and metric == "2d"
                    p41, a41, n_gt = _curve(frames, ov[metric], dc[metric], iou, 41, aos_here, sampling)
                    p11, a11, _ = _curve(frames, ov[metric], dc[metric], iou, 11, aos_here, sampling)
                    key = {"2d": "ap2d", "bev": "bev", "3d": "ap3d"}[metric]
                    vals[f"{key}_r40"] = ap_r40(p41) if n_gt else float("nan")
                    vals[f"{key}_r11"] = ap_r11(p11) if n_gt else float("nan")
                    if metric == "2d":
                        vals["aos_r40"] = (ap_r40(a41) if n_gt else float("nan")) if aos_here else None
                        vals["aos_r11"] = (ap_r11(a11) if n_gt else float("nan")) if aos_here else None
                entries.append(KittiAP(class_name=cls, iou=float(iou), difficulty=dname, num_gt=n_gt, **vals))
    return KittiResult(entries=tuple(entries), num_frames=len(gts), dontcare_3d=dontcare_3d, sampling=sampling)


def match_3d(gt_frames: Sequence[Sequence[KittiObject]], det_frames: Sequence[Sequence[KittiObject]],
             class_name: str = "Car", iou: float = 0.5) -> list[tuple[int, int, int]]:
    """(frame, detection index, gt index) pairs: detections of ``class_name`` by descending score take the
    unmatched ground truth of that class with the largest 3D IoU > ``iou`` (for W/H/L errors)."""
    pairs = []
    for f, (g, d) in enumerate(zip(gt_frames, det_frames)):
        gi = [i for i, o in enumerate(g) if o.type.lower() == class_name.lower()]
        di = [j for j, o in enumerate(d) if o.type.lower() == class_name.lower()]
        if not gi or not di:
            continue
        ov = box3d_overlap(_boxes3d(objects_to_arrays([d[j] for j in di])),
                           _boxes3d(objects_to_arrays([g[i] for i in gi])))
        taken = np.zeros(len(gi), dtype=bool)
        for r in np.argsort([-(d[j].score or 0.0) for j in di], kind="mergesort"):
            cand = np.where(~taken & (ov[r] > iou), ov[r], -1.0)
            c = int(np.argmax(cand))
            if cand[c] > 0:
                taken[c] = True
                pairs.append((f, di[r], gi[c]))
    return pairs


def difficulty_of(o: KittiObject) -> str | None:
    """Easiest KITTI difficulty a ground-truth object qualifies for ('easy', 'moderate', 'hard'), or None."""
    for di, name in enumerate(DIFFICULTIES):
        if (o.occluded <= MAX_OCCLUSION[di] and o.truncated <= MAX_TRUNCATION[di]
                and o.height_px >= MIN_HEIGHT[di]):
            return name
    return None


def _wrap_deg(a: float) -> float:
    return float(abs((np.degrees(a) + 180.0) % 360.0 - 180.0))


def per_object_diagnostics(names: Sequence[str], gt_frames: Sequence[Sequence[KittiObject]],
                           det_frames: Sequence[Sequence[KittiObject]], class_name: str = "Car",
                           iou_2d: float = 0.5) -> list[dict]:
    """One record per ground-truth object of ``class_name``: its difficulty and, when a detection of
    that class overlaps its 2D box by at least ``iou_2d`` (each detection used once, largest overlap
    first), the errors of that detection: centre (3D, m), depth (m and % of the true depth), yaw
    (degrees, wrapped to [0, 180]), h / w / l (m and %), 2D / BEV / 3D IoU and the score.

    Matching is on the 2D box so that a badly placed 3D box still shows *how* it is wrong (a 3D
    matching would call it a miss)."""
    out = []
    cls = class_name.lower()
    for name, g, d in zip(names, gt_frames, det_frames):
        gi = [i for i, o in enumerate(g) if o.type.lower() == cls]
        di = [j for j, o in enumerate(d) if o.type.lower() == cls]
        if not gi:
            continue
        ga = objects_to_arrays([g[i] for i in gi])
        da = objects_to_arrays([d[j] for j in di])
        ov = image_box_overlap(da["bbox"], ga["bbox"]) if di else np.zeros((0, len(gi)))
        ov3 = box3d_overlap(_boxes3d(da), _boxes3d(ga)) if di else ov
        ovb = bev_overlap(_boxes3d(da), _boxes3d(ga)) if di else ov
        match = [-1] * len(gi)
        if di:
            pairs = sorted(((ov[r, c], r, c) for r in range(len(di)) for c in range(len(gi)) if ov[r, c] >= iou_2d),
                           reverse=True)
            used_d, used_g = set(), set()
            for _, r, c in pairs:
                if r not in used_d and c not in used_g:
                    used_d.add(r)
                    used_g.add(c)
                    match[c] = r
        for c, i in enumerate(gi):
            o = g[i]
            rec = {"frame": name, "gt_index": i, "difficulty": difficulty_of(o), "truncated": o.truncated,
                   "occluded": o.occluded, "box_height_px": o.height_px, "depth_m": o.location[2],
                   "matched": match[c] >= 0}
            if match[c] >= 0:
                r = match[c]
                p = d[di[r]]
                h, w, l_ = o.dimensions
                ph, pw, pl = p.dimensions
                # Centres of the 3D boxes (the location is the bottom centre; y points down).
                cg = np.array(o.location) - np.array([0.0, h / 2, 0.0])
                cp = np.array(p.location) - np.array([0.0, ph / 2, 0.0])
                rec.update({
                    "det_index": di[r], "score": p.score, "iou_2d": float(ov[r, c]), "iou_bev": float(ovb[r, c]),
                    "iou_3d": float(ov3[r, c]), "centre_error_m": float(np.linalg.norm(cp - cg)),
                    "depth_error_m": float(p.location[2] - o.location[2]),
                    "depth_error_pct": float(100.0 * abs(p.location[2] - o.location[2]) / max(o.location[2], 1e-6)),
                    "yaw_error_deg": _wrap_deg(p.rotation_y - o.rotation_y),
                    "height_error_m": float(ph - h), "width_error_m": float(pw - w), "length_error_m": float(pl - l_),
                    "height_error_pct": float(100.0 * abs(ph - h) / h), "width_error_pct": float(100.0 * abs(pw - w) / w),
                    "length_error_pct": float(100.0 * abs(pl - l_) / l_)})
            out.append(rec)
    return out


def summarize_diagnostics(records: Sequence[dict], difficulties: Sequence[str] = DIFFICULTIES) -> dict:
    """Recall at the diagnostics' 2D matching and median errors of the matched objects, per KITTI
    difficulty (an object of an easier difficulty also counts in the harder ones) and for all."""
    order = {d: i for i, d in enumerate(DIFFICULTIES)}
    out = {}
    for name in (*difficulties, "all"):
        sel = [r for r in records if name == "all" or (r["difficulty"] is not None and order[r["difficulty"]] <= order[name])]
        m = [r for r in sel if r["matched"]]
        out[name] = {"n_gt": len(sel), "matched": len(m), "recall_2d": len(m) / len(sel) if sel else float("nan"),
                     **{f"median_{k}": float(np.median([r[k] for r in m])) if m else float("nan") for k in ("yaw_error_deg", "depth_error_pct", "height_error_pct",
                                                         "width_error_pct", "length_error_pct", "centre_error_m",
                                                         "iou_3d")}}
    return out
