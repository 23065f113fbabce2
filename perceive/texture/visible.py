"""Visible texels: sample the image into the UV atlas through each fitted mesh (paper §7.2, the data
term D of eq. 7), occlusion-aware.

For every chart texel the 3D point on the fitted mesh is the same (face, barycentric) mix as on the
template (:mod:`perceive.texture.layout`), posed with the fit's ``T_cam_from_vehicle`` and projected.
A texel counts as seen when

* its face is front-facing (outward normal towards the camera),
* the frame depth buffer of **all** fitted vehicles (exact triangle-id rasterisation,
  :mod:`perceive.render.raster`) holds this vehicle at that pixel within a depth tolerance (another
  vehicle in front, or the vehicle's own far side, fails),
* the observed instance map, where one is given, does not give the pixel to another vehicle, and
* the pixel is not on the silhouette border (bilinear lookups there mix in the background).

Its colour is the bilinear image sample, its confidence ``cos(view angle) * min(1, pixels per metre
/ texels per metre)`` (head-on and at least one pixel per texel gives 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.geometry import transform_points
from core.log import get_logger
from core.types import CameraIntrinsics, VehicleFit
from perceive.texture.layout import TexelLayout, face_normals

log = get_logger(__name__)


@dataclass(frozen=True)
class VisibleTexels:
    """What one image shows of one vehicle, per chart texel (texel numbers of the layout)."""

    rgb: np.ndarray
    """(N, 3) float32 sampled sRGB colour, 0..255 (0 where not seen)."""
    confidence: np.ndarray
    """(N,) float32 in [0, 1], 0 where not seen."""

    @property
    def seen(self) -> np.ndarray:
        return self.confidence > 0


@dataclass(frozen=True)
class FrameBuffers:
    """Rendered fitted vehicles of one frame."""

    instance: np.ndarray
    """(H, W) int32: 0 none, k + 1 for fit k."""
    depth: np.ndarray
    """(H, W) float32 camera z of the nearest fitted surface, metres (inf where none)."""


def render_fits(cam: CameraIntrinsics, fits: list[VehicleFit]) -> FrameBuffers:
    """Depth and instance buffers of all fitted meshes (OSMesa id rasteriser; a splatting z-buffer
    where OpenGL is unavailable)."""
    try:
        from perceive.render.scene import RenderVehicle, SceneGeometry

        geo = SceneGeometry(cam, [RenderVehicle(f.mesh, f.T_cam_from_vehicle) for f in fits])
        ids = geo.rasterize()
        hits = geo.hits(ids)
        lab = geo.labels(hits)
        inst = lab.instance.astype(np.int32)
        depth = np.where(inst > 0, lab.depth, np.inf).astype(np.float32)
        return FrameBuffers(inst, depth)
    except (RuntimeError, ImportError) as e:  # no OSMesa: fall back to splatting
        log.warning("OpenGL rasteriser unavailable (%s); using a splatting z-buffer", e)
        return _splat_buffers(cam, fits)


def _splat_buffers(cam: CameraIntrinsics, fits: list[VehicleFit]) -> FrameBuffers:
    H, W = cam.height, cam.width
    depth = np.full(H * W, np.inf, np.float64)
    owner = np.zeros(H * W, np.int32)
    for k, f in enumerate(fits):
        v = np.asarray(f.mesh.vertices, np.float64)
        tri = v[np.asarray(f.mesh.faces, np.int64)]
        # Dense surface samples: 6x6 barycentric grid per face.
        g = np.linspace(0, 1, 6)
        a, b = np.meshgrid(g, g)
        keep = a + b <= 1
        w = np.stack([1 - a[keep] - b[keep], a[keep], b[keep]], 1)
        pts = np.einsum("sk,fkd->fsd", w, tri).reshape(-1, 3)
        pc = transform_points(f.T_cam_from_vehicle, pts)
        z = pc[:, 2]
        ok = z > 0.05
        u = np.round(cam.fx * pc[ok, 0] / z[ok] + cam.cx).astype(np.int64)
        r = np.round(cam.fy * pc[ok, 1] / z[ok] + cam.cy).astype(np.int64)
        zz = z[ok]
        inb = (u >= 0) & (u < W) & (r >= 0) & (r < H)
        pix = r[inb] * W + u[inb]
        zz = zz[inb]
        before = depth.copy()
        np.minimum.at(depth, pix, zz)
        won = depth < before
        owner[won] = k + 1
    d = cv2.erode(np.where(np.isfinite(depth), depth, 1e9).reshape(H, W).astype(np.float32), np.ones((3, 3)))
    return FrameBuffers(owner.reshape(H, W), np.where(d >= 1e9, np.inf, d).astype(np.float32))


def view_window(cam: CameraIntrinsics, fit: VehicleFit, pad_px: int = 4) -> tuple[int, int, int, int] | None:
    """(row0, row1, col0, col1) half-open pixel window of ``cam``'s image that holds every pixel the
    fitted mesh can cover (its projected vertices' box, ``pad_px`` more on each side); the whole
    image when a vertex is behind the camera, None when the mesh projects outside the image."""
    vc = transform_points(np.asarray(fit.T_cam_from_vehicle, np.float64), np.asarray(fit.mesh.vertices, np.float64))
    H, W = cam.height, cam.width
    if (vc[:, 2] <= 0.05).any():
        return 0, H, 0, W
    u = cam.fx * vc[:, 0] / vc[:, 2] + cam.cx
    v = cam.fy * vc[:, 1] / vc[:, 2] + cam.cy
    c0, c1 = max(int(np.floor(u.min())) - pad_px, 0), min(int(np.ceil(u.max())) + pad_px + 1, W)
    r0, r1 = max(int(np.floor(v.min())) - pad_px, 0), min(int(np.ceil(v.max())) + pad_px + 1, H)
    return (r0, r1, c0, c1) if r0 < r1 and c0 < c1 else None


def bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, 3) float32 bilinear samples of an (H, W, 3) image at pixel coordinates (OpenCV centres)."""
    n = len(u)
    if n == 0:
        return np.zeros((0, 3), np.float32)
    cols = 1024
    rows = -(-n // cols)
    mx = np.zeros(rows * cols, np.float32)
    my = np.zeros(rows * cols, np.float32)
    mx[:n] = u
    my[:n] = v
    out = cv2.remap(np.ascontiguousarray(image).astype(np.float32), mx.reshape(rows, cols), my.reshape(rows, cols),
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, 3)[:n]


def visible_texels(image_rgb: np.ndarray, cam: CameraIntrinsics, fit: VehicleFit, k: int, buffers: FrameBuffers,
                   layout: TexelLayout, texels_per_metre: float, instance_map: np.ndarray | None = None,
                   depth_tol_m: float = 0.05, border_px: int = 1) -> VisibleTexels:
    """Texels of fit ``k`` that the image shows (see the module docstring)."""
    n = len(layout.rows)
    rgb = np.zeros((n, 3), np.float32)
    conf = np.zeros(n, np.float32)
    H, W = cam.height, cam.width
    faces = np.asarray(fit.mesh.faces, np.int64)
    vc = transform_points(np.asarray(fit.T_cam_from_vehicle, np.float64), np.asarray(fit.mesh.vertices, np.float64))
    fn = face_normals(vc, faces)
    # Faces culled before any texel is posed: n . p is linear over a face, so a face none of whose
    # corners faces the camera (or lies in front of it) has no texel that does.
    corners = vc[faces]  # (F, 3, 3)
    facing = (-np.einsum("fd,fkd->fk", fn, corners)).max(1) > 0
    keep = facing & (corners[:, :, 2].max(1) > 0.05)
    idx = np.flatnonzero(keep[layout.face])
    pts = np.einsum("nk,nkd->nd", layout.bary[idx], vc[faces[layout.face[idx]]])
    nrm = fn[layout.face[idx]]
    z = pts[:, 2]
    dist = np.sqrt(np.einsum("ij,ij->i", pts, pts))
    cos_i = -np.einsum("ij,ij->i", nrm, pts) / np.maximum(dist, 1e-9)
    cand = (z > 0.05) & (cos_i > 0.05)
    idx, pts, z, cos_i = idx[cand], pts[cand], z[cand], cos_i[cand]
    cosv = np.zeros(n)
    cosv[idx] = cos_i
    u = cam.fx * pts[:, 0] / z + cam.cx
    v = cam.fy * pts[:, 1] / z + cam.cy
    zt = z
    c = np.round(u).astype(np.int64)
    r = np.round(v).astype(np.int64)
    inb = (c >= border_px) & (c < W - border_px) & (r >= border_px) & (r < H - border_px)
    idx, u, v, c, r, zt = idx[inb], u[inb], v[inb], c[inb], r[inb], zt[inb]
    if len(idx) == 0:
        return VisibleTexels(rgb=rgb, confidence=conf)
    # The silhouette test on the window the texels land in only (a vehicle is a small part of a frame).
    r0, r1 = max(int(r.min()) - border_px - 1, 0), min(int(r.max()) + border_px + 2, H)
    c0, c1 = max(int(c.min()) - border_px - 1, 0), min(int(c.max()) + border_px + 2, W)
    own = buffers.instance[r0:r1, c0:c1] == k + 1
    if border_px > 0:
        own = cv2.erode(own.astype(np.uint8), np.ones((2 * border_px + 1,) * 2, np.uint8)).astype(bool)
    ok = own[r - r0, c - c0]
    # Depth test: the pixel-centre depth differs from the texel's by the surface slope over at most
    # half a pixel, so the tolerance grows at grazing angles and with distance.
    tol = depth_tol_m + 1.0 * (zt / cam.fx) / np.maximum(cosv[idx], 0.1)
    ok &= np.abs(buffers.depth[r, c] - zt) <= tol
    if instance_map is not None:
        im = np.asarray(instance_map)
        lab = im[r, c]
        ok &= (lab == 0) | (lab == k + 1)
    idx, u, v, zt = idx[ok], u[ok], v[ok], zt[ok]
    rgb[idx] = bilinear(image_rgb, u, v)
    res = np.minimum(1.0, (cam.fx / np.maximum(zt, 1e-6)) / float(texels_per_metre))
    conf[idx] = np.clip(cosv[idx] * res, 1e-4, 1.0).astype(np.float32)
    return VisibleTexels(rgb=rgb, confidence=conf)
