"""Shape accuracy: width / height / length errors and mesh-to-mesh distance (docs/design.md#shape-errors).

W/H/L error follows the paper (§8, reconstruction accuracy on ApolloCar3D): the mean absolute error
per dimension in metres, and as a percentage of the mean ground-truth dimension ("compared with the
mean model (2.082 m x 1.622 m x 4.789 m) the average error is 2.40% / 4.87% / 2.69%": 0.050 / 2.082
= 2.40%). The mean of per-instance relative errors is reported too.

Mesh-to-mesh distance: points sampled uniformly on each surface (fixed seed, trimesh's
``sample_surface``) and their exact distance to the closest point of the other surface (vectorised
point-triangle distance, Ericson's "Real-Time Collision Detection" 5.1.5; trimesh's own
``closest_point`` needs the optional ``rtree`` package, which the project does not ship); reported as the mean of
the two directed means (symmetric mean surface distance), each direction, and the symmetric maximum
(Hausdorff on the samples).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DimensionError:
    """Errors of (width, height, length) over matched pairs."""

    mean_abs_m: tuple[float, float, float]
    """Mean |pred - gt| per dimension (W, H, L), metres."""
    percent_of_mean_gt: tuple[float, float, float]
    """mean_abs_m / mean ground-truth dimension x 100 (the paper's percentage)."""
    mean_relative_percent: tuple[float, float, float]
    """Mean of |pred - gt| / gt x 100 per instance."""
    mean_gt_m: tuple[float, float, float]
    """Mean ground-truth (W, H, L), metres."""
    count: int
    """Number of pairs."""

    def to_dict(self) -> dict:
        keys = ("width", "height", "length")
        return {"count": self.count,
                "mean_abs_m": dict(zip(keys, self.mean_abs_m)),
                "percent_of_mean_gt": dict(zip(keys, self.percent_of_mean_gt)),
                "mean_relative_percent": dict(zip(keys, self.mean_relative_percent)),
                "mean_gt_m": dict(zip(keys, self.mean_gt_m))}


def dimension_errors(pred_whl: np.ndarray, gt_whl: np.ndarray) -> DimensionError:
    """W/H/L errors of (N, 3) predicted vs ground-truth dimensions (width, height, length), metres."""
    p = np.asarray(pred_whl, dtype=np.float64).reshape(-1, 3)
    g = np.asarray(gt_whl, dtype=np.float64).reshape(-1, 3)
    if p.shape != g.shape:
        raise ValueError(f"{len(p)} predictions but {len(g)} ground-truth dimensions")
    if len(p) == 0:
        nan3 = (float("nan"),) * 3
        return DimensionError(nan3, nan3, nan3, nan3, 0)
    err = np.abs(p - g)
    mae = err.mean(axis=0)
    mean_gt = g.mean(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        pct = mae / mean_gt * 100.0
        rel = (err / g).mean(axis=0) * 100.0
    t = lambda a: tuple(float(x) for x in a)
    return DimensionError(t(mae), t(pct), t(rel), t(mean_gt), len(p))


def mesh_dimensions(vertices: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0),
                    forward: tuple[float, float, float] = (1.0, 0.0, 0.0)) -> np.ndarray:
    """(3,) width, height, length of a mesh: its extents across, along ``up`` and along ``forward``.

    Defaults are the project's vehicle frame (x forward, y left, z up). ApolloCar3D models: x right,
    y down, z forward, i.e. ``up=(0, -1, 0)``, ``forward=(0, 0, 1)``.
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    up_v = np.asarray(up, dtype=np.float64)
    fw = np.asarray(forward, dtype=np.float64)
    up_v /= np.linalg.norm(up_v)
    fw = fw - up_v * (fw @ up_v)
    fw /= np.linalg.norm(fw)
    side = np.cross(up_v, fw)

    def ext(a):
        s = v @ a
        return float(s.max() - s.min())

    return np.array([ext(side), ext(up_v), ext(fw)])


@dataclass(frozen=True)
class MeshDistance:
    """Surface distances between a predicted and a ground-truth mesh, metres."""

    symmetric_mean: float
    """(pred->gt mean + gt->pred mean) / 2."""
    pred_to_gt_mean: float
    """Mean distance of points on the prediction to the ground-truth surface (accuracy)."""
    gt_to_pred_mean: float
    """Mean distance of points on the ground truth to the predicted surface (completeness)."""
    hausdorff: float
    """Largest of all sampled distances, both directions."""
    samples: int
    """Points sampled per surface."""

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _pair_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(N,) distance from points p (N, 3) to triangles (a, b, c) (N, 3 each), pairwise."""
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    with np.errstate(divide="ignore", invalid="ignore"):
        # Voronoi regions in Ericson's order: vertex A, B, edge AB, vertex C, edge AC, edge BC, face
        conds = [(d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3), (vc <= 0) & (d1 >= 0) & (d3 <= 0),
                 (d6 >= 0) & (d5 <= d6), (vb <= 0) & (d2 >= 0) & (d6 <= 0),
                 (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)]
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        inv = 1.0 / (va + vb + vc)
        v = np.select(conds, [0.0, 1.0, d1 / (d1 - d3), 0.0, 0.0, 1.0 - t_bc], vb * inv)
        w = np.select(conds, [0.0, 0.0, 0.0, 1.0, d2 / (d2 - d6), t_bc], vc * inv)
    q = a + ab * v[:, None] + ac * w[:, None]
    d = np.linalg.norm(q - p, axis=-1)
    return np.where(np.isfinite(d), d, np.inf)  # degenerate triangles: their vertices still count


def point_triangle_distance(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """(P,) exact distance from each point (P, 3) to the nearest of the triangles (F, 3, 3).

    Pruned with KD-trees: the nearest vertex gives an upper bound ``u``; only triangles whose
    bounding sphere (centroid, radius) comes within ``u`` can be closer, and only those are tested.
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(tris, dtype=np.float64).reshape(-1, 3, 3)
    if len(pts) == 0:
        return np.zeros(0)
    if len(t) == 0:
        return np.full(len(pts), np.inf)
    verts = t.reshape(-1, 3)
    upper, _ = cKDTree(verts).query(pts)
    cent = t.mean(axis=1)
    rad = np.linalg.norm(t - cent[:, None, :], axis=2).max(axis=1)
    best = upper.copy()
    # Large triangles would blow up the ball queries: test the largest 5% against every point.
    big = rad > np.quantile(rad, 0.95)
    pairs = []
    big_idx = np.nonzero(big)[0]
    if len(big_idx):
        pairs.append((np.repeat(np.arange(len(pts)), len(big_idx)), np.tile(big_idx, len(pts))))
    small_idx = np.nonzero(~big)[0]
    if len(small_idx):
        tree = cKDTree(cent[small_idx])
        groups = tree.query_ball_point(pts, upper + rad[small_idx].max() + 1e-12)
        pi = np.repeat(np.arange(len(pts)), [len(g) for g in groups])
        ti = small_idx[np.concatenate([np.asarray(g, dtype=np.int64) for g in groups])] if len(pi) else pi
        pairs.append((pi, ti))
    for pi, ti in pairs:
        keep = np.linalg.norm(pts[pi] - cent[ti], axis=1) - rad[ti] <= upper[pi] + 1e-12
        pi, ti = pi[keep], ti[keep]
        for s0 in range(0, len(pi), 200_000):  # bounded memory
            sl = slice(s0, s0 + 200_000)
            d = _pair_distance(pts[pi[sl]], t[ti[sl], 0], t[ti[sl], 1], t[ti[sl], 2])
            np.minimum.at(best, pi[sl], d)
    return best


def mesh_distance(verts_pred, faces_pred, verts_gt, faces_gt, samples: int = 5000, seed: int = 0) -> MeshDistance:
    """Sampled surface distances between two meshes given in the same frame (metres)."""
    import trimesh

    a = trimesh.Trimesh(np.asarray(verts_pred, np.float64), np.asarray(faces_pred, np.int64), process=False)
    b = trimesh.Trimesh(np.asarray(verts_gt, np.float64), np.asarray(faces_gt, np.int64), process=False)
    pa, _ = trimesh.sample.sample_surface(a, samples, seed=seed)
    pb, _ = trimesh.sample.sample_surface(b, samples, seed=seed + 1)
    da = point_triangle_distance(pa, b.triangles)
    db = point_triangle_distance(pb, a.triangles)
    return MeshDistance(symmetric_mean=float((da.mean() + db.mean()) / 2.0), pred_to_gt_mean=float(da.mean()),
                        gt_to_pred_mean=float(db.mean()), hausdorff=float(max(da.max(), db.max())),
                        samples=samples)
