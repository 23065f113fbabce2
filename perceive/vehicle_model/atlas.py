"""UV atlas of the template: one chart per part, packed without overlaps, and the prior appearance.

Each body part is a rectangular block of one face of the body grid, so its chart is that block
unrolled by mean arc length along both grid directions (a distortion-light, fold-free layout:
u and v are monotone in the grid indices). A wheel's chart holds three islands: the tread strip
(cut at the contact point), the outer face and the inner face (planar projections). Charts are
laid out at a single texel density (texels per metre, the largest that fits) with skyline
packing (portrait charts turned by 90 degrees first) and ``gutter_texels`` of empty space around each, so no texel is shared by two charts.

Every chart has the same handedness: with u to the right and v *up*, a face's corners run
counter-clockwise as they do seen from outside the vehicle (textures are never mirrored).

UV convention (core.types): origin top-left, u right, v down, texel (row, col) =
(v * H, u * W); texel centres at ((col + 0.5) / W, (row + 0.5) / H).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from core.types import NUM_PARTS, PART_NAMES
from perceive.vehicle_model.template import (
    FACE_BOTTOM,
    FACE_FRONT,
    FACE_LEFT,
    FACE_REAR,
    FACE_RIGHT,
    FACE_TOP,
    MATERIAL_NAMES,
    GridTopology,
)

MATERIAL_RGB: dict[str, tuple[int, int, int]] = {
    "paint": (150, 152, 158),      # neutral silver: the commonest car colour, and neutral for filling
    "glass": (38, 46, 56),
    "tyre": (30, 30, 32),
    "rim": (168, 170, 174),
    "headlight": (226, 228, 232),
    "taillight": (168, 26, 32),
    "grille": (36, 37, 41),
    "plate": (226, 226, 214),
    "chassis": (46, 46, 49),
    "trim": (62, 62, 66),
}
"""Prior appearance per material, RGB uint8."""

PART_RGB = np.array([
    (230, 25, 75), (60, 180, 75), (70, 140, 240), (255, 225, 25), (0, 130, 200), (245, 130, 48),
    (145, 30, 180), (70, 240, 240), (0, 160, 160), (240, 50, 230), (160, 40, 130), (210, 245, 60),
    (120, 150, 20), (128, 128, 128), (250, 190, 212), (170, 110, 40), (255, 250, 200), (128, 0, 0),
], dtype=np.uint8)
"""(18, 3) display colour per part (index = PART_NAMES index), for renders and debugging."""
assert len(PART_RGB) == NUM_PARTS

ISLAND_GAP_M = 0.06
"""Space between islands of one chart (wheels), metres of surface."""


# --------------------------------------------------------------------------------------------
# Rasterisation (texel-centre rule)
# --------------------------------------------------------------------------------------------


def triangle_texels(tri_px: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the texels whose centres lie inside (or on) a triangle.

    ``tri_px``: (3, 2) corner positions in texel units (x = u * W, y = v * H).
    """
    x0 = max((math.floor(tri_px[:, 0].min() - 0.5)), 0)
    x1 = min((math.ceil(tri_px[:, 0].max() - 0.5)), width - 1)
    y0 = max((math.floor(tri_px[:, 1].min() - 0.5)), 0)
    y1 = min((math.ceil(tri_px[:, 1].max() - 0.5)), height - 1)
    if x1 < x0 or y1 < y0:
        return np.zeros(0, int), np.zeros(0, int)
    ys, xs = np.mgrid[y0:y1 + 1, x0:x1 + 1]
    px = xs + 0.5
    py = ys + 0.5
    (ax, ay), (bx, by), (cx, cy) = tri_px
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    if abs(area) < 1e-12:
        return np.zeros(0, int), np.zeros(0, int)
    w0 = (bx - px) * (cy - py) - (by - py) * (cx - px)
    w1 = (cx - px) * (ay - py) - (cy - py) * (ax - px)
    w2 = (ax - px) * (by - py) - (ay - py) * (bx - px)
    eps = -1e-9 * abs(area)
    if area < 0:
        w0, w1, w2 = -w0, -w1, -w2
    inside = (w0 >= eps) & (w1 >= eps) & (w2 >= eps)
    return ys[inside], xs[inside]


def texel_barycentrics(tri_px: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """(n, 3) barycentric coordinates of texel centres (rows, cols) in a (3, 2) texel-unit triangle."""
    a, b, c = np.asarray(tri_px, np.float64)
    p = np.stack([cols + 0.5, rows + 0.5], axis=1)
    m = np.array([b - a, c - a]).T  # (2, 2)
    l12 = np.linalg.solve(m, (p - a).T).T
    return np.concatenate([1 - l12.sum(1, keepdims=True), l12], axis=1)


def rasterize_faces(uv_tri: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H, W) int32 index of the face covering each texel centre, -1 where none does.

    ``uv_tri``: (F, 3, 2) UV corners in [0, 1]. Where faces overlap the later one wins.
    """
    out = -np.ones((height, width), dtype=np.int32)
    tris = np.asarray(uv_tri, np.float64).reshape(-1, 3, 2) * np.array([width, height], dtype=np.float64)
    # triangle_texels for all faces at once, in batches of candidate texels (the same arithmetic per
    # texel, so the same texels; model loading spent most of its time in the per-face loop).
    x0 = np.maximum(np.floor(tris[:, :, 0].min(1) - 0.5), 0).astype(np.int64)
    x1 = np.minimum(np.ceil(tris[:, :, 0].max(1) - 0.5), width - 1).astype(np.int64)
    y0 = np.maximum(np.floor(tris[:, :, 1].min(1) - 0.5), 0).astype(np.int64)
    y1 = np.minimum(np.ceil(tris[:, :, 1].max(1) - 0.5), height - 1).astype(np.int64)
    (ax, ay), (bx, by), (cx, cy) = tris[:, 0].T, tris[:, 1].T, tris[:, 2].T
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    nx = np.maximum(x1 - x0 + 1, 0)
    n = nx * np.maximum(y1 - y0 + 1, 0)
    n[np.abs(area) < 1e-12] = 0
    faces = np.flatnonzero(n)
    start = 0
    while start < len(faces):
        stop = start + max(1, int(np.searchsorted(np.cumsum(n[faces[start:]]), 1 << 16)))
        f = np.repeat(faces[start:stop], n[faces[start:stop]])
        first = np.cumsum(n[faces[start:stop]]) - n[faces[start:stop]]
        k = np.arange(len(f)) - np.repeat(first, n[faces[start:stop]])
        ys, xs = y0[f] + k // nx[f], x0[f] + k % nx[f]
        px, py = xs + 0.5, ys + 0.5
        fax, fay, fbx, fby, fcx, fcy = ax[f], ay[f], bx[f], by[f], cx[f], cy[f]
        w0 = (fbx - px) * (fcy - py) - (fby - py) * (fcx - px)
        w1 = (fcx - px) * (fay - py) - (fcy - py) * (fax - px)
        w2 = (fax - px) * (fby - py) - (fay - py) * (fbx - px)
        fa = area[f]
        eps = -1e-9 * np.abs(fa)
        neg = fa < 0
        w0[neg], w1[neg], w2[neg] = -w0[neg], -w1[neg], -w2[neg]
        inside = (w0 >= eps) & (w1 >= eps) & (w2 >= eps)
        # The later face wins: candidates run in face order, and of repeated indices the last one
        # is kept (np.unique of the reversed run gives each texel its last occurrence).
        flat = (ys[inside] * width + xs[inside])[::-1]
        u, i = np.unique(flat, return_index=True)
        out.reshape(-1)[u] = f[inside][::-1][i]
        start = stop
    return out


# --------------------------------------------------------------------------------------------
# Chart layout
# --------------------------------------------------------------------------------------------


def _body_node_coords(topo: GridTopology) -> np.ndarray:
    """(n_body, 3) grid node (i, j, k) of each body vertex."""
    ijk = np.zeros((topo.n_body, 3), dtype=np.int64)
    m = topo.vid >= 0
    ijk[topo.vid[m]] = np.argwhere(m)
    return ijk


# (u index axis, v index axis, v grows with the index?) per cube face. "up" on the vehicle is the
# top of the chart (v down), and the front is at the top of the top/bottom charts.
_FACE_AXES = {
    FACE_TOP: (1, 0, True), FACE_BOTTOM: (1, 0, True), FACE_FRONT: (1, 2, False),
    FACE_REAR: (1, 2, False), FACE_LEFT: (0, 2, False), FACE_RIGHT: (0, 2, False),
}


def _signed_area_up(loc: np.ndarray) -> np.ndarray:
    """Signed area of (F, 3, 2) local triangles in a (u right, v up) frame (v stored downward)."""
    u = loc[..., 0]
    v = -loc[..., 1]
    return 0.5 * ((u[:, 1] - u[:, 0]) * (v[:, 2] - v[:, 0]) - (u[:, 2] - u[:, 0]) * (v[:, 1] - v[:, 0]))


def _orient_island(loc: np.ndarray) -> np.ndarray:
    """Mirror an island in u if its faces come out clockwise (keeps every chart unmirrored)."""
    if _signed_area_up(loc).sum() < 0:
        loc = loc.copy()
        loc[..., 0] = loc[..., 0].max() - loc[..., 0]
    loc = loc - loc.reshape(-1, 2).min(0)
    return loc


def _body_island(topo: GridTopology, faces: np.ndarray, verts: np.ndarray, sel: np.ndarray,
                 cube_face: int, ijk: np.ndarray) -> np.ndarray:
    """(n, 3, 2) local chart coordinates (metres) of the body faces ``sel`` on one cube face."""
    ua, va, v_grows = _FACE_AXES[cube_face]
    corner_nodes = ijk[faces[sel]]  # (n, 3, 3)
    a_idx = corner_nodes[..., ua]
    b_idx = corner_nodes[..., va]
    a_lo, a_hi = a_idx.min(), a_idx.max()
    b_lo, b_hi = b_idx.min(), b_idx.max()
    fixed_axis = 3 - ua - va
    fixed = corner_nodes[0, 0, fixed_axis]
    grid = np.zeros((a_hi - a_lo + 1, b_hi - b_lo + 1, 3))
    for a in range(a_lo, a_hi + 1):
        for b in range(b_lo, b_hi + 1):
            node = [0, 0, 0]
            node[ua], node[va], node[fixed_axis] = a, b, fixed
            grid[a - a_lo, b - b_lo] = verts[topo.vid[tuple(node)]]
    da = np.linalg.norm(np.diff(grid, axis=0), axis=2).mean(1)
    db = np.linalg.norm(np.diff(grid, axis=1), axis=2).mean(0)
    ca = np.concatenate([[0.0], np.cumsum(da)])
    cb = np.concatenate([[0.0], np.cumsum(db)])
    if not v_grows:
        cb = cb[-1] - cb
    loc = np.stack([ca[a_idx - a_lo], cb[b_idx - b_lo]], axis=-1)
    return _orient_island(loc)


def _wheel_islands(topo: GridTopology, faces: np.ndarray, verts: np.ndarray, w: int
                   ) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(face indices, (n, 3, 2) local coords)] for tread, outer face, inner face of wheel w."""
    n = topo.config.wheel_segments
    b = topo.wheel_offset[w]
    wv = verts[b:b + 3 * n + 2]
    centre = wv[2 * n]
    radius = float(np.linalg.norm((wv[0] - centre)[[0, 2]]))
    width = float(abs(wv[0, 1] - wv[2 * n + 1, 1]))
    out = []
    # Tread strip: u = arc length (cut at the contact point), v across the tyre.
    sel = np.flatnonzero(topo.face_patch == 6 + 3 * w)
    loc = np.zeros((len(sel), 3, 2))
    for r, f in enumerate(sel):
        m = topo.face_cell[f, 0]
        for c, v in enumerate(faces[f]):
            lv = v - b
            q, outer = (lv, True) if lv < n else (lv - (2 * n + 1), False)
            if q == 0 and m == n - 1:
                q = n  # the seam: the last quad closes at u = circumference, not 0
            loc[r, c] = (q * 2 * math.pi * radius / n, 0.0 if outer else width)
    out.append((sel, _orient_island(loc)))
    # Outer and inner faces: projection on the wheel plane (x, z).
    for island in (1, 2):
        sel = np.flatnonzero(topo.face_patch == 6 + 3 * w + island)
        p = verts[faces[sel]]
        loc = np.stack([p[..., 0] - centre[0] + radius, radius - (p[..., 2] - centre[2])], axis=-1)
        out.append((sel, _orient_island(loc)))
    return out


def chart_layout(topo: GridTopology, faces: np.ndarray, ref_vertices: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per-face-corner chart coordinates before packing.

    Returns ``(local, size)``: (F, 3, 2) metres inside the part's chart, and (18, 2) chart width
    and height in metres.
    """
    local = np.full((len(faces), 3, 2), np.nan)
    size = np.zeros((NUM_PARTS, 2))
    ijk = _body_node_coords(topo)
    for part in range(NUM_PARTS):
        name = PART_NAMES[part]
        if name.startswith("wheel_"):
            w = ("wheel_front_left", "wheel_front_right", "wheel_rear_left", "wheel_rear_right").index(name)
            tread, outer, inner = _wheel_islands(topo, faces, ref_vertices, w)
            # Tread along the top, the two discs side by side below it.
            tw, th = tread[1].reshape(-1, 2).max(0)
            local[tread[0]] = tread[1]
            ow, oh = outer[1].reshape(-1, 2).max(0)
            local[outer[0]] = outer[1] + [0.0, th + ISLAND_GAP_M]
            local[inner[0]] = inner[1] + [ow + ISLAND_GAP_M, th + ISLAND_GAP_M]
            iw = inner[1].reshape(-1, 2).max(0)[0]
            size[part] = (max(tw, ow + ISLAND_GAP_M + iw), th + ISLAND_GAP_M + oh)
            continue
        sel = np.flatnonzero(topo.face_part == part)
        cube_faces = np.unique(topo.face_patch[sel])
        if len(cube_faces) != 1:
            raise AssertionError(f"part {name} spans several grid faces")
        loc = _body_island(topo, faces, ref_vertices, sel, int(cube_faces[0]), ijk)
        local[sel] = loc
        size[part] = loc.reshape(-1, 2).max(0)
    return local, size


def _skyline_pack(sizes_px: np.ndarray, atlas: int, order: list[int]) -> np.ndarray | None:
    """Top-left corners (N, 2) of rectangles placed in ``order``, each at the lowest free spot
    of a skyline (bottom-left rule, ties to the left); None if they do not fit."""
    sky = np.zeros(atlas, dtype=np.int64)  # filled height per texel column
    pos = np.zeros((len(sizes_px), 2), dtype=np.int64)
    for i in order:
        w, h = (int(x) for x in sizes_px[i])
        if w > atlas:
            return None
        starts = np.concatenate([[0], np.flatnonzero(np.diff(sky)) + 1])
        starts = starts[starts + w <= atlas]
        best = None
        for x in starts:
            y = int(sky[x:x + w].max())
            if y + h <= atlas and (best is None or y < best[1]):
                best = (int(x), y)
        if best is None:
            return None
        pos[i] = best
        sky[best[0]:best[0] + w] = best[1] + h
    return pos


def pack_charts(size_m: np.ndarray, atlas: int, gutter: int) -> tuple[float, np.ndarray]:
    """Largest common texel density (texels per metre) at which all charts fit, and each chart's
    top-left texel (where its gutter starts). Charts are packed tallest first (ties by part index,
    so the layout is deterministic)."""
    def rects(ppm: float) -> np.ndarray:
        return np.ceil(size_m * ppm).astype(np.int64) + 2 * gutter + 1

    order = sorted(range(len(size_m)), key=lambda i: (-round(float(size_m[i][1]), 6), i))
    lo, hi = 1.0, float(atlas)
    if _skyline_pack(rects(lo), atlas, order) is None:
        raise ValueError(f"atlas of {atlas} texels too small for the charts")
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if _skyline_pack(rects(mid), atlas, order) is None:
            hi = mid
        else:
            lo = mid
    return lo, _skyline_pack(rects(lo), atlas, order)


def _rotate_to_landscape(local: np.ndarray, size: np.ndarray, face_part: np.ndarray) -> None:
    """Turn portrait charts by 90 degrees in place (a rotation: handedness is kept), so charts are
    wider than tall and pack more tightly."""
    for part in range(len(size)):
        w, h = size[part]
        if h > w * 1.05:
            sel = face_part == part
            u = local[sel][..., 0].copy()
            v = local[sel][..., 1].copy()
            local[sel] = np.stack([h - v, u], axis=-1)
            size[part] = (h, w)


def build_uv(topo: GridTopology, faces: np.ndarray, face_part: np.ndarray, ref_vertices: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, float]:
    """UV atlas coordinates for the template.

    Returns ``(uv, uv_faces, texels_per_metre)``: (U, 2) float32 unique UVs (one per vertex and
    chart; several where a chart is cut), (F, 3) int32 corner indices into ``uv``.
    """
    cfg = topo.config
    local, size = chart_layout(topo, faces, ref_vertices)
    _rotate_to_landscape(local, size, face_part)
    ppm, origin = pack_charts(size, cfg.atlas_size, cfg.gutter_texels)
    px = origin[face_part][:, None, :] + cfg.gutter_texels + 0.5 + local * ppm
    corner_uv = px / cfg.atlas_size
    # One UV per (vertex, chart position): dedupe corners with identical vertex and coordinates.
    keys = np.concatenate([faces.reshape(-1, 1).astype(np.float64), corner_uv.reshape(-1, 2)], axis=1)
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    uv = uniq[:, 1:].astype(np.float32)
    return uv, inverse.reshape(-1, 3).astype(np.int32), ppm


# --------------------------------------------------------------------------------------------
# Atlas images
# --------------------------------------------------------------------------------------------


def part_and_prior_atlas(uv: np.ndarray, uv_faces: np.ndarray, face_part: np.ndarray,
                         face_material: np.ndarray, size: int, gutter: int
                         ) -> tuple[np.ndarray, np.ndarray]:
    """(size, size) int16 part per texel (-1 outside charts) and (size, size, 3) uint8 prior RGB.

    The prior is dilated into the gutters (``gutter - 1`` texels) so bilinear lookups at chart
    borders never mix in black; the part map stays exact.
    """
    face_idx = rasterize_faces(uv[uv_faces], size, size)
    covered = face_idx >= 0
    part = np.where(covered, face_part[np.maximum(face_idx, 0)], -1).astype(np.int16)
    rgb_table = np.array([MATERIAL_RGB[m] for m in MATERIAL_NAMES], dtype=np.uint8)
    prior = np.zeros((size, size, 3), dtype=np.uint8)
    prior[covered] = rgb_table[face_material[face_idx[covered]]]
    if gutter > 1:
        dist, (ri, ci) = ndimage.distance_transform_edt(~covered, return_indices=True)
        near = (~covered) & (dist <= gutter - 1)
        prior[near] = prior[ri[near], ci[near]]
    return part, prior


def part_atlas_rgb(atlas_part: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 display image of a part-index atlas (white outside charts)."""
    out = np.full(atlas_part.shape + (3,), 255, dtype=np.uint8)
    m = atlas_part >= 0
    out[m] = PART_RGB[atlas_part[m]]
    return out


def mirror_texel_map(uv: np.ndarray, uv_faces: np.ndarray, faces: np.ndarray, mirror_face: np.ndarray,
                     mirror_vertex: np.ndarray, size: int) -> np.ndarray:
    """(size, size, 2) float32 atlas UV of the left/right mirror image of each texel centre
    (NaN outside the charts), for symmetric texture completion.

    A texel inside face f at barycentrics (b0, b1, b2) maps to the same barycentrics in the
    mirror face, matched corner by corner through ``mirror_vertex`` (the mirror face's corners are
    in another order because mirroring flips the winding).
    """
    out = np.full((size, size, 2), np.nan, dtype=np.float32)
    uvf = np.asarray(uv, np.float64)[uv_faces]  # (F, 3, 2)
    faces = np.asarray(faces, np.int64)
    mirror_face = np.asarray(mirror_face, np.int64)
    # All texels at once: the face of each texel centre as rasterize_faces (and a per-face loop in
    # face order) gives it, its barycentrics there, then the mirror face's corners reordered.
    face_map = rasterize_faces(uvf, size, size)
    r, c = np.nonzero(face_map >= 0)
    if len(r) == 0:
        return out
    f = face_map[r, c].astype(np.int64)
    tri = uvf[f] * size  # (n, 3, 2) texel units
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    q = np.stack([c + 0.5, r + 0.5], axis=1) - tri[:, 0]
    det = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
    l1 = (q[:, 0] * e2[:, 1] - e2[:, 0] * q[:, 1]) / det
    l2 = (e1[:, 0] * q[:, 1] - q[:, 0] * e1[:, 1]) / det
    bary = np.stack([1 - l1 - l2, l1, l2], axis=1)
    # Corner of the mirror face g holding the mirror of each corner of f.
    g_corners = faces[mirror_face]  # (F, 3)
    order = (g_corners[:, None, :] == np.asarray(mirror_vertex, np.int64)[faces][:, :, None]).argmax(2)  # (F, 3)
    g_uv = np.take_along_axis(uvf[mirror_face], order[:, :, None], axis=1)  # (F, 3, 2)
    out[r, c] = np.einsum("nk,nkd->nd", bary, g_uv[f]).astype(np.float32)
    return out
