"""Per-template texel tables, computed once and cached: which texels lie in a chart, the face and
barycentric coordinates of each, its mirror texel, its material, and the texel graph (4-neighbours
inside a chart plus seam links between charts that touch on the surface) the Poisson solves use.

All per-texel arrays here are indexed by the *texel number* ``i`` (0..N-1) of the N chart texels in
raster order; ``index`` maps an atlas (row, col) to it (-1 outside the charts).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from perceive.vehicle_model.atlas import mirror_texel_map, rasterize_faces

_CACHE: dict[int, TexelLayout] = {}


@dataclass(frozen=True)
class TexelLayout:
    size: int
    """Atlas side, texels."""
    rows: np.ndarray
    """(N,) int64 atlas row of each chart texel."""
    cols: np.ndarray
    """(N,) int64 atlas column."""
    index: np.ndarray
    """(size, size) int64 texel number, -1 outside the charts."""
    face: np.ndarray
    """(N,) int64 template face under the texel centre."""
    bary: np.ndarray
    """(N, 3) float64 barycentric coordinates of the texel centre in that face (UV space)."""
    part: np.ndarray
    """(N,) int64 part index."""
    material: np.ndarray
    """(N,) int64 template material index (``template.face_material`` of the face)."""
    mirror: np.ndarray
    """(N,) int64 texel number of the mirror image (nearest texel to the mirrored UV), -1 if none."""
    edges: np.ndarray
    """(E, 2) int64 texel pairs that are neighbours on the surface (i < j)."""
    laplacian: sparse.csr_matrix
    """(N, N) graph Laplacian of ``edges`` (degree on the diagonal, -1 per edge)."""
    texel_m: float
    """Edge length of a texel on the reference surface, metres."""


def texel_layout(template, size: int | None = None) -> TexelLayout:
    """The layout of ``template`` at ``size`` texels (default: its atlas size), cached per template."""
    size = int(size or template.atlas_size)
    key = (id(template), size)
    lay = _CACHE.get(key)
    if lay is None:
        lay = _build(template, size)
        if len(_CACHE) > 8:
            _CACHE.clear()
        _CACHE[key] = lay
    return lay


_PARENT_CACHE: dict = {}


def coarse_parent(fine: TexelLayout, coarse: TexelLayout) -> np.ndarray:
    """(N_fine,) texel number in ``coarse`` (half the resolution) of each fine texel: the coarse
    texel covering it, or the nearest coarse texel of the same part where none of that part does."""
    key = (id(fine), id(coarse))
    p = _PARENT_CACHE.get(key)
    if p is None:
        scale = coarse.size / fine.size
        r = np.minimum((fine.rows * scale).astype(np.int64), coarse.size - 1)
        c = np.minimum((fine.cols * scale).astype(np.int64), coarse.size - 1)
        p = coarse.index[r, c]
        bad = (p < 0) | (coarse.part[np.maximum(p, 0)] != fine.part)
        if bad.any():
            sep = 10.0 * coarse.size
            tree = cKDTree(np.stack([coarse.rows, coarse.cols, coarse.part * sep], 1).astype(np.float64))
            q = np.stack([(fine.rows[bad] + 0.5) * scale - 0.5, (fine.cols[bad] + 0.5) * scale - 0.5,
                          fine.part[bad] * sep], 1)
            p = p.copy()
            p[bad] = tree.query(q)[1]
        if len(_PARENT_CACHE) > 8:
            _PARENT_CACHE.clear()
        _PARENT_CACHE[key] = p
    return p


def _build(template, size: int) -> TexelLayout:
    mesh = template.mesh
    uv_tri = np.asarray(mesh.uv, np.float64)[mesh.uv_faces]  # (F, 3, 2)
    face_map = rasterize_faces(uv_tri, size, size)
    rows, cols = np.nonzero(face_map >= 0)
    face = face_map[rows, cols].astype(np.int64)
    index = np.full((size, size), -1, np.int64)
    n = len(rows)
    index[rows, cols] = np.arange(n)
    # Barycentrics of the texel centres in their UV triangle (vectorised).
    tri = uv_tri[face] * size  # (N, 3, 2) texel units
    p = np.stack([cols + 0.5, rows + 0.5], axis=1).astype(np.float64)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    w1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    w2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    bary = np.clip(np.stack([1 - w1 - w2, w1, w2], axis=1), 0.0, 1.0)
    bary /= bary.sum(1, keepdims=True)
    part = np.asarray(mesh.face_part, np.int64)[face]
    fm = getattr(template, "face_material", None)
    material = np.asarray(fm, np.int64)[face] if fm is not None else np.zeros(n, np.int64)

    # Mirror texel through the template's mirror map.
    mmap = mirror_texel_map(mesh.uv, mesh.uv_faces, mesh.faces, template.mirror_face, template.mirror_vertex, size)
    muv = mmap[rows, cols].astype(np.float64)
    ok = np.isfinite(muv).all(1)
    mr = np.clip(np.floor(muv[:, 1] * size), 0, size - 1).astype(np.int64)
    mc = np.clip(np.floor(muv[:, 0] * size), 0, size - 1).astype(np.int64)
    mirror = np.where(ok, index[np.where(ok, mr, 0), np.where(ok, mc, 0)], -1)

    # Surface graph: 4-neighbours inside the same part, plus seam links (texels of other charts or
    # islands within 1.5 texels on the reference surface).
    pairs = []
    for dr, dc in ((0, 1), (1, 0)):
        r2, c2 = rows + dr, cols + dc
        inside = (r2 < size) & (c2 < size)
        j = np.full(n, -1, np.int64)
        j[inside] = index[r2[inside], c2[inside]]
        sel = (j >= 0)
        sel[sel] &= part[j[sel]] == part[sel]
        pairs.append(np.stack([np.flatnonzero(sel), j[sel]], axis=1))
    grid_pairs = np.concatenate(pairs)
    verts = np.asarray(mesh.vertices, np.float64)
    xyz = np.einsum("nk,nkd->nd", bary, verts[np.asarray(mesh.faces, np.int64)[face]])
    texel_m = float(template.atlas_size) / (float(template.texels_per_metre) * size)
    tree = cKDTree(xyz)
    cand = tree.query_pairs(1.5 * texel_m, output_type="ndarray")
    if len(cand):
        i, j = cand[:, 0], cand[:, 1]
        atlas_d = np.abs(rows[i] - rows[j]) + np.abs(cols[i] - cols[j])
        # Keep links that are not already near in the atlas (true seams across charts or islands).
        seam = (part[i] != part[j]) | (atlas_d > 3)
        seam_pairs = cand[seam]
    else:
        seam_pairs = np.zeros((0, 2), np.int64)
    edges = np.concatenate([grid_pairs, seam_pairs]).astype(np.int64)
    edges = np.sort(edges, axis=1)
    # One integer per pair, sorted and deduplicated: far faster than unique(axis=0).
    key = np.sort(edges[:, 0] * n + edges[:, 1])
    key = key[np.concatenate([[True], key[1:] != key[:-1]])]
    edges = np.stack([key // n, key % n], axis=1)
    lap = graph_laplacian(edges, n)
    return TexelLayout(size=size, rows=rows.astype(np.int64), cols=cols.astype(np.int64), index=index, face=face,
                       bary=bary, part=part, material=material, mirror=mirror.astype(np.int64), edges=edges,
                       laplacian=lap, texel_m=texel_m)


def graph_laplacian(edges: np.ndarray, n: int) -> sparse.csr_matrix:
    """(n, n) Laplacian D - A of an undirected edge list."""
    i, j = edges[:, 0], edges[:, 1]
    ones = np.ones(len(edges))
    A = sparse.coo_matrix((np.concatenate([ones, ones]), (np.concatenate([i, j]), np.concatenate([j, i]))),
                          shape=(n, n)).tocsr()
    deg = np.asarray(A.sum(1)).ravel()
    return (sparse.diags(deg) - A).tocsr()


def texel_points(layout: TexelLayout, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, 3) float64 position of every chart texel on a mesh with the template topology."""
    v = np.asarray(vertices, np.float64)
    tri = v[np.asarray(faces, np.int64)[layout.face]]
    return np.einsum("nk,nkd->nd", layout.bary, tri)


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) unit outward face normals (faces are counter-clockwise seen from outside)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
