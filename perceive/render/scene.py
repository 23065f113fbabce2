"""Exact scene geometry for rendering: one triangle-id pass, then per-pixel ray hits in numpy.

The one rendering layer of the project (the synthetic data, the texture code and the scene previews
use it): every triangle of the scene (posed vehicle meshes first, then optional background geometry)
is drawn once into an integer triangle-id buffer (:mod:`perceive.render.raster`, OSMesa, no
anti-aliasing); for each covered pixel the pixel-centre ray is intersected with its triangle, which
gives the depth (camera z, metres), the barycentric weights and from them UV, part, instance and the
interpolated normal. Labels are therefore exact (no blending at edges) and agree with a re-projection
of the posed meshes. Colour shading of synthetic images is :mod:`synth.render`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.geometry import transform_points
from core.types import CameraIntrinsics, VehicleMesh
from perceive.render.raster import get_rasterizer


@dataclass
class RenderVehicle:
    mesh: VehicleMesh
    """Mesh in the vehicle frame."""
    T_cam_from_vehicle: np.ndarray
    appearance: object | None = None
    """Carried for a colour shader above this layer (``synth.appearance.VehicleAppearance``); the geometry
    passes here never read it, so the rendering layer does not depend on the synthetic data."""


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
    depth: np.ndarray    # (N,) float64 camera z
    rx: np.ndarray       # (N,) float64 x of the pixel-centre ray at z = 1
    ry: np.ndarray       # (N,) float64 y of the pixel-centre ray at z = 1
    veh: np.ndarray      # (Nv,) positions into pix of vehicle pixels
    vi: np.ndarray       # (Nv,) vehicle index (scene order) of vehicle pixels
    bary: np.ndarray     # (Nv, 3) float64 barycentric weights of vehicle pixels


_RAY_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _ray_axes(cam: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Ray x per image column and ray y per image row (z = 1), float64, cached per camera."""
    key = (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
    g = _RAY_CACHE.get(key)
    if g is None:
        g = ((np.arange(cam.width) - cam.cx) / cam.fx, (np.arange(cam.height) - cam.cy) / cam.fy)
        if len(_RAY_CACHE) > 8:
            _RAY_CACHE.clear()
        _RAY_CACHE[key] = g
    return g


def pixel_rays(cam: CameraIntrinsics, pix: np.ndarray) -> np.ndarray:
    """(N, 3) float64 rays (z = 1) through the centres of flat pixel indices ``pix``."""
    xs, ys = _ray_axes(cam)
    r, c = np.divmod(pix, cam.width)
    out = np.empty((len(pix), 3))
    out[:, 0] = xs[c]
    out[:, 1] = ys[r]
    out[:, 2] = 1.0
    return out


def xf(a: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``a @ M.T`` for (N, 3) points and a (3, 3) matrix (cv2.transform: far faster than matmul here)."""
    a = np.ascontiguousarray(a)
    return cv2.transform(a.reshape(-1, 1, 3), np.asarray(M, a.dtype)).reshape(-1, 3)


def barycentric(P: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """(N, 3) barycentric weights of points P in triangles ABC (all (N, 3)), clipped to the triangle."""
    q1, c1, q2, c2 = _dual_frames(A, B, C)
    return _clip_bary(np.einsum("ij,ij->i", P, q1) - c1, np.einsum("ij,ij->i", P, q2) - c2)


def _dual_frames(A: np.ndarray, B: np.ndarray, C: np.ndarray):
    """Per triangle ABC the vectors q1, q2 and offsets c1, c2 with barycentric b1 = q1.P - c1 and
    b2 = q2.P - c2 for any point P in the triangle's plane (the dual basis of the two edges)."""
    e1, e2 = B - A, C - A
    d00 = np.einsum("ij,ij->i", e1, e1)
    d01 = np.einsum("ij,ij->i", e1, e2)
    d11 = np.einsum("ij,ij->i", e2, e2)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) < 1e-30, 1e-30, den)[:, None]
    q1 = (d11[:, None] * e1 - d01[:, None] * e2) / den
    q2 = (d00[:, None] * e2 - d01[:, None] * e1) / den
    return q1, np.einsum("ij,ij->i", q1, A), q2, np.einsum("ij,ij->i", q2, A)


def _clip_bary(b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    w = np.empty((len(b1), 3))
    w[:, 0] = 1.0 - b1 - b2
    w[:, 1] = b1
    w[:, 2] = b2
    np.clip(w, 0.0, 1.0, out=w)
    w /= w.sum(1, keepdims=True)
    return w


_TOPO_CACHE: dict[int, tuple] = {}


def _topology(mesh: VehicleMesh) -> tuple[np.ndarray, np.ndarray, object]:
    """Per-face label tables of a mesh's topology, shared by all meshes built on the same template
    arrays: (F,) part id + 1 (uint8), (F, 6) corner UVs (float64), and the sparse vertex-from-face
    incidence used for vertex normals."""
    key = id(mesh.faces), id(mesh.face_part), id(mesh.uv), id(mesh.uv_faces)
    hit = _TOPO_CACHE.get(key[0])
    if hit is not None and hit[0] == key:
        return hit[2:]
    from scipy.sparse import csr_matrix

    f = np.asarray(mesh.faces, np.int64)
    part = (np.asarray(mesh.face_part) + 1).astype(np.uint8)
    uvc = np.asarray(mesh.uv, np.float64)[np.asarray(mesh.uv_faces)].reshape(len(f), 6)
    nv = int(f.max()) + 1 if len(f) else 0
    inc = csr_matrix((np.ones(f.size), (f.reshape(-1), np.repeat(np.arange(len(f)), 3))), shape=(nv, len(f)))
    if len(_TOPO_CACHE) > 16:
        _TOPO_CACHE.clear()
    # The arrays themselves are kept so their ids cannot be reused by other objects.
    _TOPO_CACHE[key[0]] = (key, (mesh.faces, mesh.face_part, mesh.uv, mesh.uv_faces), part, uvc, inc)
    return part, uvc, inc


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
        self.n_vehicle_vertices = self.v_off[-1]
        self.vehicle_frame_vertices = (np.concatenate([np.asarray(v.mesh.vertices, np.float32) for v in vehicles])
                                       if vehicles else np.zeros((0, 3), np.float32))
        """(V_vehicles, 3) float32 every vehicle's mesh vertices in its own frame (x fwd, y left, z up)."""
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
        tri = flat[pix].astype(np.intp) - 1
        xs, ys = _ray_axes(self.cam)
        r, c = np.divmod(pix, self.cam.width)
        rx, ry = xs[c], ys[r]
        # Plane (n.X = k) and barycentric dual frame only of the faces that won a pixel (usually a
        # small part of the vehicle meshes), then one gather per pixel: depth = k / (n . ray).
        used = np.zeros(len(self.faces), bool)
        used[tri] = True
        uf = np.flatnonzero(used)
        remap = np.empty(len(self.faces), np.intp)
        remap[uf] = np.arange(len(uf))
        loc = remap[tri]
        fv = self.vertices[self.faces[uf]]
        A = fv[:, 0]
        # Per-face tables stored one row per coefficient (gathers along a row give contiguous
        # per-pixel arrays; gathering (N, 4) rows and reading strided columns is twice as slow).
        plane = np.empty((4, len(uf)))
        n = np.cross(fv[:, 1] - A, fv[:, 2] - A)
        plane[:3] = n.T
        plane[3] = np.einsum("ij,ij->i", n, A)
        g = plane.take(loc, axis=1)
        den = g[0] * rx + g[1] * ry + g[2]
        den[np.abs(den) < 1e-30] = 1e-30
        depth = g[3] / den
        veh = np.flatnonzero(tri < self.n_vehicle_faces)
        nvu = int(np.searchsorted(uf, self.n_vehicle_faces))  # used vehicle faces come first in uf
        q1, c1, q2, c2 = _dual_frames(A[:nvu], fv[:nvu, 1], fv[:nvu, 2])
        dual = np.empty((8, nvu))
        dual[0:3], dual[3], dual[4:7], dual[7] = q1.T, c1, q2.T, c2
        tv = tri[veh]
        d = dual.take(loc[veh], axis=1)
        z, x, y = depth[veh], rx[veh], ry[veh]
        b1 = z * (d[0] * x + d[1] * y + d[2]) - d[3]
        b2 = z * (d[4] * x + d[5] * y + d[6]) - d[7]
        return _Hits(pix=pix, tri=tri, depth=depth, rx=rx, ry=ry, veh=veh, vi=self.face_vehicle[tv],
                     bary=_clip_bary(b1, b2))

    def labels(self, hits: _Hits) -> LabelMaps:
        H, W = self.cam.height, self.cam.width
        instance = np.zeros(H * W, np.uint16)
        part = np.zeros(H * W, np.uint8)
        uv = np.full((H * W, 2), np.nan, np.float32)
        depth = np.zeros(H * W, np.float32)
        depth[hits.pix] = hits.depth
        if len(hits.veh):
            tri = hits.tri[hits.veh]
            pv = hits.pix[hits.veh]
            instance[pv] = hits.vi + 1
            # Per-face tables of all vehicles (in practice every mesh shares the template topology,
            # so this concatenates one cached table; other topologies work the same).
            tabs = [_topology(v.mesh) for v in self.vehicles]
            part_tab = np.concatenate([t[0] for t in tabs])
            uv_tab = np.concatenate([t[1] for t in tabs])
            part[pv] = part_tab[tri]
            u = uv_tab[tri]
            w = hits.bary
            uv[pv, 0] = w[:, 0] * u[:, 0] + w[:, 1] * u[:, 2] + w[:, 2] * u[:, 4]
            uv[pv, 1] = w[:, 0] * u[:, 1] + w[:, 1] * u[:, 3] + w[:, 2] * u[:, 5]
        return LabelMaps(instance=instance.reshape(H, W), part=part.reshape(H, W), uv=uv.reshape(H, W, 2),
                         depth=depth.reshape(H, W))

    def background_face_normals(self) -> np.ndarray:
        """(F_background, 3) float64 (unnormalised) face normals of the background in the camera frame."""
        fv = self.vertices[self.faces[self.n_vehicle_faces:]]
        return np.cross(fv[:, 1] - fv[:, 0], fv[:, 2] - fv[:, 0])

    def world_vertex_normals(self, R_world_from_cam: np.ndarray) -> np.ndarray:
        """(V_vehicles, 3) float32 unit vertex normals of all vehicle meshes in the world frame."""
        out = np.empty((self.n_vehicle_vertices, 3), np.float32)
        for k, v in enumerate(self.vehicles):
            vn = vertex_normals(v.mesh.vertices, v.mesh.faces, _topology(v.mesh)[2])
            out[self.v_off[k]:self.v_off[k + 1]] = xf(vn.astype(np.float32),
                                                      R_world_from_cam @ v.T_cam_from_vehicle[:3, :3])
        return out


def vertex_normals(vertices: np.ndarray, faces: np.ndarray, incidence=None) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals (``incidence``: the sparse (V, F) vertex-face matrix)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    if incidence is None:
        n = np.zeros_like(v)
        for k in range(3):
            for j in range(3):
                n[:, j] += np.bincount(f[:, k], weights=fn[:, j], minlength=len(v))
    else:
        n = np.zeros_like(v)
        m = incidence @ fn
        n[:len(m)] = m
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
