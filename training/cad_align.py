"""Template-to-CAD alignment (paper appendix A): part labels and UVs transfer to an arbitrary CAD mesh.

The template keeps its topology (faces, part labels, UV atlas); only its vertices move, so an
aligned template is one more sample of the shape space. Steps, all in the vehicle frame
(:mod:`cad_io` puts the CAD there):

1. **Global**: anisotropic bounding-box fit (length, width, height and the box centre), then
   trimmed two-way ICP with a similarity transform (rotation, uniform scale, translation;
   Umeyama's closed form). Wheels follow with their centres only and a uniform scale, so they
   stay round.
2. **Wheels** (the paper: "ICP ... rotation, translation, and scaling"): each wheel starts at the
   CAD's tyre contact patch in its quadrant (:func:`tyre_contacts`) and gets its own trimmed ICP
   with rotation, uniform scale and translation on area samples of its surface against the CAD
   points around it; the spin about the axle, which a round wheel's ICP cannot observe, is removed.
3. **Body** (every part but the wheels), closest-point correspondences in **both directions**:
   template vertex -> closest point on the CAD surface, and CAD sample -> closest point on the
   deformed template (a barycentric row), trimmed by a distance threshold that shrinks over the
   schedule and by normal compatibility (|n_a . n_b| >= cos 60 degrees, orientation-free because
   CAD meshes are often inconsistently wound); CAD samples whose closest template face is a wheel
   are left to the wheels. CAD samples come from the CAD's **outer surface** only
   (:func:`exterior_mask`): ApolloCar3D models hold seats, wheel-well boxes and floors behind open
   window frames that an exterior shell must not be pulled onto.

   a. coarse: optimal-step non-rigid ICP (Amberg, Romdhani and Vetter, CVPR 2007) on an embedded
      deformation graph (Sumner et al. 2007): ``AlignOptions.nodes`` nodes by farthest-point
      sampling, an affine 3x4 transform each, a vertex moved by the weighted transforms of its 4
      nearest nodes; stiffness ``alpha^2 sum_edges ||G (X_a - X_b)||^2`` over a decreasing alpha
      schedule; one sparse solve (scipy.sparse, 4 x nodes unknowns, 3 right-hand sides) per step.
   b. fine: per-vertex displacements on top of (a) with the membrane energy ``beta d^T L d``
      (L the mesh's graph Laplacian) over a decreasing beta schedule, one sparse solve per step.

   The last stiffnesses stay moderate, which keeps the template's topology clean (no fold-overs;
   :func:`count_flipped_faces` counts faces that turned over).
4. **Symmetry** (optional, default on): CAD cars are left/right symmetric, so the result is
   averaged with its mirror image through the template's mirror map.

Distances: :func:`surface_distance` samples both surfaces uniformly by area and measures exact
point-to-triangle distances to the other surface (CAD -> aligned and aligned -> CAD), optionally
on the CAD's outer surface only and without the template's underbody (most ApolloCar3D models have
no floor).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

from core.types import PART_NAMES

WHEEL_PART_IDS: tuple[int, ...] = tuple(i for i, n in enumerate(PART_NAMES) if n.startswith("wheel_"))
"""Part indices of the four wheels."""


# ---------------------------------------------------------------------------------------------
# Geometry helpers
# ---------------------------------------------------------------------------------------------


def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray]:
    """Closest points of ``p`` on triangles ``(a, b, c)`` (all (..., 3)), with barycentric weights (..., 3).

    Ericson, Real-Time Collision Detection, 5.1.5, vectorised; degenerate triangles fall back to
    the nearest vertex or edge.
    """
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1 = np.einsum("...i,...i->...", ab, ap)
    d2 = np.einsum("...i,...i->...", ac, ap)
    d3 = np.einsum("...i,...i->...", ab, bp)
    d4 = np.einsum("...i,...i->...", ac, bp)
    d5 = np.einsum("...i,...i->...", ab, cp)
    d6 = np.einsum("...i,...i->...", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        v = np.where(den != 0, vb / den, 0.0)
        w = np.where(den != 0, vc / den, 0.0)
        u = 1.0 - v - w
        bary = np.stack([u, v, w], axis=-1)

        def put(mask, uu, vv, ww):
            bary[mask] = np.stack([uu[mask], vv[mask], ww[mask]], axis=-1)

        zero = np.zeros_like(d1)
        one = np.ones_like(d1)
        # Reverse of Ericson's order, so the earlier regions win where several tests hold.
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), zero, 1 - t, t)  # edge BC
        t = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), 1 - t, zero, t)  # edge AC
        put((d6 >= 0) & (d5 <= d6), zero, zero, one)  # vertex C
        t = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), 1 - t, t, zero)  # edge AB
        put((d3 >= 0) & (d4 <= d3), zero, one, zero)  # vertex B
        put((d1 <= 0) & (d2 <= 0), one, zero, zero)  # vertex A
    bary = np.nan_to_num(bary, nan=1.0 / 3.0)
    q = bary[..., 0:1] * a + bary[..., 1:2] * b + bary[..., 2:3] * c
    return q, bary


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) unit face normals (zero for degenerate faces)."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    vn = np.zeros_like(vertices, dtype=np.float64)
    for i in range(3):
        np.add.at(vn, faces[:, i], n)
    ln = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.divide(vn, ln, out=np.zeros_like(vn), where=ln > 0)


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``count`` points uniformly by area: (points (n, 3), face index (n,), barycentric (n, 3))."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    prob = area / area.sum()
    fi = rng.choice(len(faces), size=count, p=prob)
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    pts = bary[:, 0:1] * a[fi] + bary[:, 1:2] * b[fi] + bary[:, 2:3] * c[fi]
    return pts, fi, bary


class SurfaceQuery:
    """Closest points on a triangle mesh: KD-tree over a dense per-triangle point set for candidate
    triangles, then exact point-to-triangle distances. The result is exact whenever the true closest
    triangle is among the triangles of the ``k`` nearest helper points (always, in practice, for
    helper spacing well below the query distances of interest); otherwise it is an upper bound."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, spacing: float = 0.03, max_sub: int = 24):
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        a, b, c = (self.vertices[self.faces[:, i]] for i in range(3))
        self._abc = (a, b, c)
        edge = np.max(np.stack([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                                np.linalg.norm(a - c, axis=1)]), axis=0)
        nsub = np.clip(np.ceil(edge / spacing).astype(int), 1, max_sub)
        pts, ids = [], []
        for n in np.unique(nsub):
            sel = np.nonzero(nsub == n)[0]
            ii, jj = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
            keep = ii + jj <= n
            bv, bw = ii[keep] / n, jj[keep] / n
            bu = 1 - bv - bw
            if n == 1:  # vertices only would miss the middle of small triangles: add the centroid
                bu, bv, bw = np.append(bu, 1 / 3), np.append(bv, 1 / 3), np.append(bw, 1 / 3)
            P = (bu[None, :, None] * a[sel, None] + bv[None, :, None] * b[sel, None]
                 + bw[None, :, None] * c[sel, None])
            pts.append(P.reshape(-1, 3))
            ids.append(np.repeat(sel, len(bu)))
        self._pts = np.concatenate(pts)
        self._ids = np.concatenate(ids)
        self._tree = cKDTree(self._pts)
        self.face_normals = face_normals(self.vertices, self.faces)

    def closest(self, points: np.ndarray, k: int = 8, chunk: int = 20000
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For (N, 3) points: closest surface points (N, 3), distances (N,), faces (N,), barycentric (N, 3)."""
        points = np.asarray(points, dtype=np.float64)
        k = min(k, len(self._pts))
        out_q = np.empty_like(points)
        out_d = np.empty(len(points))
        out_f = np.empty(len(points), dtype=np.int64)
        out_b = np.empty((len(points), 3))
        a, b, c = self._abc
        for s in range(0, len(points), chunk):
            p = points[s:s + chunk]
            _, nn = self._tree.query(p, k=k)
            nn = nn.reshape(len(p), -1)
            cand = self._ids[nn]  # (n, k), duplicates are harmless
            q, bary = closest_point_on_triangles(p[:, None, :], a[cand], b[cand], c[cand])
            d2 = np.sum((q - p[:, None, :]) ** 2, axis=-1)
            j = np.argmin(d2, axis=1)
            r = np.arange(len(p))
            out_q[s:s + chunk] = q[r, j]
            out_d[s:s + chunk] = np.sqrt(d2[r, j])
            out_f[s:s + chunk] = cand[r, j]
            out_b[s:s + chunk] = bary[r, j]
        return out_q, out_d, out_f, out_b


def view_directions() -> np.ndarray:
    """(13, 3) unit view directions, one of each opposite pair of the 26 cube face, edge and corner
    directions (an orthographic silhouette is the same seen from d and -d)."""
    g = [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) > (0, 0, 0)]
    g = np.array(g, dtype=np.float64)
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def hull_depth(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, pixel: float = 0.01) -> np.ndarray:
    """(N,) how deep each point lies inside the mesh's visual hull, metres (0 on its boundary).

    The visual hull is the intersection of the mesh's orthographic silhouettes from the 13
    directions of :func:`view_directions`; a point's depth is the smallest distance, over the views,
    from its projection to the edge of that view's silhouette (distance transform at ``pixel``
    resolution), an upper bound of its true distance to the hull's boundary.
    """
    import cv2

    pts = np.asarray(points, dtype=np.float64)
    V = np.asarray(vertices, dtype=np.float64)
    Fc = np.asarray(faces, dtype=np.int64)
    depth = np.full(len(pts), np.inf)
    for d in view_directions():
        a = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(d, a)
        uv_v = np.stack([V @ a, V @ b], axis=1)
        uv_p = np.stack([pts @ a, pts @ b], axis=1)
        lo = uv_v.min(axis=0) - 4 * pixel
        size = np.ceil((uv_v.max(axis=0) + 4 * pixel - lo) / pixel).astype(int) + 1
        mask = np.zeros((size[1], size[0]), dtype=np.uint8)
        tri = np.round((uv_v[Fc] - lo) / pixel).astype(np.int32)  # (F, 3, 2) as (col, row)
        for t in tri:  # one convex fill per triangle (fillPoly of many polygons is even-odd)
            cv2.fillConvexPoly(mask, t, 1)
        dt = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
        ij = np.clip(np.round((uv_p - lo) / pixel).astype(int), 0, size - 1)
        depth = np.minimum(depth, dt[ij[:, 1], ij[:, 0]] * pixel)
    return depth


def exterior_mask(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, tol: float = 0.05,
                  pixel: float = 0.01) -> np.ndarray:
    """(N,) bool: surface points of a mesh on its outside, within ``tol`` of its visual hull's boundary.

    CAD car models often hold interior geometry (seats, dashboard, wheel-well boxes, a floor with a
    transmission tunnel) seen through open window frames; an exterior template shell cannot and
    should not follow it. Silhouettes close the windows, so those surfaces lie deep inside the
    visual hull (:func:`hull_depth`) while the body panels, glass and tyres lie on its boundary
    (concave details deeper than ``tol``, such as the inner wheel wells, count as interior).
    """
    return hull_depth(points, vertices, faces, pixel=pixel) <= tol


@dataclass(frozen=True)
class SurfaceStats:
    """Surface distance between an aligned template and its CAD mesh, metres."""

    cad_to_mesh_mean: float
    cad_to_mesh_p95: float
    mesh_to_cad_mean: float
    mesh_to_cad_p95: float

    @property
    def symmetric_mean(self) -> float:
        """Mean of the two directed means."""
        return 0.5 * (self.cad_to_mesh_mean + self.mesh_to_cad_mean)

    @property
    def symmetric_p95(self) -> float:
        """Mean of the two directed 95th percentiles."""
        return 0.5 * (self.cad_to_mesh_p95 + self.mesh_to_cad_p95)

    def as_dict(self) -> dict[str, float]:
        return {"cad_to_mesh_mean_m": self.cad_to_mesh_mean, "cad_to_mesh_p95_m": self.cad_to_mesh_p95,
                "mesh_to_cad_mean_m": self.mesh_to_cad_mean, "mesh_to_cad_p95_m": self.mesh_to_cad_p95,
                "symmetric_mean_m": self.symmetric_mean, "symmetric_p95_m": self.symmetric_p95}


def surface_distance(verts_mesh: np.ndarray, faces_mesh: np.ndarray, verts_cad: np.ndarray, faces_cad: np.ndarray,
                     samples: int = 20000, seed: int = 0, cad_query: SurfaceQuery | None = None,
                     mesh_face_mask: np.ndarray | None = None, cad_exterior_only: bool = False) -> SurfaceStats:
    """Directed surface distances both ways from ``samples`` area-uniform points per surface.

    ``mesh_face_mask`` (F,) bool restricts the mesh -> CAD samples to those faces (e.g. to leave
    out an underbody that the CAD model does not have); the CAD -> mesh direction always uses the
    whole mesh.
    """
    rng = np.random.default_rng(seed)
    verts_mesh = np.asarray(verts_mesh, float)
    faces_mesh = np.asarray(faces_mesh, np.int64)
    qm = SurfaceQuery(verts_mesh, faces_mesh, spacing=0.02)
    qc = cad_query if cad_query is not None else SurfaceQuery(verts_cad, faces_cad, spacing=0.02)
    pc, _, _ = sample_surface(np.asarray(verts_cad, float), np.asarray(faces_cad), samples, rng)
    if cad_exterior_only:
        pc = pc[exterior_mask(pc, verts_cad, faces_cad)]
    sampled = faces_mesh if mesh_face_mask is None else faces_mesh[np.asarray(mesh_face_mask, bool)]
    pm, _, _ = sample_surface(verts_mesh, sampled, samples, rng)
    d_cm = qm.closest(pc, k=12)[1]
    d_mc = qc.closest(pm, k=12)[1]
    return SurfaceStats(float(d_cm.mean()), float(np.percentile(d_cm, 95)),
                        float(d_mc.mean()), float(np.percentile(d_mc, 95)))


def underbody_faces(vertices: np.ndarray, faces: np.ndarray, face_part: np.ndarray, cos_down: float = 0.5
                    ) -> np.ndarray:
    """(F,) bool: chassis faces facing down (normal z < -cos_down), the floor many CAD models lack."""
    n = face_normals(np.asarray(vertices, float), np.asarray(faces, np.int64))
    return (np.asarray(face_part) == PART_NAMES.index("chassis")) & (n[:, 2] < -cos_down)


def count_flipped_faces(before: np.ndarray, after: np.ndarray, faces: np.ndarray, cos_limit: float = 0.0) -> int:
    """Faces whose normal turned by more than 90 degrees (dot < ``cos_limit``) between two vertex sets."""
    n0 = face_normals(np.asarray(before, float), faces)
    n1 = face_normals(np.asarray(after, float), faces)
    ok = (np.linalg.norm(n0, axis=1) > 0) & (np.linalg.norm(n1, axis=1) > 0)
    return int(np.sum((np.einsum("ij,ij->i", n0, n1) < cos_limit) & ok))


# ---------------------------------------------------------------------------------------------
# Similarity fitting
# ---------------------------------------------------------------------------------------------


def fit_similarity(src: np.ndarray, dst: np.ndarray, w: np.ndarray | None = None, scale: bool = True
                   ) -> tuple[float, np.ndarray, np.ndarray]:
    """Weighted Umeyama: s, R, t minimising sum w ||s R src + t - dst||^2."""
    w = np.ones(len(src)) if w is None else np.asarray(w, float)
    ws = w.sum()
    mu_s = (w[:, None] * src).sum(0) / ws
    mu_d = (w[:, None] * dst).sum(0) / ws
    xs, xd = src - mu_s, dst - mu_d
    cov = (w[:, None] * xd).T @ xs / ws
    U, S, Vt = np.linalg.svd(cov)
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    var_s = (w * np.sum(xs ** 2, axis=1)).sum() / ws
    s = float(np.trace(np.diag(S) @ D) / var_s) if scale and var_s > 0 else 1.0
    t = mu_d - s * R @ mu_s
    return s, R, t


def _remove_axle_spin(R: np.ndarray) -> np.ndarray:
    """Drop the rotation about the wheel axle (vehicle y), which a round wheel's ICP cannot observe."""
    from scipy.spatial.transform import Rotation

    rv = Rotation.from_matrix(R).as_rotvec()
    rv[1] = 0.0
    return Rotation.from_rotvec(rv).as_matrix()


def _similarity_icp(src: np.ndarray, cad_pts: np.ndarray, cad_tree: cKDTree, iters: int, trims: list[float],
                    reverse: bool = True, wheel: bool = False
                    ) -> tuple[float, np.ndarray, np.ndarray]:
    """Two-way trimmed ICP for a similarity transform of ``src`` onto the points ``cad_pts``.

    ``trims`` gives the distance threshold per iteration (metres). Returns (s, R, t) of the total
    transform applied to ``src``.
    """
    s_tot, R_tot, t_tot = 1.0, np.eye(3), np.zeros(3)
    cur = src.copy()
    for it in range(iters):
        thr = trims[min(it, len(trims) - 1)]
        d, j = cad_tree.query(cur)
        keep = d < thr
        A, B = [cur[keep]], [cad_pts[j[keep]]]
        if reverse:
            src_tree = cKDTree(cur)
            d2, i2 = src_tree.query(cad_pts)
            k2 = d2 < thr
            A.append(cur[i2[k2]])
            B.append(cad_pts[k2])
        A, B = np.concatenate(A), np.concatenate(B)
        if len(A) < 10:
            break
        s, R, t = fit_similarity(A, B)
        if wheel:
            R = _remove_axle_spin(R)
            # re-fit the translation for the spin-free rotation
            t = B.mean(0) - s * R @ A.mean(0)
        cur = s * cur @ R.T + t
        s_tot, R_tot, t_tot = s * s_tot, R @ R_tot, s * R @ t_tot + t
    return s_tot, R_tot, t_tot


# ---------------------------------------------------------------------------------------------
# Non-rigid ICP (Amberg et al. 2007)
# ---------------------------------------------------------------------------------------------


def _edges(faces: np.ndarray) -> np.ndarray:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.sort(e, axis=1)
    return np.unique(e, axis=0)


@dataclass(frozen=True)
class AlignOptions:
    """Tuning of :func:`align_template_to_cad` (defaults measured on ApolloCar3D)."""

    cad_samples: int = 12000
    """Area-uniform CAD surface samples for the CAD -> template term and the wheel ICP."""
    stiffness: tuple[float, ...] = (20.0, 10.0, 5.0, 2.5, 1.25, 0.6)
    """NICP stiffness schedule (alpha), from stiff to soft."""
    nodes: int = 400
    """Deformation-graph nodes of the coarse body stage."""
    membrane: tuple[float, ...] = (4.0, 1.0, 0.3)
    """Membrane weights (beta) of the per-vertex refinement stage, from stiff to soft; () skips it."""
    iters_per_level: int = 2
    """Correspondence updates per stiffness level."""
    gamma: float = 1.0
    """Weight of the translation column against the linear part in the stiffness term."""
    trim_start: float = 0.8
    """Correspondence distance threshold at the stiffest level, metres (decreases geometrically)."""
    trim_end: float = 0.04
    """Correspondence distance threshold at the softest level, metres."""
    normal_cos: float = 0.5
    """Minimum |cos| between the normals of corresponding points (60 degrees)."""
    reverse_weight: float = 1.0
    """Weight of the CAD -> template term relative to the template -> CAD term (per point, rescaled
    so both directions count as much in total)."""
    contact_height: float = 0.04
    """CAD points this close to the lowest point are tyre contact patches (wheel initialisation), metres."""
    wheel_margin: float = 1.35
    """CAD points within this factor of the wheel radius around the template wheel feed its ICP."""
    exterior_only: bool = True
    """Fit only the CAD's outer surface (:func:`exterior_mask`), not its interior geometry."""
    symmetric: bool = True
    """Average the result with its mirror image (needs the template's mirror map)."""
    seed: int = 0


@dataclass(frozen=True)
class AlignResult:
    """The template's vertices deformed onto one CAD mesh (template topology, parts and UVs unchanged)."""

    vertices: np.ndarray
    """(V, 3) float64 aligned template vertices, vehicle frame, metres."""
    global_scale: float
    """Uniform scale of the global similarity (after the anisotropic box fit)."""
    box_scale: np.ndarray
    """(3,) anisotropic box-fit scale along x, y, z."""
    wheel_scales: dict[str, float] = field(default_factory=dict)
    """Per-wheel uniform scale relative to the template's wheel, by part name."""
    flipped_faces: int = 0
    """Faces whose normal turned by more than 90 degrees relative to the box-fitted template."""


def farthest_point_sampling(points: np.ndarray, count: int) -> np.ndarray:
    """Indices of ``count`` points spread by greedy farthest-point sampling (deterministic, from the
    point nearest the centroid)."""
    count = min(count, len(points))
    idx = np.empty(count, dtype=np.int64)
    idx[0] = int(np.argmin(np.sum((points - points.mean(0)) ** 2, axis=1)))
    d = np.sum((points - points[idx[0]]) ** 2, axis=1)
    for i in range(1, count):
        idx[i] = int(np.argmax(d))
        d = np.minimum(d, np.sum((points - points[idx[i]]) ** 2, axis=1))
    return idx


def _graph_laplacian(faces: np.ndarray, n: int) -> sp.csr_matrix:
    """Uniform graph Laplacian (n x n, positive semi-definite) of the mesh edges."""
    E = _edges(faces)
    A = sp.csr_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n))
    A = A + A.T
    return (sp.diags(np.asarray(A.sum(axis=1)).ravel()) - A).tocsr()


class _Correspondences:
    """Closest-point pairs in both directions between the deformed body and the CAD samples."""

    def __init__(self, cadq: SurfaceQuery, cad_pts: np.ndarray, cad_nrm: np.ndarray, opts: AlignOptions):
        self.cadq, self.cad_pts, self.cad_nrm, self.opts = cadq, cad_pts, cad_nrm, opts

    def __call__(self, full: np.ndarray, faces: np.ndarray, body_vid: np.ndarray, loc: np.ndarray,
                 wheel_face: np.ndarray, thr: float):
        """Returns (w1 (n,), targets (n, 3), B (m x n) barycentric rows on body vertices, CAD points (m, 3))."""
        cur = full[body_vid]
        vn = vertex_normals(full, faces)[body_vid]
        q, d, f, _ = self.cadq.closest(cur, k=8)
        cosn = np.abs(np.einsum("ij,ij->i", vn, self.cadq.face_normals[f]))
        w1 = ((d < thr) & (cosn >= self.opts.normal_cos)).astype(float)
        tq = SurfaceQuery(full, faces, spacing=0.05)
        _, d2, f2, b2 = tq.closest(self.cad_pts, k=6)
        cos2 = np.abs(np.einsum("ij,ij->i", tq.face_normals[f2], self.cad_nrm))
        keep = (d2 < thr) & (cos2 >= self.opts.normal_cos) & ~wheel_face[f2]
        m2 = np.nonzero(keep)[0]
        tri = loc[faces[f2[m2]]]
        ok = np.all(tri >= 0, axis=1)
        m2, tri = m2[ok], tri[ok]
        m = len(m2)
        B = sp.csr_matrix((b2[m2].ravel(), (np.repeat(np.arange(m), 3), tri.ravel())), shape=(m, len(body_vid)))
        return w1, q, B, self.cad_pts[m2]


def _nicp_body(V0: np.ndarray, faces: np.ndarray, body_vid: np.ndarray, body_faces: np.ndarray,
               corr: _Correspondences, opts: AlignOptions, wheel_face: np.ndarray) -> np.ndarray:
    """Body deformation: deformation-graph NICP, then a per-vertex membrane refinement.

    Stage A (coarse, Amberg et al.'s optimal-step NICP on an embedded deformation graph, Sumner et
    al. 2007): ``opts.nodes`` graph nodes by farthest-point sampling, each with an affine 3x4
    transform; a vertex moves with the weighted transforms of its 4 nearest nodes; the stiffness
    ``alpha^2 sum_edges ||G (X_a - X_b)||^2`` ties neighbouring nodes (nodes sharing a vertex).
    Stage B (fine): displacements ``delta`` of every body vertex on top of stage A with the
    membrane energy ``beta delta^T L delta`` (L the mesh's graph Laplacian), so details finer than
    the node spacing fit the CAD without changing the mesh's connectivity.
    Returns the new full vertex array.
    """
    n = len(body_vid)
    loc = np.full(len(V0), -1, dtype=np.int64)
    loc[body_vid] = np.arange(n)
    Vb = V0[body_vid]
    Vh = np.hstack([Vb, np.ones((n, 1))])

    # --- stage A: deformation graph
    K = min(opts.nodes, n)
    nodes = farthest_point_sampling(Vb, K)
    kk = min(4, K - 1) if K > 1 else 1
    dist, nn = cKDTree(Vb[nodes]).query(Vb, k=kk + 1)
    dmax = dist[:, -1:] + 1e-9
    w = (1.0 - dist[:, :-1] / dmax) ** 2
    w /= w.sum(axis=1, keepdims=True)
    nn = nn[:, :-1]
    # D: (n x 4K), vertex i = sum_k w_ik X_{nn_ik}^T [v_i, 1]
    rows = np.repeat(np.arange(n), kk * 4)
    cols = (4 * nn[:, :, None] + np.arange(4)[None, None, :]).reshape(-1)
    vals = (w[:, :, None] * Vh[:, None, :]).reshape(-1)
    D = sp.csr_matrix((vals, (rows, cols)), shape=(n, 4 * K))
    # node graph edges: nodes that share a vertex
    pairs = np.concatenate([nn[:, [a, b]] for a in range(kk) for b in range(a + 1, kk)]) if kk > 1 \
        else np.zeros((0, 2), dtype=np.int64)
    E = np.unique(np.sort(pairs, axis=1), axis=0) if len(pairs) else pairs
    E = E[E[:, 0] != E[:, 1]]
    ne = len(E)
    G = np.array([1.0, 1.0, 1.0, opts.gamma])
    rr = (4 * np.arange(ne)[:, None] + np.arange(4)[None, :]).ravel()
    ci = (4 * E[:, 0:1] + np.arange(4)[None, :]).ravel()
    cj = (4 * E[:, 1:2] + np.arange(4)[None, :]).ravel()
    g = np.tile(G, ne)
    MG = sp.csr_matrix((np.concatenate([-g, g]), (np.concatenate([rr, rr]), np.concatenate([ci, cj]))),
                       shape=(4 * ne, 4 * K))
    # node edges are as long as the node spacing: scale so alpha means the same for any node count
    MtM = (MG.T @ MG).tocsr() * (n / max(ne, 1))
    X = np.tile(np.vstack([np.eye(3), np.zeros((1, 3))]), (K, 1))
    eps = 1e-6
    DtD = (D.T @ D).tocsr() + 1e-6 * sp.eye(4 * K)

    levels = len(opts.stiffness)
    trims = np.geomspace(opts.trim_start, opts.trim_end, levels + len(opts.membrane))
    full = V0.copy()
    for li, alpha in enumerate(opts.stiffness):
        for _ in range(opts.iters_per_level):
            full[body_vid] = D @ X
            w1, q, B, P2 = corr(full, faces, body_vid, loc, wheel_face, trims[li])
            lam2 = opts.reverse_weight * max(w1.sum(), 1.0) / max(B.shape[0], 1)
            BD = (B @ D)
            WD = sp.diags(w1) @ D
            Aw = (alpha ** 2) * MtM + WD.T @ WD + lam2 * (BD.T @ BD) + eps * DtD
            rhs = WD.T @ (w1[:, None] * q) + lam2 * (BD.T @ P2) + eps * (D.T @ (D @ X))
            X = spla.splu(Aw.tocsc(), permc_spec="COLAMD").solve(np.asarray(rhs))
    full[body_vid] = D @ X

    # --- stage B: membrane refinement of per-vertex displacements
    Lap = _graph_laplacian(loc[body_faces], n)
    base = full[body_vid].copy()
    for bi, beta in enumerate(opts.membrane):
        for _ in range(opts.iters_per_level):
            w1, q, B, P2 = corr(full, faces, body_vid, loc, wheel_face, trims[levels + bi])
            lam2 = opts.reverse_weight * max(w1.sum(), 1.0) / max(B.shape[0], 1)
            A = beta * Lap + sp.diags(w1 + 1e-4) + lam2 * (B.T @ B)
            rhs = (w1[:, None] * q + 1e-4 * full[body_vid] + lam2 * (B.T @ P2)) + beta * (Lap @ base)
            full[body_vid] = spla.splu(A.tocsc(), permc_spec="COLAMD").solve(np.asarray(rhs))
    return full


def tyre_contacts(vertices: np.ndarray, faces: np.ndarray, height: float, rng: np.random.Generator,
                  samples: int = 60000, min_points: int = 5) -> dict[tuple[int, int], np.ndarray]:
    """Tyre contact points of a CAD car, by quadrant ((sign x, sign y) -> (3,) x, y, z at the ground).

    The surface below ``height`` above the lowest point is cut into the four quadrants; the middle of
    each cut (between its 5th and 95th percentiles) lies below the axle. The two wheels of an axle
    share their x (the mean of both sides where both were found). Quadrants with fewer than
    ``min_points`` samples are left out.
    """
    pts, _, _ = sample_surface(vertices, faces, samples, rng)
    z0 = float(vertices[:, 2].min())
    g = pts[pts[:, 2] < z0 + height]
    found: dict[tuple[int, int], np.ndarray] = {}
    for sx in (1, -1):
        for sy in (1, -1):
            q = g[(np.sign(g[:, 0]) == sx) & (np.sign(g[:, 1]) == sy)]
            if len(q) >= min_points:
                mid = 0.5 * (np.percentile(q[:, :2], 5, axis=0) + np.percentile(q[:, :2], 95, axis=0))
                found[(sx, sy)] = np.array([mid[0], mid[1], z0])
        if (sx, 1) in found and (sx, -1) in found:
            x = 0.5 * (found[(sx, 1)][0] + found[(sx, -1)][0])
            found[(sx, 1)][0] = found[(sx, -1)][0] = x
    return found


def _fit_wheels(V1: np.ndarray, F: np.ndarray, part: np.ndarray, body_vid: np.ndarray, Vc: np.ndarray,
                Fc: np.ndarray, cad_pts: np.ndarray, s_wheel0: float, opts: AlignOptions,
                rng: np.random.Generator) -> tuple[np.ndarray, dict[str, float]]:
    """(vertices with each wheel placed, each wheel's scale): rigid + scale ICP of each wheel, on area
    samples of the template wheel's surface, started from the CAD's tyre contact patch in the wheel's
    quadrant (the lowest CAD points). A wheel with too few CAD points near it keeps the global scale."""
    V2 = V1.copy()
    contact = tyre_contacts(Vc, Fc, opts.contact_height, rng)
    wheel_scales: dict[str, float] = {}
    for pid in WHEEL_PART_IDS:
        wf = F[part == pid]
        vids = np.setdiff1d(np.unique(wf), body_vid)
        if len(vids) < 4:
            continue
        W = V1[vids]
        c = W.mean(0)
        target = contact.get((int(np.sign(c[0])), int(np.sign(c[1]))))
        if target is not None:
            shift = target - np.array([c[0], c[1], W[:, 2].min()])
            W = W + shift
            c = c + shift
        ext = np.ptp(W, axis=0)
        radius = 0.5 * max(ext[0], ext[2])
        half_w = 0.5 * ext[1]
        near = ((np.abs(cad_pts[:, 0] - c[0]) < opts.wheel_margin * radius)
                & (np.abs(cad_pts[:, 2] - c[2]) < opts.wheel_margin * radius)
                & (np.abs(cad_pts[:, 1] - c[1]) < half_w + 0.35 * radius))
        if near.sum() < 20:
            wheel_scales[PART_NAMES[pid]] = s_wheel0
            continue
        pts = cad_pts[near] - c
        Vw = V1.copy()
        Vw[vids] = W
        ws, _, _ = sample_surface(Vw - c, wf, 800, rng)
        s, R, t = _similarity_icp(ws, pts, cKDTree(pts), iters=15,
                                  trims=[f * radius for f in (0.4, 0.3, 0.2, 0.15, 0.1, 0.07)],
                                  wheel=True)
        V2[vids] = s * (W - c) @ R.T + t + c
        wheel_scales[PART_NAMES[pid]] = float(s * s_wheel0)
    return V2, wheel_scales


def align_template_to_cad(template, cad, mirror: np.ndarray | None = None,
                          options: AlignOptions | None = None) -> AlignResult:
    """Deform the template's vertices onto a CAD mesh (both in the vehicle frame).

    ``template`` is a :class:`core.types.VehicleMesh` (or anything with ``vertices``, ``faces``,
    ``face_part``); ``cad`` has ``vertices`` and ``faces`` (a :class:`cad_io.CadMesh`); ``mirror`` is
    the template's (V,) left/right mirror vertex map (used when ``options.symmetric``).
    """
    opts = options or AlignOptions()
    rng = np.random.default_rng(opts.seed)
    V = np.asarray(template.vertices, dtype=np.float64)
    F = np.asarray(template.faces, dtype=np.int64)
    part = np.asarray(template.face_part)
    Vc = np.asarray(cad.vertices, dtype=np.float64)
    Fc = np.asarray(cad.faces, dtype=np.int64)

    # 1a. anisotropic box fit
    lo_t, hi_t = V.min(0), V.max(0)
    lo_c, hi_c = Vc.min(0), Vc.max(0)
    box_scale = (hi_c - lo_c) / np.maximum(hi_t - lo_t, 1e-9)
    V1 = (V - (lo_t + hi_t) / 2) * box_scale + (lo_c + hi_c) / 2

    cadq = SurfaceQuery(Vc, Fc, spacing=0.03)
    cad_pts, cfi, _ = sample_surface(Vc, Fc, opts.cad_samples, rng)
    if opts.exterior_only:
        ext = exterior_mask(cad_pts, Vc, Fc)
        cad_pts, cfi = cad_pts[ext], cfi[ext]
    cad_nrm = cadq.face_normals[cfi]
    cad_tree = cKDTree(cad_pts)

    # 1b. similarity ICP of the whole template (vertices) against the CAD samples
    s_g, R_g, t_g = _similarity_icp(V1, cad_pts, cad_tree, iters=6, trims=[0.3, 0.2, 0.15, 0.1, 0.1, 0.1])
    V1 = s_g * V1 @ R_g.T + t_g
    # wheels follow the box fit with their centres only: an anisotropic scale would make them elliptic
    s_wheel0 = float(np.sqrt(box_scale[0] * box_scale[2])) * s_g
    for pid in WHEEL_PART_IDS:
        vids = np.unique(F[part == pid])
        if len(vids):
            c0, c1 = V[vids].mean(0), V1[vids].mean(0)
            V1[vids] = c1 + s_wheel0 * (V[vids] - c0) @ R_g.T

    wheel_face = np.isin(part, WHEEL_PART_IDS)
    body_faces = F[~wheel_face]
    body_vid = np.unique(body_faces)
    # vertices on both a wheel face and a body face belong to the body

    # 2. wheels: rigid + scale ICP each, from the CAD's tyre contact patches
    V2, wheel_scales = _fit_wheels(V1, F, part, body_vid, Vc, Fc, cad_pts, s_wheel0, opts, rng)

    # 3. body NICP (the placed wheels take the CAD's tyre points out of the body's data term)
    V2 = _nicp_body(V2, F, body_vid, body_faces, _Correspondences(cadq, cad_pts, cad_nrm, opts), opts,
                    wheel_face)

    # 4. symmetry through the mirror map
    if opts.symmetric and mirror is not None:
        mirror = np.asarray(mirror, dtype=np.int64)
        Mv = V2[mirror] * np.array([1.0, -1.0, 1.0])
        mid = 0.5 * (hi_c[1] + lo_c[1])
        Mv[:, 1] += 2 * mid
        V2 = 0.5 * (V2 + Mv)

    flipped = count_flipped_faces(V1, V2, F)
    return AlignResult(vertices=V2, global_scale=float(s_g), box_scale=box_scale,
                       wheel_scales=wheel_scales, flipped_faces=flipped)
