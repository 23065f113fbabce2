"""AB3DMOT's 3D protocol of KITTI tracking (Weng et al. 2020): CLEAR MOT with 3D box IoU and the
confidence sweep behind sAMOTA, AMOTA and AMOTP, as its ``scripts/KITTI/evaluate.py`` (a 3D
version of the KITTI devkit) scores class car.

Per frame the ground-truth cars and vans are matched to the result boxes by the Hungarian algorithm
on 1 - 3D IoU, pairs under IoU 0.25 refused. As in the devkit: a ground-truth box that is a van,
occluded more than 2 or truncated at all is ignored (neither miss nor hit); an unmatched result box
at most 25 px tall or more than half inside a DontCare region is ignored; ID switches and
fragmentations are counted along each ground-truth trajectory, skipping ignored frames.

The sweep: each result track's score is the mean of its rows' scores (per sequence); the scores of
the true positives of the unthresholded run set 40 thresholds at recalls 1/40 .. 40/40 (fewer where the
result never reaches them); at recall r, sMOTA_r = clip(1 - (FN + FP + IDSW - (1 - r) GT) / (r GT),
0, 1), and sAMOTA = sum of sMOTA_r / 40 (a recall never reached scores 0), AMOTA likewise of MOTA.

Differences from the script, none of which change a count on a well-formed file: each threshold
starts from fresh match flags (the script keeps a result box's ``valid`` flag from earlier
thresholds), and assignment is :func:`scipy.optimize.linear_sum_assignment` instead of ``munkres``.

Protocol: docs/design.md#kitti-tracking-protocol.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from core.geometry import box_area, box_intersection, kitti_box3d_iou

MIN_OVERLAP = 0.25
MIN_HEIGHT_PX = 25.0
MAX_OCCLUSION = 2
MAX_TRUNCATION = 0
N_RECALL_POINTS = 40


@dataclass(frozen=True)
class Kitti3DScores:
    """Scores of AB3DMOT's 3D protocol over all sequences (class car)."""

    samota: float
    """Scaled AMOTA in [0, 1]: the mean of sMOTA over the 40 recall points."""
    amota: float
    amotp: float
    mota: float
    """Best MOTA over the sweep's thresholds (the script's single-threshold figure)."""
    best_threshold: float
    """Mean track score threshold of the best MOTA."""
    max_recall: float
    """Recall with no threshold."""
    idsw: int
    """ID switches at the best-MOTA threshold."""
    fp: int
    fn: int

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class _Frame:
    """One frame of one sequence with the result rows already compared to the ground truth."""

    gt_ids: np.ndarray
    """(G,) ground-truth track IDs (cars and vans)."""
    gt_ignore: np.ndarray
    """(G,) bool: van, occluded over 2 or truncated (never a miss or a hit)."""
    gt_trunc: np.ndarray
    """(G,) truncation (ID switches are only counted on untruncated boxes, as the script does)."""
    trk_ids: np.ndarray
    """(T,) result track IDs."""
    trk_cost: np.ndarray
    """(G, T) 1 - 3D IoU."""
    trk_may_ignore: np.ndarray
    """(T,) bool: ignored if left unmatched (at most 25 px tall, a van, or half inside DontCare)."""


def _prepare_frame(gt: list, dc: list, trk: list) -> _Frame:
    def box7(r):
        return np.array([*r.dims_hwl, *r.location, r.rotation_y], dtype=np.float64)

    cost = np.array([[1.0 - kitti_box3d_iou(box7(g), box7(t))[0] for t in trk] for g in gt]).reshape(len(gt), len(trk))
    tb = np.array([r.bbox_xyxy for r in trk], dtype=np.float64).reshape(-1, 4)
    may = (tb[:, 3] - tb[:, 1] <= MIN_HEIGHT_PX) | np.array([r.type.lower() == "van" for r in trk], bool)
    if dc and len(trk):
        db = np.array([r.bbox_xyxy for r in dc], dtype=np.float64)
        inside = box_intersection(tb, db) / np.maximum(box_area(tb), 1e-12)[:, None]
        may |= np.any(inside > 0.5, axis=1)
    return _Frame(
        gt_ids=np.array([r.track_id for r in gt], int),
        gt_ignore=np.array([r.occluded > MAX_OCCLUSION or r.truncated > MAX_TRUNCATION or r.type.lower() == "van"
                            for r in gt], bool),
        gt_trunc=np.array([r.truncated for r in gt], float), trk_ids=np.array([r.track_id for r in trk], int),
        trk_cost=cost, trk_may_ignore=may)


def prepare(gt_rows: dict[str, list], result_rows: dict[str, list], seqmap: list[tuple[str, int]]):
    """Per sequence: (frames, mean score per result track ID), ready for :func:`clear_3d`."""
    seqs = []
    for seq, n in seqmap:
        gt_by_f, dc_by_f, trk_by_f = defaultdict(list), defaultdict(list), defaultdict(list)
        for r in gt_rows[seq]:
            t = r.type.lower()
            if t == "dontcare":
                dc_by_f[r.frame].append(r)
            elif t in ("car", "van") and r.track_id != -1:
                gt_by_f[r.frame].append(r)
        scores = defaultdict(list)
        for r in result_rows[seq]:
            if r.type.lower() in ("car", "van"):
                trk_by_f[r.frame].append(r)
                scores[r.track_id].append(-1.0 if r.score is None else float(r.score))
        n = max([n] + [f + 1 for f in gt_by_f])
        frames = [_prepare_frame(gt_by_f[f], dc_by_f[f], trk_by_f[f]) for f in range(n)]
        seqs.append((frames, {k: float(np.mean(v)) for k, v in scores.items()}))
    return seqs


@dataclass
class _Counts:
    tp: int = 0
    """True positives, ignored ones included (as the script counts them: recall uses this)."""
    fn: int = 0
    fp: int = 0
    n_gt: int = 0
    """Ground-truth boxes that are neither ignored nor matched-and-ignored."""
    overlap: float = 0.0
    """Sum of the 3D IoU of the true positives (ignored ones included, as the script's MOTP)."""
    idsw: int = 0


def _frame_counts(fr: _Frame, keep: np.ndarray, c: _Counts, traj: dict, ign: dict) -> list[int]:
    """Add one frame's matches to ``c`` and the ground-truth trajectories ``traj`` / ``ign``;
    returns the kept result rows that are true positives (indices among the kept ones)."""
    hits = []
    cost = fr.trk_cost[:, keep]
    ids, may_ignore = fr.trk_ids[keep], fr.trk_may_ignore[keep]
    g = len(fr.gt_ids)
    matched_trk = np.full(g, -1)
    valid = np.zeros(len(ids), bool)
    if g and len(ids):
        gated = np.where(cost <= 1 - MIN_OVERLAP, cost, 1e9)
        for r, k in zip(*linear_sum_assignment(gated)):
            if gated[r, k] < 1e9:
                matched_trk[r], valid[k] = ids[k], True
                c.overlap += 1 - cost[r, k]
                hits.append(int(k))
    c.tp += int(valid.sum())
    n_ign_trk = int(np.sum(may_ignore & ~valid))
    ign_fn = int(np.sum(fr.gt_ignore & (matched_trk < 0)))
    ign_tp = int(np.sum(fr.gt_ignore & (matched_trk >= 0)))
    c.n_gt += g - ign_fn - ign_tp
    c.fn += int(np.sum(matched_trk < 0)) - ign_fn
    c.fp += len(ids) - (int(valid.sum()) - ign_tp) - n_ign_trk - ign_tp
    for r, gid in enumerate(fr.gt_ids):
        traj[gid].append(int(matched_trk[r]))
        ign[gid].append(bool(fr.gt_ignore[r]))
    return hits


def _id_switches(traj: list[int], ign: list[bool]) -> int:
    """ID switches along one ground-truth trajectory (the devkit's rule: an ignored frame breaks the
    chain, a switch needs the track in this frame and the previous one)."""
    n, last = 0, traj[0]
    for f in range(1, len(traj)):
        if ign[f]:
            last = -1
            continue
        if last != traj[f] and last != -1 and traj[f] != -1 and traj[f - 1] != -1:
            n += 1
        if traj[f] != -1:
            last = traj[f]
    return n


def clear_3d(seqs, threshold: float = -np.inf) -> tuple[_Counts, list[float]]:
    """CLEAR counts with the tracks whose mean score is under ``threshold`` removed, and the track
    scores of the true positives."""
    c = _Counts()
    scores = []
    for frames, track_score in seqs:
        traj, ign = defaultdict(list), defaultdict(list)
        for fr in frames:
            keep = np.array([track_score[t] >= threshold for t in fr.trk_ids], bool).reshape(-1)
            kept_ids = fr.trk_ids[keep]
            scores += [track_score[kept_ids[k]] for k in _frame_counts(fr, keep, c, traj, ign)]
        c.idsw += sum(_id_switches(traj[g], ign[g]) for g in traj if not all(ign[g]))
    return c, scores


def recall_thresholds(scores: list[float], num_gt: int, n_points: int = N_RECALL_POINTS) -> tuple[list, list]:
    """(thresholds, recalls): the true-positive scores nearest to recalls 1/n .. n/n (AB3DMOT's
    ``getThresholds``; the zero-recall point is dropped)."""
    s = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    current, thresholds, recalls = 0.0, [], []
    for i, score in enumerate(s):
        left = (i + 1) / num_gt
        right = (i + 2) / num_gt if i < len(s) - 1 else left
        if (right - current) < (current - left) and i < len(s) - 1:
            continue
        thresholds.append(float(score))
        recalls.append(current)
        current += 1.0 / n_points
    return thresholds[1:], recalls[1:]


def _mota(c: _Counts) -> float:
    return 1.0 - (c.fn + c.fp + c.idsw) / c.n_gt if c.n_gt else -np.inf


def evaluate_kitti_3d(gt_rows: dict[str, list], result_rows: dict[str, list],
                      seqmap: list[tuple[str, int]]) -> Kitti3DScores:
    """sAMOTA, AMOTA, AMOTP and the best single-threshold MOTA of the result rows (per sequence,
    :class:`perceive.formats.kitti_tracking.KittiTrackingRow` with scores) against the labels."""
    seqs = prepare(gt_rows, result_rows, seqmap)
    c0, scores = clear_3d(seqs)
    thresholds, recalls = recall_thresholds(scores, c0.tp + c0.fn)
    smota = mota = motp = 0.0
    best = (-np.inf, -np.inf, c0)
    for thr, r in zip(thresholds, recalls):
        c, _ = clear_3d(seqs, thr)
        m = _mota(c)
        smota += min(1.0, max(0.0, 1.0 - (c.fn + c.fp + c.idsw - (1 - r) * c.n_gt) / (r * c.n_gt)))
        mota += m
        motp += c.overlap / c.tp if c.tp else 0.0
        if m > best[0]:
            best = (m, thr, c)
    m, thr, c = best
    return Kitti3DScores(samota=smota / N_RECALL_POINTS, amota=mota / N_RECALL_POINTS, amotp=float(motp / N_RECALL_POINTS),
                         mota=float(m), best_threshold=float(thr), max_recall=c0.tp / max(c0.tp + c0.fn, 1),
                         idsw=c.idsw, fp=c.fp, fn=c.fn)
