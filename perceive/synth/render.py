"""Rendering of one synthetic street image: exact label maps and a shaded RGB image.

Pipeline (one OpenGL pass, the rest in numpy):

1. every triangle of the scene (posed vehicle meshes first, then the background geometry) is drawn
   once into an integer triangle-id buffer (:mod:`perceive.synth.raster`, OSMesa, no anti-aliasing);
2. for each covered pixel the pixel-centre ray is intersected with its triangle: this gives the
   depth (camera z, metres), the barycentric weights and from them UV, part, instance and the
   interpolated normal; labels are therefore exact (no blending at edges) and agree with a
   re-projection of the posed meshes;
3. the colour image is shaded from the same hits (deferred shading: albedo from the per-vehicle
   appearance and the template atlas, sun + sky light, vehicle shadows on the ground, reflections
   of the sky in paint and glass), then exposure, blur and sensor noise are applied. Only the RGB
   image is blurred and noisy; labels never are.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perceive.geometry import transform_points
from perceive.synth import appearance as appm
from perceive.synth.raster import get_rasterizer
from perceive.types import CameraIntrinsics, VehicleMesh


@dataclass
class RenderVehicle:
    mesh: VehicleMesh
    """Mesh in the vehicle frame."""
    T_cam_from_vehicle: np.ndarray
    appearance: appm.VehicleAppearance | None = None


@dataclass
class LabelMaps:
    """Per-pixel labels of one image (H, W = image size)."""

    instance: np.ndarray
    """(H, W) uint16: 0 background, i + 1 for the i-th vehicle of the scene."""
    part: np.ndarray
    """(H, W) uint8: 0 background, 1..18 = PART_NAMES index + 1."""
    uv: np.ndarray
    """(H, W, 2) float32 atlas UV (origin top-left, v down) of the visible vehicle surface; NaN elsewhere."""
    depth: np.ndarray
    """(H, W) float32 camera z of the visible surface (vehicles and background), metres; 0 = sky."""


@dataclass
class _Hits:
    pix: np.ndarray      # (N,) flat pixel index of covered pixels
    tri: np.ndarray      # (N,) global triangle index
    depth: np.ndarray    # (N,) float64
    rays: np.ndarray     # (N, 3) float64 ray with z = 1
    veh: np.ndarray      # (Nv,) positions into pix of vehicle pixels
    bary: np.ndarray     # (Nv, 3) float64 barycentric weights of vehicle pixels


def pixel_rays(cam: CameraIntrinsics, pix: np.ndarray) -> np.ndarray:
    """(N, 3) float64 rays (z = 1) through the centres of flat pixel indices ``pix``."""
    r, c = np.divmod(pix, cam.width)
    d = np.empty((len(pix), 3))
    d[:, 0] = (c - cam.cx) / cam.fx
    d[:, 1] = (r - cam.cy) / cam.fy
    d[:, 2] = 1.0
    return d


def barycentric(P: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """(N, 3) barycentric weights of points P in triangles ABC (all (N, 3)), clipped to the triangle."""
    e1, e2, p = B - A, C - A, P - A
    d00 = np.einsum("ij,ij->i", e1, e1)
    d01 = np.einsum("ij,ij->i", e1, e2)
    d11 = np.einsum("ij,ij->i", e2, e2)
    d20 = np.einsum("ij,ij->i", p, e1)
    d21 = np.einsum("ij,ij->i", p, e2)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) < 1e-30, 1e-30, den)
    b1 = (d11 * d20 - d01 * d21) / den
    b2 = (d00 * d21 - d01 * d20) / den
    w = np.stack([1.0 - b1 - b2, b1, b2], axis=1)
    w = np.clip(w, 0.0, 1.0)
    return w / w.sum(1, keepdims=True)


class SceneGeometry:
    """All triangles of one image in the camera frame: vehicles (in scene order) then background."""

    def __init__(self, cam: CameraIntrinsics, vehicles: list[RenderVehicle],
                 bg_vertices_cam: np.ndarray | None = None, bg_faces: np.ndarray | None = None):
        self.cam = cam
        self.vehicles = vehicles
        verts, faces = [], []
        self.v_off, self.f_off = [0], [0]
        self.cam_vertices = []
        for v in vehicles:
            vc = transform_points(v.T_cam_from_vehicle, v.mesh.vertices)
            self.cam_vertices.append(vc)
            verts.append(vc)
            faces.append(v.mesh.faces.astype(np.int64) + self.v_off[-1])
            self.v_off.append(self.v_off[-1] + len(vc))
            self.f_off.append(self.f_off[-1] + len(v.mesh.faces))
        self.n_vehicle_faces = self.f_off[-1]
        if bg_vertices_cam is not None and len(bg_faces):
            verts.append(np.asarray(bg_vertices_cam, np.float64))
            faces.append(np.asarray(bg_faces, np.int64) + self.v_off[-1])
        self.vertices = np.concatenate(verts) if verts else np.zeros((0, 3))
        self.faces = np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)
        self.face_vehicle = np.repeat(np.arange(len(vehicles), dtype=np.int32),
                                      np.diff(self.f_off)) if vehicles else np.zeros(0, np.int32)

    def rasterize(self) -> np.ndarray:
        r = get_rasterizer(self.cam.width, self.cam.height)
        return r.rasterize(self.vertices, self.faces, self.cam.fx, self.cam.fy, self.cam.cx, self.cam.cy)

    def hits(self, ids: np.ndarray) -> _Hits:
        flat = ids.reshape(-1)
        pix = np.flatnonzero(flat)
        tri = flat[pix].astype(np.int64) - 1
        rays = pixel_rays(self.cam, pix)
        A = self.vertices[self.faces[tri, 0]]
        B = self.vertices[self.faces[tri, 1]]
        C = self.vertices[self.faces[tri, 2]]
        n = np.cross(B - A, C - A)
        den = np.einsum("ij,ij->i", n, rays)
        den = np.where(np.abs(den) < 1e-30, 1e-30, den)
        depth = np.einsum("ij,ij->i", n, A) / den
        veh = np.flatnonzero(tri < self.n_vehicle_faces)
        P = rays[veh] * depth[veh, None]
        bary = barycentric(P, A[veh], B[veh], C[veh])
        # Grazing hits can put the plane intersection far off; the barycentric point is exact enough.
        return _Hits(pix=pix, tri=tri, depth=depth, rays=rays, veh=veh, bary=bary)

    def labels(self, hits: _Hits) -> LabelMaps:
        H, W = self.cam.height, self.cam.width
        instance = np.zeros(H * W, np.uint16)
        part = np.zeros(H * W, np.uint8)
        uv = np.full((H * W, 2), np.nan, np.float32)
        depth = np.zeros(H * W, np.float32)
        depth[hits.pix] = hits.depth
        if len(hits.veh):
            tri = hits.tri[hits.veh]
            vi = self.face_vehicle[tri]
            local = tri - np.asarray(self.f_off, np.int64)[vi]
            pv = hits.pix[hits.veh]
            instance[pv] = vi + 1
            # All vehicles share the template topology in practice, but do not rely on it.
            for k in np.unique(vi):
                sel = vi == k
                m = self.vehicles[k].mesh
                lf = local[sel]
                part[pv[sel]] = m.face_part[lf].astype(np.uint8) + 1
                uvc = m.uv[m.uv_faces[lf]].astype(np.float64)  # (n, 3, 2)
                uv[pv[sel]] = np.einsum("nk,nkj->nj", hits.bary[sel], uvc).astype(np.float32)
        return LabelMaps(instance=instance.reshape(H, W), part=part.reshape(H, W), uv=uv.reshape(H, W, 2),
                         depth=depth.reshape(H, W))


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        for j in range(3):
            n[:, j] += np.bincount(f[:, k], weights=fn[:, j], minlength=len(v))
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
