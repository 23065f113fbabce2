"""A sparse soft rasteriser in torch: differentiable part-level silhouettes of a posed mesh.

SoftRas-style aggregation (Liu et al. 2019): every face covers a pixel with probability
``D = sigmoid(-d / sigma)`` (``d`` the signed 2D distance of the pixel centre to the triangle,
negative inside); the vehicle covers the pixel with ``A = 1 - prod(1 - D)``, faces compete for it
through a soft z-buffer ``w = D exp(-z / gamma)``, and a pixel's class probabilities are
``A * (sum of w per part) / (sum of w)`` and ``1 - A`` for background.

Dense SoftRas costs pixels x faces. Only pixel-face pairs within a few ``sigma`` of a face's box can
matter, so the pairs are enumerated first (no gradient, numpy) and the maths runs on those pairs
only: a few tens of thousands for a vehicle at 48 x 48, which keeps a fit within CPU budget.
"""

from __future__ import annotations

import numpy as np
import torch


def pixel_face_pairs(tri_px: np.ndarray, h: int, w: int, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (pixel index, face index) with the pixel centre inside a face's box grown by ``margin``.

    ``tri_px``: (F, 3, 2) triangle corners in map coordinates, where cell (i, j) has its centre at
    (j + 0.5, i + 0.5).
    """
    lo = np.floor(tri_px.min(1) - margin - 0.5).astype(np.int64)
    hi = np.ceil(tri_px.max(1) + margin - 0.5).astype(np.int64)
    lo[:, 0] = np.clip(lo[:, 0], 0, w - 1)
    hi[:, 0] = np.clip(hi[:, 0], -1, w - 1)
    lo[:, 1] = np.clip(lo[:, 1], 0, h - 1)
    hi[:, 1] = np.clip(hi[:, 1], -1, h - 1)
    nx = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    ny = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    counts = nx * ny
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    face = np.repeat(np.arange(len(tri_px)), counts)
    start = np.repeat(np.cumsum(counts) - counts, counts)
    k = np.arange(total) - start
    nxf = nx[face]
    col = lo[face, 0] + k % nxf
    row = lo[face, 1] + k // nxf
    return row * w + col, face


def _segment_dist2(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    ab = b - a
    t = ((p - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp(min=1e-12)
    q = a + t.clamp(0, 1)[..., None] * ab
    return ((p - q) ** 2).sum(-1)


def soft_part_image(tri_px: torch.Tensor, tri_z: torch.Tensor, face_class: torch.Tensor, num_classes: int,
                    h: int, w: int, sigma: float, gamma: float) -> torch.Tensor:
    """(h * w, num_classes) soft class probabilities per map cell, class 0 = background.

    ``tri_px``: (F, 3, 2) projected corners (map coordinates, differentiable); ``tri_z``: (F,) face
    depth, any monotone depth (normalised to [0, 1] inside); ``face_class``: (F,) int classes 1..C-1.
    Back faces should be removed by the caller.
    """
    n_pix = h * w
    margin = 3.0 * sigma
    pix, face = pixel_face_pairs(tri_px.detach().cpu().numpy(), h, w, margin)
    probs_bg = torch.zeros(n_pix, num_classes, dtype=tri_px.dtype)
    probs_bg[:, 0] = 1.0
    if len(pix) == 0:
        return probs_bg
    pix_t = torch.from_numpy(pix)
    face_t = torch.from_numpy(face)
    centres = torch.stack([(pix_t % w).to(tri_px.dtype) + 0.5, (pix_t // w).to(tri_px.dtype) + 0.5], dim=-1)
    tri = tri_px[face_t]  # (P, 3, 2)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    d2 = torch.minimum(torch.minimum(_segment_dist2(centres, a, b), _segment_dist2(centres, b, c)),
                       _segment_dist2(centres, c, a))
    d = torch.sqrt(d2 + 1e-12)

    def edge(p, q):
        return (q[:, 0] - p[:, 0]) * (centres[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (centres[:, 0] - p[:, 0])

    e0, e1, e2 = edge(a, b), edge(b, c), edge(c, a)
    inside = ((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))
    signed = torch.where(inside, -d, d)
    # Which part covers a pixel: a soft z-buffer among the faces, w_j = D_j exp(-z_j / gamma).
    z = tri_z[face_t]
    zmin, zmax = tri_z.detach().min(), tri_z.detach().max()
    zn = (z - zmin) / (zmax - zmin).clamp(min=1e-6)
    log_d = torch.nn.functional.logsigmoid(-signed / sigma)
    logw = log_d - zn / gamma
    m = torch.full((n_pix,), -1e30, dtype=tri_px.dtype).scatter_reduce(0, pix_t, logw.detach(), "amax")
    wts = torch.exp(logw - m[pix_t])
    # Coverage 1 - prod_j (1 - D_j) (SoftRas's silhouette), in log space. It dilates the silhouette
    # by about sigma * log(faces meeting at an edge), so sigma is kept well below a cell.
    log_miss = torch.zeros(n_pix, dtype=tri_px.dtype).index_add(
        0, pix_t, torch.nn.functional.logsigmoid(signed / sigma))
    coverage = 1.0 - torch.exp(log_miss)
    num = torch.zeros(n_pix, num_classes, dtype=tri_px.dtype).index_put(
        (pix_t, face_class[face_t]), wts, accumulate=True)
    share = num / num.sum(1, keepdim=True).clamp(min=1e-30)
    probs = share * coverage[:, None]
    probs[:, 0] = 1.0 - coverage
    return probs
