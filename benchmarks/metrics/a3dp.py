"""ApolloCar3D 6-DoF metrics A3DP-Abs and A3DP-Rel (docs/design.md#a3dp; paper appendix C).

Followed reference: ApolloScape dataset-api ``car_instance/eval_car_instances.py`` (class
``Detect3DEval``, itself derived from the COCO API) and ``utils/eval_utils.py`` (``pose_similarity``).

Procedure (per level c0 .. c9, loosest to strictest)
----------------------------------------------------
1. Per image, detections are sorted by score (stable sort, as the reference's ``mergesort``) and cut
   to the top ``max_dets`` (100). Ground truth outside the area range is "ignored" and sorted last.
2. Each detection, in score order, is matched to an unmatched ground-truth car that satisfies all
   three criteria, inclusive: shape similarity ``>= s``, translation distance ``<= t``, rotation
   distance ``<= r``. Among several candidates the reference's rule is kept: scanning ground truth in
   order, a later candidate replaces the current one when it is at least as good on all three
   measures (the running criterion is tightened to the current match); a match to a regular car is
   never replaced by an ignored one. No box IoU is involved.
3. Detections of all images are pooled and sorted by score (stable); cumulative TP / FP give recall
   ``tp / n_gt`` and precision ``tp / (tp + fp + eps)``; precision is made monotone (running max from
   the right) and sampled at the 101 recall points 0, 0.01, .., 1 with ``searchsorted(side="left")``;
   recall points beyond the reached recall count 0. AP = mean of the 101 samples, in percent.
4. "mean" = mean of the 10 level APs; c-l = c0; c-s = c5 (docs/design.md#a3dp).

Measures
--------
- translation: Abs ``||t - t*||_2`` (m); Rel ``||t - t*|| / ||t*||``.
- rotation: ``2 arccos(|q . q*|)`` in degrees (dot clipped to 1), quaternions of
  ``R = Rz(yaw) Ry(pitch) Rx(roll)`` from poses ``[roll, pitch, yaw, x, y, z]`` (the reference's
  ``euler_angles_to_quaternions``; it writes the dot as ``1 - ||q1 - q2||^2 / 2``, the same number).
- shape: a similarity matrix between car ids (the reference's ``sim_mat.txt``; without one, 1 when the
  ids are equal and 0 otherwise) or, where both cars carry a mesh (or a car id with a known mesh), the
  mean silhouette IoU of :mod:`benchmarks.metrics.silhouette`.

Thresholds
----------
``levels="paper"`` (default, docs/design.md#a3dp): shape linspace(0.5, 0.95, 10), Abs translation
linspace(2.8, 0.1, 10) m, Rel translation linspace(0.10, 0.01, 10), rotation linspace(30, 3, 10)
degrees (pi/6 .. pi/60). ``levels="official"``: the dataset-api's rotation linspace(50, 5, 10)
(an older variant). Results say which was used.

Matching, and deliberate deviations from the reference (each keeps the documented intent)
-------------------------------------------------------------------------------------------
- Matching resets the running (tightened) criterion per detection, as docs/design.md#a3dp has it and as
  the current reference does (fixed in 2018, "criterion should not change for dt"; checked on its 57
  fixture images: every match and AP identical). The July-2018 release reset it only once per level,
  so a detection had to beat the *previous detection's* match errors to match at all, which made
  results depend on unrelated cars; ``legacy_carry_over=True`` reproduces only that old release.
- Arithmetic is float64 (the reference casts poses to float32), so results on exact threshold
  boundaries can differ in the last bit.
- Images that appear only among the predictions or only in the ground truth are handled by the
  caller (:mod:`perceive.formats.apollo` treats a missing prediction file as an error); an
  image with ground truth and no detections contributes only misses.
- The reference also reports small/medium/large area splits and AR; only the "all" area range is
  reported here (``area_range`` can be set).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from benchmarks.metrics.silhouette import mean_silhouette_iou, render_silhouettes
from perceive.formats.apollo import CarInstance

NUM_LEVELS = 10
RECALL_POINTS = np.linspace(0.0, 1.0, 101)
"""COCO's 101 recall sample points."""
C_LOOSE = 0
C_STRICT = 5
"""Index of c-l and c-s among the 10 levels (docs/design.md#a3dp: c-s = c5 = 0.75, 1.3 m / 0.05, 15 deg)."""


@dataclass(frozen=True)
class Criterion:
    """One A3DP level: a detection is a true positive when all three hold (inclusive)."""

    shape: float
    """Minimum shape similarity in [0, 1]."""
    translation: float
    """Maximum translation distance: metres (Abs) or a fraction of the ground-truth distance (Rel)."""
    rotation_deg: float
    """Maximum rotation distance, degrees."""


def a3dp_criteria(mode: str = "abs", levels: str = "paper") -> tuple[Criterion, ...]:
    """The 10 criteria c0 (loosest) .. c9 (strictest) for ``mode`` 'abs'|'rel', ``levels`` 'paper'|'official'."""
    if mode not in ("abs", "rel"):
        raise ValueError(f"mode must be 'abs' or 'rel', got {mode!r}")
    if levels not in ("paper", "official"):
        raise ValueError(f"levels must be 'paper' or 'official', got {levels!r}")
    shape = np.linspace(0.5, 0.95, NUM_LEVELS)
    trans = np.linspace(2.8, 0.1, NUM_LEVELS) if mode == "abs" else np.linspace(0.10, 0.01, NUM_LEVELS)
    rot = np.linspace(30.0, 3.0, NUM_LEVELS) if levels == "paper" else np.linspace(50.0, 5.0, NUM_LEVELS)
    return tuple(Criterion(float(s), float(t), float(r)) for s, t, r in zip(shape, trans, rot))


@dataclass(frozen=True)
class ShapeConfig:
    """How shape similarity between a detection and a ground-truth car is obtained."""

    sim_matrix: np.ndarray | None = None
    """(K, K) similarity between car ids (dataset-api ``sim_mat.txt``, rows = detected id); None:
    1 when the ids are equal, else 0."""
    car_meshes: Mapping[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    """car_id -> (vertices (V, 3), faces (F, 3) 0-based), used when the other car has a mesh."""
    n_views: int = 10
    """Silhouette azimuths (docs/design.md#shape-similarity: 10 quick, 100 for reported numbers)."""
    image_size: int = 128
    """Silhouette resolution, pixels (128 quick)."""
    distance: float = 3.0
    """Camera distance from the mesh centre, metres."""
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """Vertical axis of the canonical frame the meshes are given in."""


@dataclass(frozen=True)
class A3DPResult:
    """A3DP of one run (all numbers in percent; NaN where there is no ground truth)."""

    mode: str
    """'abs' (metres) or 'rel' (fraction of the ground-truth distance)."""
    levels: str
    """'paper' (rotation 30..3 degrees) or 'official' (dataset-api: 50..5 degrees)."""
    criteria: tuple[Criterion, ...]
    """The 10 criteria c0..c9."""
    ap: tuple[float, ...]
    """AP per level c0..c9, percent."""
    recall: tuple[float, ...]
    """Recall reached at the end of the ranking per level, percent."""
    mean: float
    """Mean of the 10 level APs (the benchmark's headline number)."""
    c_l: float
    """AP at c0 (loose)."""
    c_s: float
    """AP at c5 (strict, docs/design.md#a3dp)."""
    num_gt: int
    """Ground-truth cars counted (not ignored)."""
    num_det: int
    """Detections evaluated (after the per-image top-``max_dets`` cut)."""
    num_images: int
    """Images evaluated."""
    matches_c0: tuple[tuple[str, int, int], ...] = ()
    """(image, detection index, ground-truth index) of every true positive at c0, indices into the
    caller's lists (for shape errors on matched cars); not part of :meth:`to_dict`."""

    def to_dict(self) -> dict:
        return {
            "mode": self.mode, "levels": self.levels, "mean": self.mean, "c-l": self.c_l, "c-s": self.c_s,
            "ap": list(self.ap), "recall": list(self.recall),
            "criteria": [{"shape": c.shape, "translation": c.translation, "rotation_deg": c.rotation_deg}
                         for c in self.criteria],
            "num_gt": self.num_gt, "num_det": self.num_det, "num_images": self.num_images,
        }


# ----------------------------------------------------------------------------------------------
# Measures
# ----------------------------------------------------------------------------------------------


def quaternions_from_euler(angles: np.ndarray) -> np.ndarray:
    """(N, 4) xyzw unit quaternions of (N, 3) ``[roll, pitch, yaw]``, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    a = np.asarray(angles, dtype=np.float64).reshape(-1, 3)
    if len(a) == 0:
        return np.zeros((0, 4))
    # intrinsic Z-Y'-X'' = Rz(yaw) @ Ry(pitch) @ Rx(roll)
    return Rotation.from_euler("ZYX", a[:, ::-1]).as_quat()


def rotation_distance_deg(angles_a: np.ndarray, angles_b: np.ndarray) -> np.ndarray:
    """(A, B) rotation distance ``2 arccos(|q_a . q_b|)`` in degrees between Euler-angle rows."""
    qa = quaternions_from_euler(angles_a)
    qb = quaternions_from_euler(angles_b)
    dot = np.abs(qa @ qb.T)
    return np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0)))


def translation_distance(t_det: np.ndarray, t_gt: np.ndarray, relative: bool = False) -> np.ndarray:
    """(D, G) ``||t_d - t_g||`` (metres) or, ``relative``, that divided by ``||t_g||``."""
    td = np.asarray(t_det, dtype=np.float64).reshape(-1, 3)
    tg = np.asarray(t_gt, dtype=np.float64).reshape(-1, 3)
    d = np.linalg.norm(td[:, None, :] - tg[None, :, :], axis=2)
    if relative:
        norm = np.linalg.norm(tg, axis=1)[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.where(norm > 0, d / np.where(norm > 0, norm, 1.0), np.where(d > 0, np.inf, 0.0))
    return d


class _SilhouetteCache:
    """Silhouettes per mesh, rendered once per evaluation (a mesh appears in many pairs)."""

    def __init__(self, cfg: ShapeConfig):
        self.cfg = cfg
        self._by_key: dict[object, np.ndarray] = {}

    def get(self, key: object, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        if key not in self._by_key:
            c = self.cfg
            self._by_key[key] = render_silhouettes(vertices, faces, n_views=c.n_views, image_size=c.image_size,
                                                   distance=c.distance, up=c.up)
        return self._by_key[key]

    def of(self, car: CarInstance) -> np.ndarray | None:
        if car.has_mesh:
            return self.get(("mesh", id(car)), car.vertices, car.faces)
        if car.car_id is not None and car.car_id in self.cfg.car_meshes:
            v, f = self.cfg.car_meshes[car.car_id]
            return self.get(("id", car.car_id), v, f)
        return None


def shape_similarity(dets: Sequence[CarInstance], gts: Sequence[CarInstance], cfg: ShapeConfig,
                     cache: _SilhouetteCache | None = None) -> np.ndarray:
    """(D, G) shape similarity in [0, 1] (see module doc for the rule per pair)."""
    cache = cache or _SilhouetteCache(cfg)
    out = np.zeros((len(dets), len(gts)))
    for i, d in enumerate(dets):
        for j, g in enumerate(gts):
            if not d.has_mesh and not g.has_mesh:
                if cfg.sim_matrix is not None:
                    k = cfg.sim_matrix.shape[0]
                    if not (0 <= d.car_id < k and 0 <= g.car_id < k):
                        raise ValueError(f"car_id {d.car_id} or {g.car_id} outside the {k}x{k} similarity matrix")
                    out[i, j] = cfg.sim_matrix[d.car_id, g.car_id]
                else:
                    out[i, j] = 1.0 if d.car_id == g.car_id else 0.0
                continue
            sd, sg = cache.of(d), cache.of(g)
            if sd is None or sg is None:
                missing = d if sd is None else g
                raise ValueError(f"car_id {missing.car_id} has no mesh to compare with a predicted mesh; "
                                 "give the car models (car_meshes)")
            out[i, j] = mean_silhouette_iou(sd, sg)
    return out


def pose_similarity(dets: Sequence[CarInstance], gts: Sequence[CarInstance], mode: str = "abs",
                    shape: ShapeConfig | None = None, cache: _SilhouetteCache | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(shape similarity, translation distance, rotation distance in degrees), each (D, G)."""
    shape = shape or ShapeConfig()
    if not dets or not gts:
        z = np.zeros((len(dets), len(gts)))
        return z, z.copy(), z.copy()
    pd = np.stack([d.pose for d in dets])
    pg = np.stack([g.pose for g in gts])
    sim = shape_similarity(dets, gts, shape, cache)
    trans = translation_distance(pd[:, 3:], pg[:, 3:], relative=(mode == "rel"))
    rot = rotation_distance_deg(pd[:, :3], pg[:, :3])
    return sim, trans, rot


# ----------------------------------------------------------------------------------------------
# Matching and AP
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImageMatches:
    """Per-image matching result for every level (input to :func:`accumulate`)."""

    scores: np.ndarray
    """(D,) detection scores, sorted descending (top max_dets)."""
    matched: np.ndarray
    """(T, D) bool: detection matched a ground-truth car at level t."""
    det_ignore: np.ndarray
    """(T, D) bool: detection matched an ignored car, or unmatched outside the area range."""
    num_gt: int
    """Ground-truth cars that are not ignored."""
    det_index: np.ndarray
    """(D,) index of each (sorted) detection in the caller's detection list."""
    gt_index: np.ndarray
    """(T, D) index in the caller's ground-truth list of the matched car, -1 when unmatched."""


def match_image(sim: np.ndarray, trans: np.ndarray, rot: np.ndarray, scores: np.ndarray,
                gt_ignore: np.ndarray, det_out_of_area: np.ndarray, criteria: Sequence[Criterion],
                max_dets: int = 100, legacy_carry_over: bool = False) -> ImageMatches:
    """Greedy matching of one image at every level (module doc, step 2).

    ``sim``, ``trans``, ``rot`` are (D, G) in the detections' given order; ``scores`` (D,);
    ``gt_ignore`` (G,) bool; ``det_out_of_area`` (D,) bool. The criterion is reset per detection (the
    current reference); ``legacy_carry_over`` resets it once per level (the July-2018 release only).
    """
    scores = np.asarray(scores, dtype=np.float64)
    order = np.argsort(-scores, kind="mergesort")[:max_dets]
    gorder = np.argsort(np.asarray(gt_ignore, dtype=np.int64), kind="mergesort")
    S = np.asarray(sim)[np.ix_(order, gorder)]
    Tr = np.asarray(trans)[np.ix_(order, gorder)]
    Ro = np.asarray(rot)[np.ix_(order, gorder)]
    g_ig = np.asarray(gt_ignore, dtype=bool)[gorder]
    D, G, T = len(order), len(gorder), len(criteria)
    matched = np.zeros((T, D), dtype=bool)
    det_ig = np.zeros((T, D), dtype=bool)
    gt_idx = np.full((T, D), -1, dtype=np.int64)
    for ti, cri in enumerate(criteria):
        gt_taken = np.zeros(G, dtype=bool)
        cur_s, cur_t, cur_r = cri.shape, cri.translation, cri.rotation_deg
        for di in range(D):
            if not legacy_carry_over:
                cur_s, cur_t, cur_r = cri.shape, cri.translation, cri.rotation_deg
            m = -1
            for gi in range(G):
                if gt_taken[gi]:
                    continue
                if m > -1 and not g_ig[m] and g_ig[gi]:
                    break  # ignored cars come last; a regular match is never traded for one
                if not (S[di, gi] >= cur_s and Tr[di, gi] <= cur_t and Ro[di, gi] <= cur_r):
                    continue
                cur_s, cur_t, cur_r = S[di, gi], Tr[di, gi], Ro[di, gi]
                m = gi
            if m == -1:
                continue
            det_ig[ti, di] = g_ig[m]
            gt_taken[m] = True
            matched[ti, di] = True
            gt_idx[ti, di] = gorder[m]
    out_area = np.asarray(det_out_of_area, dtype=bool)[order]
    det_ig |= (~matched) & out_area[None, :]
    return ImageMatches(scores=scores[order], matched=matched, det_ignore=det_ig, num_gt=int((~g_ig).sum()),
                        det_index=order, gt_index=gt_idx)


def interpolated_ap(tp: np.ndarray, fp: np.ndarray, num_gt: int,
                    recall_points: np.ndarray = RECALL_POINTS) -> tuple[float, float]:
    """COCO-style AP (fraction, not percent) and final recall from score-ordered TP/FP flags.

    ``tp``, ``fp`` (N,) bool in descending score order (ignored detections removed or both False).
    Precision is made monotone and read at ``recall_points`` with ``searchsorted(side='left')``;
    recall points that are never reached contribute 0.
    """
    if num_gt <= 0:
        return float("nan"), float("nan")
    tp_c = np.cumsum(np.asarray(tp, dtype=np.float64))
    fp_c = np.cumsum(np.asarray(fp, dtype=np.float64))
    nd = len(tp_c)
    if nd == 0:
        return 0.0, 0.0
    rc = tp_c / num_gt
    pr = tp_c / (tp_c + fp_c + np.spacing(1))
    pr = np.maximum.accumulate(pr[::-1])[::-1]
    idx = np.searchsorted(rc, recall_points, side="left")
    q = np.where(idx < nd, pr[np.minimum(idx, nd - 1)], 0.0)
    return float(q.mean()), float(rc[-1])


def accumulate(images: Sequence[ImageMatches], n_levels: int) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Pool per-image matches by score; (AP per level, recall per level) as fractions, n_gt, n_det."""
    num_gt = sum(im.num_gt for im in images)
    if images:
        scores = np.concatenate([im.scores for im in images])
        matched = np.concatenate([im.matched for im in images], axis=1)
        ignore = np.concatenate([im.det_ignore for im in images], axis=1)
    else:
        scores, matched, ignore = np.zeros(0), np.zeros((n_levels, 0), bool), np.zeros((n_levels, 0), bool)
    order = np.argsort(-scores, kind="mergesort")
    matched, ignore = matched[:, order], ignore[:, order]
    aps = np.full(n_levels, np.nan)
    recalls = np.full(n_levels, np.nan)
    for t in range(n_levels):
        tp = matched[t] & ~ignore[t]
        fp = ~matched[t] & ~ignore[t]
        aps[t], recalls[t] = interpolated_ap(tp, fp, num_gt)
    return aps, recalls, num_gt, len(scores)


def a3dp_eval(preds: Mapping[str, Sequence[CarInstance]], gts: Mapping[str, Sequence[CarInstance]], *,
              mode: str = "abs", levels: str = "paper", shape: ShapeConfig | None = None,
              max_dets: int = 100, area_range: tuple[float, float] = (0.0, 1e10),
              legacy_carry_over: bool = False,
              similarity_fn: Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
              ) -> A3DPResult:
    """A3DP-Abs (``mode='abs'``) or A3DP-Rel (``mode='rel'``) over images keyed by name.

    Every ground-truth image is evaluated; an image missing from ``preds`` has no detections.
    Prediction images without ground truth are evaluated too (their detections are false positives).
    ``similarity_fn(dets, gts)`` may replace :func:`pose_similarity` (it must return three (D, G)).
    ``legacy_carry_over=True`` reproduces the July-2018 dataset-api release only (the criterion carried
    over between detections of a level); the default is what the current reference does.
    """
    criteria = a3dp_criteria(mode, levels)
    shape = shape or ShapeConfig()
    cache = _SilhouetteCache(shape)
    names = sorted(set(gts) | set(preds))
    per_image = []
    pairs: list[tuple[str, int, int]] = []
    lo, hi = area_range
    for name in names:
        g = list(gts.get(name, ()))
        d = list(preds.get(name, ()))
        if not g and not d:
            continue  # as the reference: an empty image adds nothing
        keep = np.arange(len(d))
        if similarity_fn is not None:
            sim, trans, rot = similarity_fn(d, g)
        else:
            # only the top max_dets detections need similarities
            keep = np.argsort([-x.score for x in d], kind="mergesort")[:max_dets]
            d = [d[i] for i in keep]
            sim, trans, rot = pose_similarity(d, g, mode, shape, cache)
        gt_ignore = np.array([not (lo <= x.area <= hi) for x in g], dtype=bool)
        det_out = np.array([not (lo <= x.area <= hi) for x in d], dtype=bool)
        im = match_image(sim, trans, rot, np.array([x.score for x in d]), gt_ignore, det_out,
                         criteria, max_dets=max_dets, legacy_carry_over=legacy_carry_over)
        per_image.append(im)
        for k in np.nonzero(im.matched[C_LOOSE] & ~im.det_ignore[C_LOOSE])[0]:
            pairs.append((name, int(keep[im.det_index[k]]), int(im.gt_index[C_LOOSE, k])))
    aps, recalls, num_gt, num_det = accumulate(per_image, len(criteria))
    aps_pct = tuple(float(a * 100.0) for a in aps)
    mean = float(np.mean(aps) * 100.0) if num_gt > 0 else float("nan")
    return A3DPResult(mode=mode, levels=levels, criteria=criteria, ap=aps_pct,
                      recall=tuple(float(r * 100.0) for r in recalls), mean=mean,
                      c_l=aps_pct[C_LOOSE], c_s=aps_pct[C_STRICT], num_gt=num_gt, num_det=num_det,
                      num_images=len(per_image), matches_c0=tuple(pairs))
