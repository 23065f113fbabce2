"""Atlas UV -> point on the template surface (face and barycentric coordinates).

The UV triangles are rasterised once into a face-id image at atlas resolution. A query (part, uv)
reads the face under it, or the nearest face of the same part when it falls just outside the chart
(network UVs near chart borders), then computes barycentrics in that UV triangle. The 3D point on a
deformed mesh is the same barycentric mix of that face's vertices, which is linear in the shape
coefficients.
"""

from __future__ import annotations

import cv2
import numpy as np

from core.geometry import surface_points
from core.types import NUM_PARTS, VehicleMesh


class SurfaceLookup:
    """Precomputed UV-to-surface lookup for one template topology."""

    def __init__(self, mesh: VehicleMesh, resolution: int = 512):
        self.mesh = mesh
        self.res = resolution
        tri_uv = mesh.uv[mesh.uv_faces].astype(np.float64)  # (F, 3, 2)
        self._tri_uv = tri_uv
        face_id = np.full((resolution, resolution), -1, np.int32)
        pts = np.round(tri_uv * resolution * 16 - 0.5 * 16).astype(np.int32)  # 4 fractional bits
        for f in range(len(pts)):
            cv2.fillConvexPoly(face_id, pts[f], int(f), lineType=cv2.LINE_8, shift=4)
        # Nearest covered texel per part, for queries that land outside their chart.
        self._nearest = np.zeros((NUM_PARTS, resolution, resolution), np.int32)
        fpart = mesh.face_part
        flat = face_id.ravel()
        for p in range(NUM_PARTS):
            inside = (face_id >= 0) & (fpart[np.maximum(face_id, 0)] == p)
            src = np.where(inside, 0, 255).astype(np.uint8)
            _, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_PIXEL)
            # labels number the zero pixels in raster order: map label -> that pixel's face.
            zero_idx = np.flatnonzero(src.ravel() == 0)
            self._nearest[p] = flat[zero_idx[np.maximum(labels - 1, 0)]]
        self.face_id = face_id

    def lookup(self, part_index: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) part indices 0..17 and (N, 2) atlas UV -> (N,) face ids and (N, 3) barycentrics."""
        part_index = np.asarray(part_index, np.int64)
        uv = np.asarray(uv, np.float64)
        col = np.clip((uv[:, 0] * self.res).astype(np.int64), 0, self.res - 1)
        row = np.clip((uv[:, 1] * self.res).astype(np.int64), 0, self.res - 1)
        faces = self._nearest[part_index, row, col]
        tri = self._tri_uv[faces]  # (N, 3, 2)
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        v0, v1, v2 = b - a, c - a, uv - a
        d00 = (v0 * v0).sum(1)
        d01 = (v0 * v1).sum(1)
        d11 = (v1 * v1).sum(1)
        d20 = (v2 * v0).sum(1)
        d21 = (v2 * v1).sum(1)
        den = d00 * d11 - d01 * d01
        den = np.where(np.abs(den) < 1e-18, 1e-18, den)
        w1 = (d11 * d20 - d01 * d21) / den
        w2 = (d00 * d21 - d01 * d20) / den
        bary = np.stack([1 - w1 - w2, w1, w2], axis=1)
        # Points outside their triangle (nearest-face fallback) are pulled onto it.
        bary = np.clip(bary, 0.0, None)
        bary /= np.maximum(bary.sum(1, keepdims=True), 1e-12)
        return faces.astype(np.int64), bary

    def points(self, vertices: np.ndarray, faces: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """(N, 3) surface points of (V, 3) vertices at (face, barycentric)."""
        return surface_points(vertices, self.mesh.faces, faces, bary)
