"""Mesh silhouettes from N azimuths and their mean IoU: the shape similarity of ApolloCar3D.

ApolloCar3D (``car_instance/README.md`` of the ApolloScape dataset-api) scores shape by rendering
both car models from a set of views around the car and averaging the silhouette IoU. Its
``sim_mat.txt`` was precomputed between the dataset's 79 car models; for a *predicted mesh* there is
no such table, so this module renders one (docs/design.md#shape-similarity: N azimuths evenly
spread around the car, camera 3 m away looking at it, N = 10 at 128 px for quick runs, 100 at high
resolution).

What is and is not followed from the reference
----------------------------------------------
- Views: the camera circles the car at zero elevation (the reference rotates the car about its
  vertical axis in front of a fixed camera, which is the same thing); azimuths are ``2 pi k / N``
  (the reference uses ``linspace(-pi, pi, 100)``, which renders the view at +-pi twice).
- Field of view: the reference's intrinsics (f = 395 px for a 1280 px image, ~117 degrees) scaled to
  the image size, so a 5 m car 3 m away stays mostly inside the image.
- Each mesh is centred on its own bounding-box centre, so the score is about shape only (position
  is scored separately by the translation criterion). **Deviation**: the later reference script
  also divides each mesh by its largest coordinate (scale-free); here metric size counts, as
  docs/design.md#shape-similarity has it (a box and the same box stretched 2x in one direction: 0.5, not 1).
- Rasteriser: exact and small (no anti-aliasing, no GPU, numpy only): triangles are clipped
  against a near plane, projected with a pinhole and point-sampled at pixel centres (integer
  coordinates, as everywhere in the project) with half-open edge rules. OpenCV's fill functions
  were not used: they round vertices to whole pixels and include both edges (every silhouette
  grows by about a pixel), and ``cv2.fillPoly`` with many polygons is even-odd (holes where
  triangles overlap).
"""

from __future__ import annotations

import numpy as np

DEFAULT_DISTANCE_M = 3.0
"""Camera distance from the mesh centre (docs/design.md#shape-similarity)."""
REFERENCE_FOCAL_RATIO = 395.0 / 1280.0
"""Focal length / image size of the reference renderer (ApolloScape ``utils/eval_utils.py``)."""
_NEAR = 1e-3


def _basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane orthogonal to ``up`` (the horizontal plane)."""
    up = up / np.linalg.norm(up)
    helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(up, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    return e1, e2


def _clip_near(poly: np.ndarray) -> np.ndarray:
    """Clip a camera-frame polygon (K, 3) against z >= _NEAR (Sutherland-Hodgman, one plane)."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        a_in, b_in = a[2] >= _NEAR, b[2] >= _NEAR
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (_NEAR - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


def rasterize_triangles(tris: np.ndarray, height: int, width: int) -> np.ndarray:
    """(height, width) bool union of 2D triangles ``tris`` (F, 3, 2) in pixel coordinates (u, v).

    Exact point sampling: pixel (row r, col c) is set when its centre (u, v) = (c, r) lies in a
    triangle, with half-open rules (``v_min <= r < v_max`` per triangle, ``u_left <= c < u_right``
    per row) so edges shared by neighbouring triangles neither leave gaps nor grow the silhouette.
    Vectorised as (triangle, row) spans written into a per-row difference array.
    """
    tris = np.asarray(tris, dtype=np.float64).reshape(-1, 3, 2)
    tris = tris[np.isfinite(tris).all(axis=(1, 2))]
    mask = np.zeros((height, width), dtype=bool)
    if len(tris) == 0:
        return mask
    ys = tris[:, :, 1]
    r0 = np.clip(np.ceil(ys.min(axis=1)), 0, height).astype(np.int64)
    r1 = np.clip(np.ceil(ys.max(axis=1)), 0, height).astype(np.int64)  # exclusive
    n_rows = np.maximum(r1 - r0, 0)
    keep = n_rows > 0
    tris, r0, n_rows = tris[keep], r0[keep], n_rows[keep]
    if len(tris) == 0:
        return mask
    tri_idx = np.repeat(np.arange(len(tris)), n_rows)
    starts = np.repeat(np.cumsum(n_rows) - n_rows, n_rows)
    rows = r0[tri_idx] + (np.arange(len(tri_idx)) - starts)
    y = rows.astype(np.float64)
    t = tris[tri_idx]  # (P, 3, 2)
    a = t
    b = t[:, [1, 2, 0], :]
    ya, yb = a[..., 1], b[..., 1]
    lo, hi = np.minimum(ya, yb), np.maximum(ya, yb)
    crosses = (lo <= y[:, None]) & (y[:, None] < hi)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = a[..., 0] + (y[:, None] - ya) * (b[..., 0] - a[..., 0]) / (yb - ya)
    xl = np.where(crosses, x, np.inf).min(axis=1)
    xr = np.where(crosses, x, -np.inf).max(axis=1)
    c0 = np.clip(np.ceil(xl), 0, width).astype(np.int64)
    c1 = np.clip(np.ceil(xr), 0, width).astype(np.int64)  # exclusive
    ok = c1 > c0
    rows, c0, c1 = rows[ok], c0[ok], c1[ok]
    diff = np.zeros((height, width + 1), dtype=np.int32)
    np.add.at(diff, (rows, c0), 1)
    np.add.at(diff, (rows, c1), -1)
    return np.cumsum(diff[:, :width], axis=1) > 0


def render_silhouettes(vertices: np.ndarray, faces: np.ndarray, n_views: int = 10, image_size: int = 128,
                       distance: float = DEFAULT_DISTANCE_M, up=(0.0, 0.0, 1.0),
                       focal_ratio: float = REFERENCE_FOCAL_RATIO) -> np.ndarray:
    """(n_views, image_size, image_size) bool silhouettes of a mesh seen from ``n_views`` azimuths.

    ``vertices`` (V, 3) float metres, ``faces`` (F, 3) int 0-based; ``up`` is the mesh's vertical axis
    in its own frame ((0, 0, 1) for the project's vehicle frame, (0, -1, 0) for ApolloCar3D models,
    whose y points down). The mesh is centred on its bounding-box centre; view k has the camera at
    azimuth ``2 pi k / n_views`` on a horizontal circle of radius ``distance``, looking at the centre.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError("vertices must be (V, 3) and faces (F, 3)")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError("face index out of range (faces must be 0-based)")
    up_v = np.asarray(up, dtype=np.float64)
    up_v = up_v / np.linalg.norm(up_v)
    v = v - 0.5 * (v.min(axis=0) + v.max(axis=0))
    e1, e2 = _basis(up_v)
    fpx = focal_ratio * image_size
    c = image_size / 2.0
    out = np.zeros((n_views, image_size, image_size), dtype=bool)
    for k in range(n_views):
        az = 2.0 * np.pi * k / n_views
        zc = np.cos(az) * e1 + np.sin(az) * e2  # horizontal viewing direction, camera -> centre
        yc = -up_v  # OpenCV camera: y down
        xc = np.cross(yc, zc)
        R = np.stack([xc, yc, zc])  # rows: camera axes in mesh coordinates
        pc = (v + distance * zc) @ R.T  # camera sits at -distance * zc
        tri_c = pc[f]  # (F, 3, 3)
        z_ok = tri_c[..., 2] >= _NEAR
        polys = [tri_c[z_ok.all(axis=1)]]
        # Triangles crossing the near plane: clip, then fan-triangulate (rare; only very close views).
        for t in tri_c[~z_ok.all(axis=1) & z_ok.any(axis=1)]:
            p = _clip_near(t)
            polys.extend(np.stack([p[0], p[i], p[i + 1]])[None] for i in range(1, len(p) - 1))
        tri3 = np.concatenate(polys, axis=0)
        uv = np.stack([fpx * tri3[..., 0] / tri3[..., 2] + c, fpx * tri3[..., 1] / tri3[..., 2] + c], axis=-1)
        out[k] = rasterize_triangles(uv, image_size, image_size)
    return out


def mean_silhouette_iou(sil_a: np.ndarray, sil_b: np.ndarray) -> float:
    """Mean over views of IoU(sil_a[k], sil_b[k]); a view where both are empty counts as IoU 1."""
    a = np.asarray(sil_a, dtype=bool)
    b = np.asarray(sil_b, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"silhouette stacks differ in shape: {a.shape} vs {b.shape}")
    inter = np.logical_and(a, b).sum(axis=(1, 2)).astype(np.float64)
    union = np.logical_or(a, b).sum(axis=(1, 2)).astype(np.float64)
    iou = np.where(union > 0, inter / np.maximum(union, 1.0), 1.0)
    return float(iou.mean())


def silhouette_iou(vertices_a, faces_a, vertices_b, faces_b, n_views: int = 10, image_size: int = 128,
                   distance: float = DEFAULT_DISTANCE_M, up=(0.0, 0.0, 1.0)) -> float:
    """Shape similarity in [0, 1] of two meshes given in the same canonical frame (see module doc)."""
    kw = {"n_views": n_views, "image_size": image_size, "distance": distance, "up": up}
    return mean_silhouette_iou(render_silhouettes(vertices_a, faces_a, **kw),
                               render_silhouettes(vertices_b, faces_b, **kw))
