"""Multi-object tracking metrics: MOTA and IDF1 (py-motmetrics), HOTA (Luiten et al. 2021), and the
world-frame trajectory error of matched vehicles near the camera.

Similarity between a ground-truth and a predicted object, per frame:

* ``"bev"``: BEV centre distance d (camera x-z plane, metres): sim = max(0, 1 - d / (2 * threshold)),
  so sim >= 0.5 exactly when d <= threshold (default 2 m);
* ``"iou"``: 2D box IoU: sim = IoU (default threshold 0.5).

MOTA/IDF1 match pairs with sim >= 0.5 (i.e. d <= threshold, or IoU >= threshold for "iou" with its
threshold); HOTA averages over the localisation thresholds alpha = 0.05 .. 0.95 as in the paper.

HOTA: ``trackeval`` on PyPI declares ``opencv-python``, which clashes with ``opencv-python-headless``,
so it is installed without its dependencies (``pip install --no-deps trackeval``, as CI does; the
KITTI protocol of :mod:`benchmarks.tracking.trackeval_kitti` runs it). :func:`hota` implements the metric
exactly as the paper and TrackEval's ``metrics/hota.py`` compute it, for rows without the KITTI
preprocessing; ``backend="trackeval"`` runs TrackEval's implementation instead (the tests cross-check
the two where it is installed).

Definitions: docs/design.md#tracking-metrics.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from core.geometry import box_iou
from perceive.formats.kitti_tracking import KittiTrackingRow

ALPHAS = np.arange(0.05, 0.99, 0.05)
"""HOTA localisation thresholds 0.05, 0.10, ..., 0.95 (19 values, as TrackEval)."""
_EPS = np.finfo(float).eps


# --------------------------------------------------------------------------------------------
# HOTA
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HotaResult:
    hota: float
    """Mean over alphas of sqrt(DetA * AssA)."""
    deta: float
    assa: float
    loca: float
    hota_per_alpha: np.ndarray
    """(19,) HOTA at each alpha."""
    deta_per_alpha: np.ndarray
    assa_per_alpha: np.ndarray


def hota(gt_ids: Sequence[np.ndarray], pred_ids: Sequence[np.ndarray], similarity: Sequence[np.ndarray],
         backend: str = "builtin") -> HotaResult:
    """HOTA of a sequence: per frame t, ``gt_ids[t]`` (G_t,), ``pred_ids[t]`` (P_t,) integer IDs and
    ``similarity[t]`` (G_t, P_t) in [0, 1].

    Steps (Luiten et al., IJCV 2021; TrackEval): (1) global alignment score A(g, p) = sum_t IoU-like
    potential-match weight / (n_g + n_p - that sum); (2) per frame, Hungarian matching maximising
    A(g, p) * sim(g, p); (3) per alpha, matches with sim >= alpha are true positives; DetA =
    TP / (TP + FN + FP); AssA = mean over TPs of the association IoU |TPA| / (|TPA| + |FNA| + |FPA|);
    HOTA_alpha = sqrt(DetA * AssA); HOTA = mean over alphas.
    """
    if backend == "trackeval":
        return _hota_trackeval(gt_ids, pred_ids, similarity)
    if backend != "builtin":
        raise ValueError(f"unknown HOTA backend {backend!r}")
    g_map, p_map = _dense_ids(gt_ids), _dense_ids(pred_ids)
    G, P = len(g_map), len(p_map)
    gt = [np.array([g_map[int(i)] for i in ids], dtype=int) for ids in gt_ids]
    pr = [np.array([p_map[int(i)] for i in ids], dtype=int) for ids in pred_ids]
    sims = [np.asarray(s, dtype=np.float64).reshape(len(g), len(p)) for s, g, p in zip(similarity, gt, pr)]
    na = len(ALPHAS)
    tp, fn, fp, loc = np.zeros(na), np.zeros(na), np.zeros(na), np.zeros(na)

    pot = np.zeros((G, P))
    g_count = np.zeros((G, 1))
    p_count = np.zeros((1, P))
    for g, p, s in zip(gt, pr, sims):
        if len(g) and len(p):
            denom = s.sum(0)[None, :] + s.sum(1)[:, None] - s
            s_iou = np.zeros_like(s)
            ok = denom > _EPS
            s_iou[ok] = s[ok] / denom[ok]
            pot[g[:, None], p[None, :]] += s_iou
        g_count[g] += 1
        p_count[0, p] += 1
    align = pot / np.maximum(g_count + p_count - pot, _EPS)

    matches = np.zeros((na, G, P))
    for g, p, s in zip(gt, pr, sims):
        if not len(g):
            fp += len(p)
            continue
        if not len(p):
            fn += len(g)
            continue
        score = align[g[:, None], p[None, :]] * s
        rows, cols = linear_sum_assignment(-score)
        for a, alpha in enumerate(ALPHAS):
            ok = s[rows, cols] >= alpha - _EPS
            r, c = rows[ok], cols[ok]
            n = len(r)
            tp[a] += n
            fn[a] += len(g) - n
            fp[a] += len(p) - n
            if n:
                loc[a] += s[r, c].sum()
                matches[a, g[r], p[c]] += 1

    assa = np.zeros(na)
    for a in range(na):
        m = matches[a]
        ass_iou = m / np.maximum(g_count + p_count - m, _EPS)
        assa[a] = (m * ass_iou).sum() / max(1.0, tp[a])
    deta = tp / np.maximum(1.0, tp + fn + fp)
    loca = np.maximum(1e-10, loc) / np.maximum(1e-10, tp)
    h = np.sqrt(deta * assa)
    return HotaResult(float(h.mean()), float(deta.mean()), float(assa.mean()), float(loca.mean()), h, deta, assa)


def _dense_ids(ids_per_frame: Sequence[np.ndarray]) -> dict[int, int]:
    uniq = sorted({int(i) for ids in ids_per_frame for i in ids})
    return {u: k for k, u in enumerate(uniq)}


def _hota_trackeval(gt_ids, pred_ids, similarity) -> HotaResult:
    with contextlib.redirect_stdout(io.StringIO()):  # trackeval prints on import when extras are missing
        from trackeval.metrics.hota import HOTA
    g_map, p_map = _dense_ids(gt_ids), _dense_ids(pred_ids)
    data = {
        "num_gt_ids": len(g_map), "num_tracker_ids": len(p_map),
        "num_gt_dets": int(sum(len(g) for g in gt_ids)), "num_tracker_dets": int(sum(len(p) for p in pred_ids)),
        "gt_ids": [np.array([g_map[int(i)] for i in g], dtype=int) for g in gt_ids],
        "tracker_ids": [np.array([p_map[int(i)] for i in p], dtype=int) for p in pred_ids],
        "similarity_scores": [np.asarray(s, dtype=np.float64).reshape(len(g), len(p))
                              for s, g, p in zip(similarity, gt_ids, pred_ids)],
    }
    res = HOTA().eval_sequence(data)
    return HotaResult(float(np.mean(res["HOTA"])), float(np.mean(res["DetA"])), float(np.mean(res["AssA"])),
                      float(np.mean(res["LocA"])), np.asarray(res["HOTA"]), np.asarray(res["DetA"]),
                      np.asarray(res["AssA"]))


# --------------------------------------------------------------------------------------------
# Frames of rows -> similarities, MOTA / IDF1, trajectory error
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackingMetrics:
    """Scores of a tracking result against ground truth (one sequence)."""

    mota: float
    idf1: float
    hota: float
    deta: float
    assa: float
    loca: float
    num_switches: int
    num_false_positives: int
    num_misses: int
    num_gt: int
    """Ground-truth objects (rows) evaluated."""
    num_pred: int
    num_gt_tracks: int
    num_pred_tracks: int
    traj_rms_m: float
    """RMS 3D position error of matched pairs whose ground truth is within ``max_range_m`` (BEV) of
    the camera, metres (NaN when there is none). Rigid transforms keep distances, so it is the same
    in the world frame and in each frame's camera frame."""
    traj_count: int
    """Matched pairs that entered ``traj_rms_m``."""
    similarity: str
    threshold: float
    max_range_m: float

    def as_dict(self) -> dict:
        return asdict(self)


def similarity_matrix(gt: Sequence[KittiTrackingRow], pred: Sequence[KittiTrackingRow], kind: str,
                      threshold: float) -> np.ndarray:
    """(G, P) similarity in [0, 1] (see the module docstring)."""
    if not len(gt) or not len(pred):
        return np.zeros((len(gt), len(pred)))
    if kind == "bev":
        a = np.array([r.location[[0, 2]] for r in gt])
        b = np.array([r.location[[0, 2]] for r in pred])
        d = np.linalg.norm(a[:, None] - b[None], axis=2)
        return np.clip(1.0 - d / (2.0 * threshold), 0.0, 1.0)
    if kind == "iou":  # a row without a 2D box (x1 = -1) cannot be matched
        s = box_iou(np.array([r.bbox_xyxy for r in gt]), np.array([r.bbox_xyxy for r in pred]))
        s[[not r.has_box for r in gt], :] = 0.0
        s[:, [not r.has_box for r in pred]] = 0.0
        return s
    raise ValueError(f"unknown similarity {kind!r} (bev or iou)")


def _by_frame(rows: Sequence[KittiTrackingRow], classes: Sequence[str] | None) -> dict[int, list[KittiTrackingRow]]:
    out: dict[int, list[KittiTrackingRow]] = {}
    for r in rows:
        if r.type == "DontCare" or r.track_id < 0:
            continue
        if classes is not None and r.type not in classes:
            continue
        out.setdefault(r.frame, []).append(r)
    return out


def evaluate(gt_rows: Sequence[KittiTrackingRow], pred_rows: Sequence[KittiTrackingRow], similarity: str = "bev",
             threshold: float | None = None, classes: Sequence[str] | None = None, max_range_m: float = 30.0,
             hota_backend: str = "builtin", matches_out: list | None = None) -> TrackingMetrics:
    """MOTA, IDF1 (motmetrics), HOTA and the trajectory error of one sequence of KITTI rows.

    ``threshold``: 2.0 m for "bev", 0.5 for "iou" when None. ``classes``: KITTI types to keep (all but
    DontCare when None); rows with track ID -1 are ignored. Frames are the union of both files' frames.
    ``matches_out``: when a list is given, every MOTA match (MATCH and SWITCH events, any range) is
    appended to it as ``(frame, gt_track_id, pred_track_id)``, so a caller can score the matched pairs
    in another frame (e.g. the world-frame trajectory error of a capture).
    """
    import motmetrics as mm

    if threshold is None:
        threshold = 2.0 if similarity == "bev" else 0.5
    if similarity == "iou" and not 0 < threshold <= 1:
        raise ValueError("IoU threshold must be in (0, 1]")
    g_frames, p_frames = _by_frame(gt_rows, classes), _by_frame(pred_rows, classes)
    if similarity == "iou":
        for what, fr in (("ground truth", g_frames), ("prediction", p_frames)):
            rows = [r for v in fr.values() for r in v]
            if rows and not any(r.has_box for r in rows):
                raise ValueError(f"the {what} has no 2D boxes: use the bev similarity")
    frames = sorted(set(g_frames) | set(p_frames))
    acc = mm.MOTAccumulator(auto_id=False)
    gi, pi, sims = [], [], []
    for f in frames:
        g, p = g_frames.get(f, []), p_frames.get(f, [])
        s = similarity_matrix(g, p, similarity, threshold)
        if similarity == "iou":
            # motmetrics distance 1 - IoU, matchable when IoU >= threshold
            dist = np.where(s >= threshold - 1e-12, 1.0 - s, np.nan)
            s_h = s
        else:
            dist = np.where(s >= 0.5 - 1e-12, 2.0 * threshold * (1.0 - s), np.nan)
            s_h = s
        acc.update([r.track_id for r in g], [r.track_id for r in p], dist, frameid=f)
        gi.append(np.array([r.track_id for r in g], dtype=int))
        pi.append(np.array([r.track_id for r in p], dtype=int))
        sims.append(s_h)
    mh = mm.metrics.create()
    names = ["mota", "idf1", "num_switches", "num_false_positives", "num_misses", "num_objects",
             "num_predictions", "num_unique_objects"]
    summ = mh.compute(acc, metrics=names, name="seq")
    row = summ.loc["seq"]
    h = hota(gi, pi, sims, backend=hota_backend) if frames else None

    # trajectory error over matches (MATCH and SWITCH events) with the ground truth near the camera
    ev = acc.mot_events
    lookup_g = {(r.frame, r.track_id): r for rows in g_frames.values() for r in rows}
    lookup_p = {(r.frame, r.track_id): r for rows in p_frames.values() for r in rows}
    err2 = []
    if len(ev):
        m = ev[ev["Type"].isin(["MATCH", "SWITCH"])]
        for (f, _), e in m.iterrows():
            rg, rp = lookup_g[(int(f), int(e["OId"]))], lookup_p[(int(f), int(e["HId"]))]
            if matches_out is not None:
                matches_out.append((int(f), int(e["OId"]), int(e["HId"])))
            if np.hypot(rg.location[0], rg.location[2]) <= max_range_m:
                err2.append(float(np.sum((rg.location - rp.location) ** 2)))
    pred_tracks = {r.track_id for rows in p_frames.values() for r in rows}
    return TrackingMetrics(
        mota=float(row["mota"]) if frames else float("nan"), idf1=float(row["idf1"]) if frames else float("nan"),
        hota=h.hota if h else float("nan"), deta=h.deta if h else float("nan"),
        assa=h.assa if h else float("nan"), loca=h.loca if h else float("nan"),
        num_switches=int(row["num_switches"]), num_false_positives=int(row["num_false_positives"]),
        num_misses=int(row["num_misses"]), num_gt=int(row["num_objects"]), num_pred=int(row["num_predictions"]),
        num_gt_tracks=int(row["num_unique_objects"]), num_pred_tracks=len(pred_tracks),
        traj_rms_m=float(np.sqrt(np.mean(err2))) if err2 else float("nan"), traj_count=len(err2),
        similarity=similarity, threshold=float(threshold), max_range_m=float(max_range_m))
