"""Texture completion in the paper's order (§7.2, eq. 7, Fig. "TexturePipeline"):

1. **part-level**: holes in a part that is partly seen are filled from that part's own visible
   texels. Per (part, material) the colour of the template prior is transferred to the observed
   colour (a per-channel gain in linear RGB, so a seen door's paint fills its hidden paint and a
   seen window its hidden glass), then blended seamlessly into the seen texels by a Poisson solve;
2. **symmetric**: a texel whose left/right mirror texel (``vehicle_model.atlas.mirror_texel_map``)
   was seen takes the mirror's colour when that is more confident than what it has; the copied
   region is then Poisson-blended (guidance: the mirrored texture's gradients; boundary: the
   texels already reconstructed), so copies meet their neighbours without seams;
3. **prior**: everything still empty is solved by gradient-domain (Poisson) filling, eq. 7: the
   guidance gradients ``g_i`` are those of the template's prior appearance, colour-transferred to
   this vehicle (per-material gains from the observed texels, a global brightness gain for
   materials never seen), and the Dirichlet boundary is the reconstructed texels. The texel graph
   links charts across their seams on the surface, so a hidden part is constrained by the parts
   around it even though its chart is an island in the atlas.

All arrays here are per chart texel (texel numbers of :class:`perceive.texture.layout.TexelLayout`),
colours sRGB floats in 0..255.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import splu

from perceive.texture.layout import TexelLayout

EMPTY, VISIBLE, PART, SYMMETRIC, PRIOR = 0, 1, 2, 3, 4
STAGE_NAMES = ("visible", "part", "symmetric", "prior")


@dataclass
class TexelState:
    """Mutable per-texel reconstruction state."""

    rgb: np.ndarray
    """(N, 3) float64 sRGB 0..255."""
    confidence: np.ndarray
    """(N,) float64."""
    source: np.ndarray
    """(N,) uint8 stage (EMPTY .. PRIOR)."""

    def copy(self) -> TexelState:
        return TexelState(self.rgb.copy(), self.confidence.copy(), self.source.copy())


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(x, np.float64) / 255.0, 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(x, np.float64), 0.0, 1.0)
    return 255.0 * np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)


def _gain(obs_lin: np.ndarray, prior_lin: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """(3,) per-channel gain mean(obs) / mean(prior) (weighted), clipped to a sane range."""
    w = np.ones(len(obs_lin)) if w is None else w
    num = (obs_lin * w[:, None]).sum(0)
    den = (prior_lin * w[:, None]).sum(0)
    return np.clip(num / np.maximum(den, 1e-6), 0.01, 100.0)


# --------------------------------------------------------------------------------------------
# Gradient-domain solve on the texel graph
# --------------------------------------------------------------------------------------------


def poisson_fill(layout: TexelLayout, unknown: np.ndarray, known: np.ndarray, values: np.ndarray,
                 guide: np.ndarray, eps: float = 1e-4) -> np.ndarray:
    """Solve min sum_{edges (i, j)} ((x_i - x_j) - (G_i - G_j))^2 over the ``unknown`` texels with
    x fixed to ``values`` on the ``known`` ones (Dirichlet), edges to texels in neither set dropped
    (Neumann). A small ``eps`` (x - G)^2 term keeps components without any known neighbour at the
    guidance ``G`` itself. Returns (n_unknown, C) values for ``np.flatnonzero(unknown)``.

    ``values``, ``guide``: (N, C). The solve is on the offset d = x - G (a harmonic interpolation of
    the boundary offsets), all colour channels with one sparse LU factorisation.
    """
    U = np.flatnonzero(unknown)
    if len(U) == 0:
        return np.zeros((0, values.shape[1]))
    active = unknown | known
    d_known = np.zeros(values.shape, np.float64)
    d_known[known] = values[known] - guide[known]
    e = layout.edges
    e = e[active[e[:, 0]] & active[e[:, 1]]]
    d = _solve_offsets(e, unknown, d_known, eps)
    return guide[U] + d


def poisson_fill_coarse(fine: TexelLayout, coarse: TexelLayout, unknown: np.ndarray, known: np.ndarray,
                        values: np.ndarray, guide: np.ndarray, eps: float = 1e-4, smooth_iters: int = 20) -> np.ndarray:
    """:func:`poisson_fill` with the offset field solved on ``coarse`` (a layout at half the
    resolution) and brought back to the texels: the offset d = x - G is harmonic, hence smooth, so
    a coarse solve loses little while the texel detail comes from the full-resolution guidance G.
    A coarse texel is known when any of its texels is (mean offset of those). A few Jacobi sweeps
    on the texel graph then remove the blockiness and match the boundary exactly."""
    from perceive.texture.layout import coarse_parent

    U = np.flatnonzero(unknown)
    if len(U) == 0:
        return np.zeros((0, values.shape[1]))
    parent = coarse_parent(fine, coarse)
    nc = len(coarse.rows)
    C = values.shape[1]
    d_known = np.zeros(values.shape, np.float64)
    d_known[known] = values[known] - guide[known]
    kw = known.astype(np.float64)
    cnt_k = np.bincount(parent, weights=kw, minlength=nc)
    cnt_u = np.bincount(parent, weights=unknown.astype(np.float64), minlength=nc)
    c_known = cnt_k > 0
    c_unknown = (cnt_u > 0) & ~c_known
    c_d = np.stack([np.bincount(parent, weights=d_known[:, ch] * kw, minlength=nc) / np.maximum(cnt_k, 1)
                    for ch in range(C)], axis=1)
    ce = coarse.edges
    act = c_known | c_unknown
    ce = ce[act[ce[:, 0]] & act[ce[:, 1]]]
    c_full = c_d.copy()
    if c_unknown.any():
        c_full[c_unknown] = _solve_offsets(ce, c_unknown, c_d, eps)
    d = c_full[parent[U]]
    if smooth_iters > 0:
        active = unknown | known
        e = fine.edges
        e = e[active[e[:, 0]] & active[e[:, 1]]]
        off, diag, rhs = _system(e, unknown, d_known, eps)
        inv = 1.0 / diag
        for _ in range(smooth_iters):
            d = d + 0.9 * ((rhs + off @ d) * inv[:, None] - d)
    return guide[U] + d


def fill_offsets(layout: TexelLayout, unknown: np.ndarray, known: np.ndarray, values: np.ndarray, guide: np.ndarray,
         eps: float = 1e-4, coarse: TexelLayout | None = None) -> np.ndarray:
    """:func:`poisson_fill_coarse` where a ``coarse`` layout is given, else :func:`poisson_fill`."""
    if coarse is not None:
        return poisson_fill_coarse(layout, coarse, unknown, known, values, guide, eps)
    return poisson_fill(layout, unknown, known, values, guide, eps)


def _system(e: np.ndarray, unknown: np.ndarray, d_known: np.ndarray, eps: float):
    """(A, rhs): A = L_UU + eps I over the unknown nodes, rhs = -L_UK d_K."""
    n = len(unknown)
    U = np.flatnonzero(unknown)
    pos = np.full(n, -1, np.int64)
    pos[U] = np.arange(len(U))
    e = e[unknown[e[:, 0]] | unknown[e[:, 1]]]
    i, j = e[:, 0], e[:, 1]
    deg = np.bincount(np.concatenate([i, j]), minlength=n)[U].astype(np.float64)
    rows, cols = [], []
    rhs = np.zeros((len(U), d_known.shape[1]))
    for a, b in ((i, j), (j, i)):
        ua = unknown[a]
        a_u, b_u = a[ua], b[ua]
        both = unknown[b_u]
        rows.append(pos[a_u[both]])
        cols.append(pos[b_u[both]])
        kb = ~both
        tgt = pos[a_u[kb]]
        for ch in range(rhs.shape[1]):
            rhs[:, ch] += np.bincount(tgt, weights=d_known[b_u[kb], ch], minlength=len(U))
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    off = sparse.coo_matrix((np.ones(len(r)), (r, c)), shape=(len(U), len(U))).tocsr()
    return off, deg + eps, rhs


def _solve_offsets(e, unknown, d_known, eps) -> np.ndarray:
    off, diag, rhs = _system(e, unknown, d_known, eps)
    A = (sparse.diags(diag) - off).tocsc()
    return splu(A, permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True}).solve(rhs)


# --------------------------------------------------------------------------------------------
# Stages
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CompletionConfig:
    part_min_visible: int = 40
    """A part needs this many seen texels (and ``part_min_fraction`` of its texels) to be filled
    from itself; a (part, material) pair needs ``part_min_material`` of its own."""
    part_min_fraction: float = 0.03
    part_min_material: int = 15
    part_confidence: float = 0.25
    """Confidence of a part-filled texel relative to the mean confidence of the seen texels used."""
    symmetric_confidence: float = 0.8
    """Confidence of a mirrored texel relative to its source (a mirror beats a part fill)."""
    blend_symmetric: bool = True
    """Poisson-blend the mirrored region into its reconstructed surroundings."""
    eps: float = 1e-4
    prior_solve_scale: int = 2
    """The prior stage solves its offset field at 1 / this resolution (1: exact, at texel
    resolution; 2: half resolution plus smoothing, about 4x faster)."""
    blend_solve_coarse: bool = True
    """The part and symmetric stages' Poisson blends solved like the prior stage's, on the coarse
    layout (where ``prior_solve_scale`` > 1 gives one) plus smoothing: their offset fields are
    harmonic too, and the full-resolution factorisations were most of the completion's time."""


def part_completion(state: TexelState, layout: TexelLayout, prior_rgb: np.ndarray,
                    cfg: CompletionConfig = CompletionConfig(), coarse: TexelLayout | None = None) -> TexelState:
    """Stage 2: fill holes of partly seen parts from their own visible texels."""
    out = state.copy()
    seen = state.source == VISIBLE
    empty = state.source == EMPTY
    prior_lin = srgb_to_linear(prior_rgb)
    obs_lin = srgb_to_linear(state.rgb)
    target = np.zeros_like(out.rgb)
    fill = np.zeros(len(layout.rows), bool)
    defined = np.zeros(len(layout.rows), bool)
    conf_fill = np.zeros(len(layout.rows))
    for p in np.unique(layout.part):
        sel = layout.part == p
        vis = sel & seen
        nv = int(vis.sum())
        if nv < max(cfg.part_min_visible, cfg.part_min_fraction * sel.sum()):
            continue
        holes = sel & empty
        if not holes.any():
            continue
        mconf = float(state.confidence[vis].mean())
        for m in np.unique(layout.material[holes]):
            hm = holes & (layout.material == m)
            vm = vis & (layout.material == m)
            if vm.sum() < cfg.part_min_material:
                continue
            g = _gain(obs_lin[vm], prior_lin[vm], state.confidence[vm])
            both = hm | vm
            target[both] = linear_to_srgb(prior_lin[both] * g)
            defined[both] = True
            fill |= hm
            conf_fill[hm] = cfg.part_confidence * mconf
    if not fill.any():
        return out
    # Seamless: guidance = colour-transferred prior of the part, boundary = the seen texels.
    guide = np.where(defined[:, None], target, state.rgb)
    vals = fill_offsets(layout, fill, seen, state.rgb, guide, cfg.eps, coarse)
    out.rgb[fill] = np.clip(vals, 0, 255)
    out.confidence[fill] = conf_fill[fill]
    out.source[fill] = PART
    return out


def symmetric_completion(state: TexelState, layout: TexelLayout,
                         cfg: CompletionConfig = CompletionConfig(), coarse: TexelLayout | None = None) -> TexelState:
    """Stage 3: copy seen mirror texels where they beat the current content."""
    out = state.copy()
    m = layout.mirror
    has = m >= 0
    src_seen = np.zeros(len(m), bool)
    src_seen[has] = state.source[m[has]] == VISIBLE
    cand_conf = np.zeros(len(m))
    cand_conf[src_seen] = state.confidence[m[src_seen]] * cfg.symmetric_confidence
    take = src_seen & (state.source != VISIBLE) & (cand_conf > state.confidence)
    take &= (state.source == EMPTY) | (state.source == PART)
    if not take.any():
        return out
    copied = state.rgb[np.where(take, m, 0)]
    if cfg.blend_symmetric:
        # Guidance: the mirrored texture wherever a mirror was seen (so boundary edges carry the
        # source's own gradient), the current content elsewhere.
        S = state.rgb.copy()
        S[src_seen] = state.rgb[m[src_seen]]
        known = (state.source != EMPTY) & ~take
        vals = fill_offsets(layout, take, known, state.rgb, S, cfg.eps, coarse)
        out.rgb[take] = np.clip(vals, 0, 255)
    else:
        out.rgb[take] = copied[take]
    out.confidence[take] = cand_conf[take]
    out.source[take] = SYMMETRIC
    return out


def transferred_prior(state: TexelState, layout: TexelLayout, prior_rgb: np.ndarray) -> np.ndarray:
    """(N, 3) template prior colour-transferred to this vehicle: per-material gains (linear RGB)
    from the seen texels; a global brightness gain for materials never seen."""
    prior_lin = srgb_to_linear(prior_rgb)
    seen = state.source == VISIBLE
    out = prior_lin.copy()
    if seen.sum() >= 10:
        obs = srgb_to_linear(state.rgb[seen])
        pr = prior_lin[seen]
        w = state.confidence[seen]
        lum = np.array([0.2126, 0.7152, 0.0722])
        g_all = float(np.clip((obs @ lum * w).sum() / max((pr @ lum * w).sum(), 1e-6), 0.05, 10.0))
        out = prior_lin * g_all
        for m in np.unique(layout.material):
            sm = seen & (layout.material == m)
            if sm.sum() >= 15:
                sel = layout.material == m
                out[sel] = prior_lin[sel] * _gain(srgb_to_linear(state.rgb[sm]), prior_lin[sm], state.confidence[sm])
    return linear_to_srgb(out)


def prior_completion(state: TexelState, layout: TexelLayout, prior_rgb: np.ndarray,
                     cfg: CompletionConfig = CompletionConfig(), coarse: TexelLayout | None = None) -> TexelState:
    """Stage 4 (eq. 7): Poisson fill of the remaining texels, guidance from the (colour-transferred)
    prior's gradients, boundary from the reconstructed texels."""
    out = state.copy()
    unknown = state.source == EMPTY
    if not unknown.any():
        return out
    guide = transferred_prior(state, layout, prior_rgb)
    known = ~unknown
    vals = fill_offsets(layout, unknown, known, state.rgb, guide, cfg.eps,
                        coarse if cfg.prior_solve_scale > 1 else None)
    out.rgb[unknown] = np.clip(vals, 0, 255)
    out.confidence[unknown] = 0.0
    out.source[unknown] = PRIOR
    return out


def complete(state: TexelState, layout: TexelLayout, prior_rgb: np.ndarray,
             cfg: CompletionConfig = CompletionConfig(), keep_stages: bool = False,
             coarse: TexelLayout | None = None) -> tuple[TexelState, list[TexelState]]:
    """All stages in order; returns the final state and, with ``keep_stages``, the state after each
    stage (visible, part, symmetric, prior)."""
    stages = [state.copy()] if keep_stages else []
    blend = coarse if cfg.blend_solve_coarse else None
    s = part_completion(state, layout, prior_rgb, cfg, blend)
    if keep_stages:
        stages.append(s.copy())
    s = symmetric_completion(s, layout, cfg, blend)
    if keep_stages:
        stages.append(s.copy())
    s = prior_completion(s, layout, prior_rgb, cfg, coarse)
    if keep_stages:
        stages.append(s.copy())
    return s, stages
