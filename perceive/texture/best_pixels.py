"""Which view's pixels a fused texel takes, and how the views are made comparable first.

Pure functions over the per-view texel samples of one vehicle (``(K, N, 3)`` sRGB 0..255 colours,
``(K, N)`` bool seen masks, texel numbers of :class:`perceive.texture.layout.TexelLayout`):

* :func:`least_squares_gains`: one 3-channel gain per view so that every pair of views agrees on
  the texels both saw (log gains solved jointly in least squares over all overlapping pairs; a view
  that overlaps only a non-reference view is still matched through it);
* :func:`part_sharpness`: per view and part, how much detail the view resolved there, as the mean
  squared colour difference across texel-graph edges (texel space, so a close view's magnified
  pixels are not mistaken for blur and a far or blurred view shows as smooth), compared on the
  texels the views share;
* :func:`shading_estimate`: per view, a low-frequency shading field over the surface (the
  luminance explained by the texel's surface normal, beyond a constant per material), so that the
  albedo is the sample divided by it; samples far brighter than the fit are specular highlights.
"""

from __future__ import annotations

import numpy as np

from perceive.texture.layout import TexelLayout

MIN_OVERLAP = 50
"""Texels two views must share for their relative gain to count."""
GAIN_RANGE = (0.5, 2.0)
"""A view's exposure gain is kept in this range (a larger one is a mismatch, not an exposure)."""
MIN_PART_EDGES = 30
"""Texel-graph edges a view must see inside a part for its sharpness there to be measured."""
LUMA = np.array([0.2126, 0.7152, 0.0722])
"""Rec. 709 luminance weights of linear RGB."""


def least_squares_gains(rgb: np.ndarray, seen: np.ndarray, ref: int) -> np.ndarray:
    """(K, 3) per-view, per-channel gains mapping every view onto view ``ref``'s exposure and white
    balance. Per pair (k, l) with ``MIN_OVERLAP`` common texels the log ratio of their colour sums
    there, weighted by the overlap; the log gains are the least-squares solution of all pairs with
    ``ref``'s fixed at 0 (views linked to no other keep gain 1)."""
    K = len(rgb)
    g = np.ones((K, 3))
    if K < 2:
        return g
    rows, rhs, wts = [], [], []
    for k in range(K):
        for m in range(k + 1, K):
            both = seen[k] & seen[m]
            cnt = int(both.sum())
            if cnt < MIN_OVERLAP:
                continue
            sk = rgb[k][both].sum(0)
            sm = rgb[m][both].sum(0)
            if (sk <= 0).any() or (sm <= 0).any():
                continue
            row = np.zeros(K)
            row[k], row[m] = 1.0, -1.0  # log g_k - log g_m = log(s_m / s_k)
            rows.append(row)
            rhs.append(np.log(sm / sk))
            wts.append(np.sqrt(cnt))
    if not rows:
        return g
    A = np.array(rows) * np.array(wts)[:, None]
    b = np.array(rhs) * np.array(wts)[:, None]
    # The reference's log gain is fixed at 0 by one heavy equation; views no pair reaches are
    # pulled to 0 by a tiny one, so the system is never singular.
    anchor = np.zeros((K, K))
    anchor[np.arange(K), np.arange(K)] = 1e-6
    anchor[ref, ref] = 1e3
    A = np.vstack([A, anchor])
    b = np.vstack([b, np.zeros((K, 3))])
    logg = np.linalg.lstsq(A, b, rcond=None)[0]
    return np.clip(np.exp(logg), *GAIN_RANGE)


def part_sharpness(rgb: np.ndarray, seen: np.ndarray, layout: TexelLayout) -> np.ndarray:
    """(K, P) relative detail of each view per part (P = ``layout.part.max() + 1``), 1 for the
    sharpest view of the part and less for the others; 1 where it cannot be measured.

    Detail is the mean squared colour difference across the texel-graph edges inside the part,
    taken on the edges every view that saw the part saw (the same surface compared), or, where they
    share fewer than ``MIN_PART_EDGES``, each view's own edges."""
    K = len(rgb)
    P = int(layout.part.max()) + 1
    out = np.ones((K, P))
    if K < 2:
        return out
    i, j = layout.edges[:, 0], layout.edges[:, 1]
    same = layout.part[i] == layout.part[j]
    i, j = i[same], j[same]
    ep = layout.part[i]
    both = seen[:, i] & seen[:, j]  # (K, E)
    d2 = np.stack([((rgb[k, i] - rgb[k, j]) ** 2).sum(1) for k in range(K)])  # (K, E)
    cnt = np.stack([np.bincount(ep, weights=both[k], minlength=P) for k in range(K)])  # (K, P)
    present = cnt >= MIN_PART_EDGES
    for p in np.flatnonzero(present.sum(0) >= 2):
        views = np.flatnonzero(present[:, p])
        sel = ep == p
        common = both[views][:, sel].all(0)
        use = np.repeat(common[None], len(views), 0) if common.sum() >= MIN_PART_EDGES else both[views][:, sel]
        det = np.array([d2[k, sel][use[a]].mean() for a, k in enumerate(views)])
        if det.max() > 0:
            out[views, p] = np.maximum(det / det.max(), 1e-3)
    return out


def shading_estimate(rgb: np.ndarray, seen: np.ndarray, normals: np.ndarray, material: np.ndarray,
                     min_texels: int = 200) -> np.ndarray:
    """(N,) multiplicative shading of one view's texels (1 where not seen or not estimable), mean 1
    over the seen texels.

    Linear-RGB luminance Y is modelled as log Y = a_material + b . n (``normals``: (N, 3) unit
    surface normals in the vehicle frame, so the light direction is the view's own), solved by
    least squares over the seen texels; the shading is exp(b . n) normalised to mean 1. A
    constant per material keeps dark glass and bright paint apart; what varies with the normal
    inside a material is taken for light."""
    from perceive.texture.complete import srgb_to_linear

    n = len(rgb)
    out = np.ones(n)
    idx = np.flatnonzero(seen)
    if len(idx) < min_texels:
        return out
    y = srgb_to_linear(rgb[idx]) @ LUMA
    ok = y > 1e-3
    idx, y = idx[ok], y[ok]
    if len(idx) < min_texels:
        return out
    mats, inv = np.unique(material[idx], return_inverse=True)
    A = np.zeros((len(idx), len(mats) + 3))
    A[np.arange(len(idx)), inv] = 1.0
    A[:, len(mats):] = normals[idx]
    coef = np.linalg.lstsq(A, np.log(y), rcond=None)[0]
    s = normals[idx] @ coef[len(mats):]
    s -= np.log(np.mean(np.exp(s)))
    out[idx] = np.exp(np.clip(s, -1.5, 1.5))
    return out
