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


_RAY_CACHE: dict[tuple, np.ndarray] = {}


def ray_grid(cam: CameraIntrinsics) -> np.ndarray:
    """(H * W, 3) float64 rays (z = 1) through every pixel centre (cached per camera)."""
    key = (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
    g = _RAY_CACHE.get(key)
    if g is None:
        r, c = np.mgrid[0:cam.height, 0:cam.width]
        g = np.empty((cam.height * cam.width, 3))
        g[:, 0] = (c.reshape(-1) - cam.cx) / cam.fx
        g[:, 1] = (r.reshape(-1) - cam.cy) / cam.fy
        g[:, 2] = 1.0
        if len(_RAY_CACHE) > 8:
            _RAY_CACHE.clear()
        _RAY_CACHE[key] = g
    return g


def xf(a: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``a @ M.T`` for (N, 3) points and a (3, 3) matrix (cv2.transform: far faster than matmul here)."""
    a = np.ascontiguousarray(a)
    return cv2.transform(a.reshape(-1, 1, 3), np.asarray(M, a.dtype)).reshape(-1, 3)


def pixel_rays(cam: CameraIntrinsics, pix: np.ndarray) -> np.ndarray:
    """(N, 3) float64 rays (z = 1) through the centres of flat pixel indices ``pix``."""
    return ray_grid(cam)[pix]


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
        # Per-face plane (normal n, offset n.A) once, then a gather per pixel.
        fv = self.vertices[self.faces]
        n_f = np.cross(fv[:, 1] - fv[:, 0], fv[:, 2] - fv[:, 0])
        k_f = np.einsum("ij,ij->i", n_f, fv[:, 0])
        self.face_normals = n_f
        n = n_f[tri]
        den = np.einsum("ij,ij->i", n, rays)
        den = np.where(np.abs(den) < 1e-30, 1e-30, den)
        depth = k_f[tri] / den
        veh = np.flatnonzero(tri < self.n_vehicle_faces)
        tv = tri[veh]
        P = rays[veh] * depth[veh, None]
        bary = barycentric(P, fv[tv, 0], fv[tv, 1], fv[tv, 2])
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


def _mesh_vertex_normals(mesh: VehicleMesh) -> np.ndarray:
    """Vertex normals of a (frozen) mesh in its own frame, cached on the mesh object."""
    vn = getattr(mesh, "_synth_vn", None)
    if vn is None:
        vn = vertex_normals(mesh.vertices, mesh.faces)
        object.__setattr__(mesh, "_synth_vn", vn)
    return vn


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


# ----------------------------------------------------------------------------------------------
# Shading (colour image)
# ----------------------------------------------------------------------------------------------


class TemplateLook:
    """Per-model, per-process cache of the template atlas as linear colour, materials and detail."""

    def __init__(self, prior_atlas: np.ndarray, atlas_part: np.ndarray, face_material: np.ndarray | None = None,
                 material_names: tuple[str, ...] | None = None):
        self.prior_lin = appm.srgb_to_linear(prior_atlas)
        self.materials = appm.material_atlas(prior_atlas, atlas_part)
        self.face_material = None
        if face_material is not None and material_names is not None:
            lut = np.array([appm.MATERIAL_FROM_NAME.get(n, appm.TRIM) for n in material_names], np.uint8)
            self.face_material = lut[np.asarray(face_material)]
        self.detail = appm.paint_detail(prior_atlas, self.materials)
        self.h, self.w = self.materials.shape

    def sample(self, uv: np.ndarray):
        """Prior colour (bilinear), material and paint detail (nearest) at (N, 2) UVs."""
        n = len(uv)
        rows = max(1, -(-n // 1024))
        mx = np.zeros(rows * 1024, np.float32)
        my = np.zeros(rows * 1024, np.float32)
        mx[:n] = uv[:, 0] * self.w - 0.5
        my[:n] = uv[:, 1] * self.h - 0.5
        col = cv2.remap(self.prior_lin, mx.reshape(rows, 1024), my.reshape(rows, 1024), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE).reshape(-1, 3)[:n]
        j = np.clip((uv[:, 0] * self.w).astype(np.int64), 0, self.w - 1)
        i = np.clip((uv[:, 1] * self.h).astype(np.int64), 0, self.h - 1)
        return col, self.materials[i, j], self.detail[i, j]


def _shadow_maps(vehicles_world: list[tuple[np.ndarray, float]], sun: np.ndarray, x0: float, y0: float,
                 res: float, size: tuple[int, int]):
    """BEV maps (rows = y, cols = x) of sun shadow and contact occlusion from vehicle footprints.

    ``vehicles_world``: ((4, 2) footprint corners, height) per vehicle.
    """
    sh = np.zeros(size, np.uint8)
    ao = np.zeros(size, np.uint8)
    off = -np.asarray(sun[:2]) / max(sun[2], 0.12)
    for corners, h in vehicles_world:
        c = np.asarray(corners)
        ctr = c.mean(0)
        top = ctr + (c - ctr) * 0.8 + off * h * 0.9
        mid = ctr + (c - ctr) * 0.95 + off * h * 0.45
        pts = np.concatenate([c * 0.98 + ctr * 0.02, mid, top])
        hull = cv2.convexHull(((pts - [x0, y0]) / res).astype(np.float32)).astype(np.int32)
        cv2.fillConvexPoly(sh, hull, 255)
        grown = ctr + (c - ctr) * 1.08
        cv2.fillConvexPoly(ao, ((grown - [x0, y0]) / res).astype(np.int32), 255)
    sh = cv2.GaussianBlur(sh, (0, 0), 1.2)
    ao = cv2.GaussianBlur(ao, (0, 0), 3.2)
    return sh, ao


def shade(geo: SceneGeometry, hits: _Hits, labels: LabelMaps, look: TemplateLook, bg, env, road,
          T_world_from_cam: np.ndarray, vehicle_heights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) float32 linear radiance of the scene (before exposure and sensor effects)."""
    from perceive.synth import background as bgm

    H, W = geo.cam.height, geo.cam.width
    R = T_world_from_cam[:3, :3]
    cam_pos = T_world_from_cam[:3, 3]
    out = np.zeros((H * W, 3), np.float32)
    sun = np.asarray(env.sun_dir_world, np.float64)
    sun_rgb = np.asarray(env.sun_rgb, np.float32)
    zen = np.asarray(env.sky_zenith, np.float32)
    hor = np.asarray(env.sky_horizon, np.float32)
    R32 = R.astype(np.float32)
    # Sky.
    empty = np.ones(H * W, bool)
    empty[hits.pix] = False
    sky_pix = np.flatnonzero(empty)
    if len(sky_pix):
        d = xf(pixel_rays(geo.cam, sky_pix).astype(np.float32), R32)
        d /= np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
        out[sky_pix] = bgm.sky_colour(env, d)
    if not len(hits.pix):
        return out.reshape(H, W, 3)
    rays32 = hits.rays.astype(np.float32)
    view_w = xf(rays32, R32)
    view_w /= np.sqrt(np.einsum("ij,ij->i", view_w, view_w))[:, None]
    P_w = xf(rays32 * hits.depth.astype(np.float32)[:, None], R32) + cam_pos.astype(np.float32)
    amb_col = (zen * 0.6 + hor * 0.4) * env.ambient

    # Footprints for shadows.
    foot = []
    for k, v in enumerate(geo.vehicles):
        Tw = T_world_from_cam @ v.T_cam_from_vehicle
        vv = v.mesh.vertices
        lo, hi = vv.min(0), vv.max(0)
        c = np.array([[hi[0], hi[1], 0], [lo[0], hi[1], 0], [lo[0], lo[1], 0], [hi[0], lo[1], 0]])
        cw = c @ Tw[:3, :3].T + Tw[:3, 3]
        foot.append((cw[:, :2], float(hi[2] - lo[2])))
    res = 0.125
    x0, y0 = cam_pos[0] - 15.0, cam_pos[1] - 60.0
    size = (960, 1080)  # rows (y), cols (x): 120 m x 135 m around the camera
    shadow_map, ao_map = _shadow_maps(foot, sun, x0, y0, res, size) if foot else (None, None)

    def bev(map_, x, y):
        if map_ is None:
            return np.zeros(len(x), np.float32)
        j = ((x - x0) / res).astype(np.int64)
        i = ((y - y0) / res).astype(np.int64)
        ok = (i >= 0) & (i < size[0]) & (j >= 0) & (j < size[1])
        o = np.zeros(len(x), np.float32)
        o[ok] = map_[i[ok], j[ok]] / 255.0
        return o

    # Background: the ground plane (normal +Z, by far the most pixels) and the other objects.
    bsel = np.flatnonzero(hits.tri >= geo.n_vehicle_faces)
    bf_all = hits.tri[bsel] - geo.n_vehicle_faces
    is_ground = bg.material[bf_all] == bgm.GROUND
    gsel = bsel[is_ground]
    if len(gsel):
        Pg = P_w[gsel]
        a, spec_w = bgm.ground_albedo(env, road, Pg[:, 0], Pg[:, 1])
        vis = 1.0 - 0.9 * bev(shadow_map, Pg[:, 0], Pg[:, 1])
        occl = 1.0 - 0.7 * bev(ao_map, Pg[:, 0], Pg[:, 1])
        ndl = np.float32(max(sun[2], 0.0))
        lit = a * (amb_col[None] * occl[:, None] + sun_rgb[None] * (ndl * vis)[:, None])
        cz = np.clip(-view_w[gsel, 2], 0, 1)  # the mirrored view sees the sky near the horizon
        fres = spec_w * (0.1 + 0.9 * (1 - cz) ** 5)
        lit = lit * (1 - fres[:, None]) + (hor[None] * 0.9) * (fres * occl)[:, None]
        out[hits.pix[gsel]] = lit
    osel = bsel[~is_ground]
    if len(osel):
        bf = bf_all[~is_ground]
        mat = bg.material[bf]
        col = np.empty((len(osel), 3), np.float32)
        P = P_w[osel]
        fn = xf(geo.face_normals[geo.n_vehicle_faces:].astype(np.float32), R32)
        fn /= np.maximum(np.sqrt(np.einsum("ij,ij->i", fn, fn)), 1e-12)[:, None]
        nrm = fn[bf]
        vd = view_w[osel]
        flip = np.einsum("ij,ij->i", nrm, vd) > 0
        nrm[flip] *= -1
        spec_w = np.zeros(len(osel), np.float32)
        fac = mat == bgm.FACADE
        if fac.any():
            prm = bg.param[bf[fac]]
            nf = nrm[fac]
            hc = np.where(np.abs(nf[:, 0]) > 0.5, P[fac, 1], P[fac, 0])
            z = P[fac, 2]
            fu = (hc % prm[:, 1]) / prm[:, 1]
            fvv = (z % prm[:, 0]) / prm[:, 0]
            win = (np.abs(fu - 0.5) < prm[:, 2] / 2) & (fvv > 0.3) & (fvv < 0.85) & (z > 1.0)
            base = bg.colour[bf[fac]] * (0.8 + 0.4 * bgm.sample_noise(hc, z, 3.0))[:, None]
            base[win] = (0.02, 0.025, 0.03)
            if env.night:
                lw_ = win & (bgm.sample_noise(np.floor(hc / prm[:, 1]) * 7.3 + prm[:, 3],
                                              np.floor(z / prm[:, 0]) * 3.1, 1.0) > 0.55)
                base[lw_] = (0.9, 0.7, 0.4)
            col[fac] = base
            sw = np.zeros(fac.sum(), np.float32)
            sw[win] = 0.5
            spec_w[fac] = sw
        other = ~fac
        if other.any():
            col[other] = bg.colour[bf[other]] * (0.75 + 0.5 * bgm.sample_noise(P[other, 0] + P[other, 2],
                                                                                 P[other, 1] + P[other, 2], 4.0))[:, None]
        ndl = np.clip(nrm @ sun.astype(np.float32), 0, 1)
        hemi = 0.6 + 0.4 * nrm[:, 2]
        lit = col * (amb_col[None] * hemi[:, None] + sun_rgb[None] * ndl[:, None])
        ws = np.flatnonzero(spec_w > 0)
        if len(ws):
            vw, nw = vd[ws], nrm[ws]
            refl = vw - 2 * np.einsum("ij,ij->i", vw, nw)[:, None] * nw
            env_c = bgm.sky_colour(env, refl)
            fres = spec_w[ws] * (0.1 + 0.9 * (1 - np.clip(-np.einsum("ij,ij->i", vw, nw), 0, 1)) ** 5)
            lit[ws] = lit[ws] * (1 - fres[:, None]) + env_c * fres[:, None]
        if env.night and fac.any():
            glow = np.zeros(len(osel), bool)
            glow[np.flatnonzero(fac)] = (col[fac] > 0.5).all(1)
            lit[glow] = col[glow] * 0.6
        out[hits.pix[osel]] = lit

    # Vehicles.
    if len(hits.veh):
        # Group the vehicle pixels by vehicle so per-vehicle work runs on contiguous slices.
        vi0 = geo.face_vehicle[hits.tri[hits.veh]]
        order = np.argsort(vi0, kind="stable")
        vsel = hits.veh[order]
        tri = hits.tri[vsel]
        vi = vi0[order]
        pv = hits.pix[vsel]
        bary = hits.bary[order].astype(np.float32)
        uvv = labels.uv.reshape(-1, 2)[pv].astype(np.float64)
        prior, mats, det = look.sample(uvv)
        lf_all = tri - np.asarray(geo.f_off, np.int64)[vi]
        if look.face_material is not None:
            mats = look.face_material[lf_all]
        albedo = np.empty((len(pv), 3), np.float32)
        emit = np.zeros((len(pv), 3), np.float32)
        nrm = np.empty((len(pv), 3), np.float32)
        metal = np.zeros(len(pv), np.float32)
        gloss = np.zeros(len(pv), np.float32)
        height01 = np.clip(P_w[vsel, 2] / np.maximum(vehicle_heights[vi], 0.5), 0, 1).astype(np.float32)
        ks = np.unique(vi)
        starts = np.searchsorted(vi, ks, side="left")
        ends = np.searchsorted(vi, ks, side="right")
        for k, a0, a1 in zip(ks, starts, ends):
            sl = slice(int(a0), int(a1))
            v = geo.vehicles[k]
            a = v.appearance or appm.sample_appearance(np.random.default_rng(0))
            albedo[sl], emit[sl] = appm.albedo(prior[sl], mats[sl], det[sl], height01[sl], a)
            vn = xf(_mesh_vertex_normals(v.mesh).astype(np.float32), v.T_cam_from_vehicle[:3, :3])
            fc = v.mesh.faces[lf_all[sl]]
            b = bary[sl]
            nrm[sl] = vn[fc[:, 0]] * b[:, 0:1] + vn[fc[:, 1]] * b[:, 1:2] + vn[fc[:, 2]] * b[:, 2:3]
            metal[sl] = a.metallic
            gloss[sl] = a.gloss
        nrm = xf(nrm, R32)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        vd = view_w[vsel]
        cosv = np.einsum("ij,ij->i", nrm, vd)
        nrm[cosv > 0] -= 2 * cosv[cosv > 0, None] * vd[cosv > 0]  # back-facing: mirror towards the viewer
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        cosv = np.clip(-np.einsum("ij,ij->i", nrm, vd), 0, 1)
        ndl = np.clip(nrm @ sun, 0, 1).astype(np.float32)
        hemi = (0.55 + 0.45 * nrm[:, 2]).astype(np.float32)
        lit = albedo * (amb_col[None] * hemi[:, None] + sun_rgb[None] * ndl[:, None])
        refl = vd - 2 * np.einsum("ij,ij->i", vd, nrm)[:, None] * nrm
        env_c = bgm.sky_colour(env, refl)
        down = refl[:, 2] < 0
        env_c[down] = np.asarray(env.asphalt, np.float32) * (amb_col + sun_rgb * max(sun[2], 0)) * 0.6
        is_paint = mats == appm.PAINT
        is_glass = mats == appm.GLASS
        f0 = np.where(is_glass, 0.06, np.where(is_paint, 0.04 + 0.06 * metal, 0.02)).astype(np.float32)
        fres = f0 + (1 - f0) * (1 - cosv.astype(np.float32)) ** 5
        fres *= np.where(is_paint | is_glass, 0.4 + 0.6 * gloss, 0.2)
        fres[mats == appm.TYRE] *= 0.2
        col = lit * (1 - fres[:, None]) + env_c * fres[:, None]
        # Metallic paint: coloured reflection of the environment.
        mp = is_paint & (metal > 0.3)
        if mp.any():
            col[mp] += albedo[mp] * env_c[mp] * (0.5 * metal[mp] * gloss[mp])[:, None]
        # Sun highlight.
        hvec = sun[None] - vd
        hvec /= np.maximum(np.linalg.norm(hvec, axis=1, keepdims=True), 1e-12)
        ndh = np.clip(np.einsum("ij,ij->i", nrm, hvec), 0, 1)
        expo = 20 + 400 * gloss
        spec = (ndh ** expo) * np.where(is_paint | is_glass, 0.8 * gloss, 0.05) * ndl
        col += spec[:, None].astype(np.float32) * sun_rgb[None]
        col += emit
        out[pv] = col
    return out.reshape(H, W, 3)


_BANK = None


def _noise_bank() -> np.ndarray:
    """(1100, 2100, 3) float32 unit Gaussian noise, fixed; each image takes a random crop of it."""
    global _BANK
    if _BANK is None:
        _BANK = np.random.default_rng(2024).standard_normal((1100, 2100, 3), dtype=np.float32)
    return _BANK


def sensor(radiance: np.ndarray, env, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Exposure, tone curve, blur (defocus or motion), vignetting and sensor noise -> sRGB uint8."""
    H, W, _ = radiance.shape
    x = radiance * np.float32(env.exposure * rng.uniform(0.8, 1.25))
    x = x / (1.0 + 0.25 * x)  # soft shoulder
    blur = {"kind": "none"}
    u = rng.random()
    if u < 0.45:
        s = float(rng.uniform(0.3, 1.0))
        x = cv2.GaussianBlur(x, (0, 0), s)
        blur = {"kind": "gaussian", "sigma_px": round(s, 4)}
    elif u < 0.7:
        n = int(rng.integers(3, 8))
        ang = float(rng.uniform(-0.3, 0.3))
        k = np.zeros((n, n), np.float32)
        c = (n - 1) / 2
        for t in np.linspace(-c, c, 4 * n):
            k[round(c + t * np.sin(ang)), round(c + t * np.cos(ang))] = 1
        x = cv2.filter2D(x, -1, k / k.sum())
        blur = {"kind": "motion", "length_px": n, "angle_rad": round(ang, 4)}
    else:
        x = cv2.GaussianBlur(x, (0, 0), 0.5)
        blur = {"kind": "gaussian", "sigma_px": 0.5}
    yy, xx = np.ogrid[0:H, 0:W]
    r2 = ((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (H / 2)) ** 2
    vig = float(rng.uniform(0.0, 0.25))
    x = x * (1 - vig * 0.5 * r2)[..., None].astype(np.float32)
    sigma = float(rng.uniform(0.002, 0.02))
    shot = float(rng.uniform(0.0, 0.02))
    bank = _noise_bank()
    oy, ox = int(rng.integers(0, bank.shape[0] - H + 1)) if bank.shape[0] > H else 0, 0
    ox = int(rng.integers(0, bank.shape[1] - W + 1)) if bank.shape[1] > W else 0
    if bank.shape[0] >= H and bank.shape[1] >= W:
        noise = bank[oy:oy + H, ox:ox + W]
    else:
        noise = rng.standard_normal((H, W, 3), dtype=np.float32)
    x = x + noise * (sigma + shot * np.sqrt(np.clip(x, 0, None)))
    img = appm.linear_to_srgb_u8(x)
    return img, {"blur": blur, "vignetting": round(vig, 4), "read_noise": round(sigma, 5), "shot_noise": round(shot, 5)}
