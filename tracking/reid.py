"""Re-identification after the fact: a track that ended (its vehicle missed for longer than the
tracker's ``max_age``, or found again outside its gate) is joined to a track that starts after it
where the second is where the first would have driven to and looks like the same vehicle.

Evidence per candidate pair (A ended at its last observation, B starts up to ``reid_max_gap_s``
later):

* 3D position: A's last filtered state predicted to B's first time with the motion model; the BEV
  distance to B's first state, in units of a gate that grows with the predicted uncertainty
  (``gate_sigma`` standard deviations, between ``reid_gate_min_m`` and ``reid_gate_max_m``);
* shape: the fused dimensions (length, width, height) differ by at most ``reid_max_dim_diff_m`` per
  axis, and the fused PCA shape coefficients by at most ``reid_max_shape_dist`` (Euclidean);
* appearance, where both tracks have textures: the colour histograms of their observed texels have
  a Bhattacharyya coefficient of at least ``reid_min_colour_sim``.

Pairs are accepted greedily, cheapest first (gated distance plus the normalised shape distance), each
track at most once as predecessor and once as successor, so chains A -> B -> C form. A chain becomes
one record: the gap is filled with predicted steps (as if the tracker had coasted through it) and the
successor's yaw is moved onto the predecessor's branch (2 pi, or pi where it started turned round).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracking import kalman
from tracking.config import TrackerConfig
from tracking.fusion import majority_template
from tracking.tracker import HistoryStep, TrackRecord

HIST_BINS = 4
"""Colour histogram bins per RGB channel (64 bins)."""


@dataclass(frozen=True)
class _Summary:
    first: int
    """Index of the first history step (always observed)."""
    last: int
    """Index of the last observed history step."""
    dims: np.ndarray | None
    shape: np.ndarray | None
    colour: np.ndarray | None
    template: str = "car"
    """The record's template (``tracking.fusion.majority_template``): ``shape`` is in its shape space."""


def colour_histogram(textures) -> np.ndarray | None:
    """(64,) normalised RGB histogram of the observed texels (source 1) of some
    :class:`core.types.VehicleTexture`, weighted by their confidence; None without any."""
    hist = np.zeros(HIST_BINS ** 3)
    for t in textures:
        if t is None:
            continue
        sel = t.source == 1
        if not sel.any():
            continue
        q = (t.atlas[sel].astype(np.int64) * HIST_BINS) // 256
        idx = (q[:, 0] * HIST_BINS + q[:, 1]) * HIST_BINS + q[:, 2]
        hist += np.bincount(idx, weights=np.maximum(t.confidence[sel], 1e-3), minlength=HIST_BINS ** 3)
    s = hist.sum()
    return hist / s if s > 0 else None


def _summary(r: TrackRecord) -> _Summary:
    everything = [s.observation for s in r.history if s.observation is not None]
    template = majority_template(everything)
    # Coefficients of two templates live in two shape spaces: the record's template's observations only.
    obs = [o for o in everything if o.template == template]
    conf = np.array([max(o.confidence, 1e-6) for o in obs])
    dims = [(o.dimensions_lwh, c) for o, c in zip(obs, conf) if o.dimensions_lwh is not None]
    shape = [(o.shape_coeffs, c) for o, c in zip(obs, conf) if o.shape_coeffs is not None]

    def mean(pairs):
        if not pairs:
            return None
        w = np.array([c for _, c in pairs])
        return np.tensordot(w / w.sum(), np.stack([np.asarray(v, np.float64) for v, _ in pairs]), axes=1)

    last = max(k for k, s in enumerate(r.history) if s.observation is not None)
    return _Summary(0, last, mean(dims), mean(shape), colour_histogram(o.texture for o in everything), template)


def _gated_distance(ha: HistoryStep, hb: HistoryStep, cfg: TrackerConfig) -> float | None:
    """Distance, in gates, of a later track's first step ``hb`` from an earlier one's last observed
    step ``ha`` predicted to its time; None where ``hb`` is not after ``ha`` within the gap, or
    outside the gate."""
    dt = hb.time_s - ha.time_s
    if hb.frame_index <= ha.frame_index or dt > cfg.reid_max_gap_s:
        return None
    x, P = kalman.predict(ha.x_post, ha.P_post, dt, cfg)
    S = P[:2, :2] + hb.P_post[:2, :2]
    lam, vec = np.linalg.eigh(S)
    radius = np.clip(cfg.gate_sigma * np.sqrt(np.maximum(lam, 0.0)), cfg.reid_gate_min_m, cfg.reid_gate_max_m)
    d = float(np.linalg.norm((vec.T @ (hb.x_post[:2] - x[:2])) / radius))
    return None if d > 1.0 else d


def _link_cost(a: TrackRecord, sa: _Summary, b: TrackRecord, sb: _Summary, cfg: TrackerConfig) -> float | None:
    """Cost of continuing ``a`` with ``b``, or None where they cannot be one vehicle."""
    d = _gated_distance(a.history[sa.last], b.history[sb.first], cfg)
    if d is None:
        return None
    cost = d
    if sa.dims is not None and sb.dims is not None:
        dd = float(np.max(np.abs(sa.dims - sb.dims)))
        if dd > cfg.reid_max_dim_diff_m:
            return None
        cost += dd / cfg.reid_max_dim_diff_m
    if (sa.shape is not None and sb.shape is not None and sa.template == sb.template
            and len(sa.shape) == len(sb.shape) and len(sa.shape)):
        ds = float(np.linalg.norm(sa.shape - sb.shape))
        if ds > cfg.reid_max_shape_dist:
            return None
        cost += ds / cfg.reid_max_shape_dist
    if sa.colour is not None and sb.colour is not None:
        sim = float(np.sum(np.sqrt(sa.colour * sb.colour)))
        if sim < cfg.reid_min_colour_sim:
            return None
        cost += (1.0 - sim) / max(1.0 - cfg.reid_min_colour_sim, 1e-6)
    return cost


def _append(a: TrackRecord, b: TrackRecord, cfg: TrackerConfig) -> None:
    """Append ``b``'s history to ``a`` (trimmed to its last observation), coasting through the gap."""
    last = max(k for k, s in enumerate(a.history) if s.observation is not None)
    del a.history[last + 1:]
    x, P, t = a.history[-1].x_post, a.history[-1].P_post, a.history[-1].time_s
    b0 = b.history[0]
    # yaw of b onto a's branch: the same 2 pi branch, turned by pi where b started the wrong way round
    x_end, _ = kalman.predict(x, P, b0.time_s - t, cfg)
    target, flipped = kalman.correct_yaw(float(b0.x_post[3]), float(x_end[3]))
    shift = target - float(b0.x_post[3])
    frame_dt = (b0.time_s - t) / (b0.frame_index - a.history[-1].frame_index)
    for f in range(a.history[-1].frame_index + 1, b0.frame_index):
        F = kalman.transition(frame_dt)
        x, P = kalman.predict(x, P, frame_dt, cfg)
        t += frame_dt
        a.history.append(HistoryStep(f, t, F, x, P, x, P, None))
    dt = b0.time_s - t
    x_pr, P_pr = kalman.predict(x, P, dt, cfg)
    for k, s in enumerate(b.history):
        xp, xq = s.x_post.copy(), s.x_prior.copy()
        xp[3] += shift
        xq[3] += shift
        if k == 0:
            a.history.append(HistoryStep(s.frame_index, s.time_s, kalman.transition(dt), x_pr, P_pr, xp, s.P_post,
                                         s.observation, s.observation_index, s.flipped != flipped))
        else:
            a.history.append(HistoryStep(s.frame_index, s.time_s, s.F, xq, s.P_prior, xp, s.P_post, s.observation,
                                         s.observation_index, s.flipped != flipped if s.observation else False))
    a.hits += b.hits
    a.x, a.P, a.time_s = a.history[-1].x_post, a.history[-1].P_post, a.history[-1].time_s


def stitch(records: list[TrackRecord], cfg: TrackerConfig) -> list[TrackRecord]:
    """Confirmed records with re-identified ones joined (see the module docstring), in ID order.

    The joined records are new objects; the tracker's own records are left as they are."""
    if cfg.reid_max_gap_s <= 0 or len(records) < 2:
        return list(records)
    summ = [_summary(r) for r in records]
    cands = []
    for i, (a, sa) in enumerate(zip(records, summ)):
        for j, (b, sb) in enumerate(zip(records, summ)):
            if i != j:
                c = _link_cost(a, sa, b, sb, cfg)
                if c is not None:
                    cands.append((c, i, j))
    succ: dict[int, int] = {}
    pred: dict[int, int] = {}
    for _, i, j in sorted(cands):
        if i in succ or j in pred:
            continue
        k = i  # no cycles: j must not already lead to i
        while k in pred:
            k = pred[k]
        if k == j:
            continue
        succ[i], pred[j] = j, i
    out = []
    for i, r in enumerate(records):
        if i in pred:
            continue
        if i not in succ:
            out.append(r)
            continue
        head = TrackRecord(key=r.key, x=r.x, P=r.P, time_s=r.time_s, track_id=r.track_id, hits=r.hits,
                           confirmed=True, alive=False, history=list(r.history))
        k = i
        while k in succ:
            k = succ[k]
            _append(head, records[k], cfg)
        out.append(head)
    return sorted(out, key=lambda r: r.track_id)


def _last_observed(r: TrackRecord) -> HistoryStep:
    return next(s for s in reversed(r.history) if s.observation is not None)


def _may_join(ended: TrackRecord, other: TrackRecord, cfg: TrackerConfig) -> bool:
    """Whether ``stitch`` could still pair an ended record with a live (or tentative) one, whatever the
    live one's future observations: as its predecessor (the live one starts after the ended one's last
    observation, within the gap and the gate) or as its successor (the live one has not been seen
    since before the ended one started)."""
    # The gate of the first pairing uses only steps that no longer change; the second is left open.
    return (_gated_distance(_last_observed(ended), other.history[0], cfg) is not None
            or _last_observed(other).frame_index < ended.history[0].frame_index)


def settled_groups(records: list[TrackRecord], time_s: float, cfg: TrackerConfig) -> list[list[TrackRecord]]:
    """The ended confirmed records of ``records`` (a tracker's, after its frame at ``time_s``) whose
    re-identification is settled, in groups: :func:`stitch` of one group gives the records it would
    give them in a stitch of every record of the whole stream, so each group can be finalized now
    and dropped from the tracker.

    Pairs are only ever joined within a connected group of possible pairs (``_link_cost``), so a group
    is settled once no record that is live, or starts later, can pair with any of its members: each
    member's last observation is ``reid_max_gap_s`` or more before ``time_s``, and no live record may
    still pair with one (:func:`_may_join`). Without re-identification every ended record is a group
    of its own."""
    ended = [r for r in records if r.confirmed and not r.alive]
    if cfg.online or cfg.reid_max_gap_s <= 0:
        return [[r] for r in sorted(ended, key=lambda r: r.track_id)]
    ended.sort(key=lambda r: r.track_id)
    live = [r for r in records if r.alive]
    summ = [_summary(r) for r in ended]
    parent = list(range(len(ended)))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i, (a, sa) in enumerate(zip(ended, summ)):
        for j, (b, sb) in enumerate(zip(ended, summ)):
            if i != j and _link_cost(a, sa, b, sb, cfg) is not None:
                parent[root(i)] = root(j)
    groups: dict[int, list[TrackRecord]] = {}
    for i, r in enumerate(ended):
        groups.setdefault(root(i), []).append(r)
    return [g for g in groups.values()
            if all(time_s - _last_observed(r).time_s >= cfg.reid_max_gap_s for r in g)
            and not any(_may_join(r, other, cfg) for r in g for other in live)]
