"""Rendering of one synthetic street image: exact label maps and a shaded RGB image.

Pipeline (one OpenGL pass, the rest in numpy):

1. every triangle of the scene (posed vehicle meshes first, then the background geometry) is drawn
   once into an integer triangle-id buffer (:mod:`perceive.render.scene`, OSMesa, no anti-aliasing);
2. for each covered pixel the pixel-centre ray is intersected with its triangle: this gives the
   depth (camera z, metres), the barycentric weights and from them UV, part, instance and the
   interpolated normal; labels are therefore exact (no blending at edges) and agree with a
   re-projection of the posed meshes;
3. the colour image is shaded from the same hits (deferred shading: albedo from the per-vehicle
   appearance and the template atlas, sun + sky light, vehicle shadows on the ground, reflections
   of the sky in paint and glass), then the camera: exposure, lens blur and vignetting, sensor
   noise (correlated like a demosaiced Bayer sensor's), an S-shaped tone curve and optionally
   JPEG compression. Only the RGB image is blurred and noisy; labels never are.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.types import PART_NAMES, VehicleMesh
from perceive.render.scene import LabelMaps, RenderVehicle, SceneGeometry, _Hits, pixel_rays, xf
from synth import appearance as appm

_PART_VERTS: dict[int, tuple] = {}


def _part_vertices(mesh: VehicleMesh, face_material: np.ndarray | None) -> tuple:
    """Vertex indices of each part (PART_NAMES order), of the side glass of the doors, of the number
    plates and of the rear-quarter glass, and each part's UV chart box, cached per topology."""
    hit = _PART_VERTS.get(id(mesh.faces))
    if hit is not None and hit[0] is mesh.faces:
        return hit[1:]
    f = np.asarray(mesh.faces)
    fp = np.asarray(mesh.face_part)
    per = [np.unique(f[fp == k]) for k in range(len(PART_NAMES))]
    doors = np.isin(fp, (PART_NAMES.index("left_doors"), PART_NAMES.index("right_doors")))
    glass = np.unique(f[doors & (face_material == appm.GLASS)]) if face_material is not None else np.zeros(0, int)
    plate = np.unique(f[face_material == appm.PLATE]) if face_material is not None else np.zeros(0, int)
    quarters = np.isin(fp, (PART_NAMES.index("left_rear_quarter"), PART_NAMES.index("right_rear_quarter")))
    qglass = np.unique(f[quarters & (face_material == appm.GLASS)]) if face_material is not None else np.zeros(0, int)
    uvc = np.asarray(mesh.uv, np.float32)[np.asarray(mesh.uv_faces)]
    charts = np.zeros((len(PART_NAMES), 4), np.float32)
    for k in range(len(PART_NAMES)):
        c = uvc[fp == k].reshape(-1, 2)
        if len(c):
            charts[k] = (c[:, 0].min(), c[:, 0].max(), c[:, 1].min(), c[:, 1].max())
    if len(_PART_VERTS) > 16:
        _PART_VERTS.clear()
    _PART_VERTS[id(mesh.faces)] = (mesh.faces, per, glass, plate, qglass, charts)
    return per, glass, plate, qglass, charts


def vehicle_frame_info(vehicles: list[RenderVehicle], face_material: np.ndarray | None) -> appm.VehicleFrameInfo:
    """Bounding boxes, door spans, beltlines and wheel hubs of the vehicles (see VehicleFrameInfo)."""
    n = len(vehicles)
    lo, hi = np.zeros((n, 3), np.float32), np.ones((n, 3), np.float32)
    doors = np.zeros((n, 3), np.float32)
    wheels = np.zeros((n, 4, 3), np.float32)
    plate = np.zeros((n, 2), np.float32)
    qspan = np.zeros((n, 2), np.float32)
    charts = np.zeros((len(PART_NAMES), 4), np.float32)
    w0 = PART_NAMES.index("wheel_front_left")
    d_l = PART_NAMES.index("left_doors")
    for k, rv in enumerate(vehicles):
        v = np.asarray(rv.mesh.vertices, np.float32)
        lo[k], hi[k] = v.min(0), v.max(0)
        per, glass, pl, qg, charts = _part_vertices(rv.mesh, face_material)
        qspan[k] = (v[qg, 0].min(), v[qg, 0].max()) if len(qg) else (lo[k, 0], lo[k, 0])
        plate[k] = (v[pl, 2].min(), v[pl, 2].max()) if len(pl) else (0.3, 0.45)
        dv = v[per[d_l]] if len(per[d_l]) else v
        belt = v[glass, 2].min() if len(glass) else lo[k, 2] + 0.6 * (hi[k, 2] - lo[k, 2])
        doors[k] = (dv[:, 0].min(), dv[:, 0].max(), belt)
        for j in range(4):
            wv = v[per[w0 + j]] if len(per[w0 + j]) else v
            a, b = wv.min(0), wv.max(0)
            wheels[k, j] = ((a[0] + b[0]) / 2, (a[2] + b[2]) / 2, (b[2] - a[2]) / 2)
    return appm.VehicleFrameInfo(lo=lo, hi=hi, doors=doors, wheels=wheels, plate=plate, quarter_glass=qspan,
                                  charts=charts)


# ----------------------------------------------------------------------------------------------
# Shading (colour image)
# ----------------------------------------------------------------------------------------------


_DEFAULT_APPEARANCE = appm.sample_appearance(np.random.default_rng(0))
"""Look of a vehicle given without an appearance."""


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
        detail = appm.paint_detail(prior_atlas, self.materials)
        self.h, self.w = self.materials.shape
        # Prior colour and paint detail in one 4-channel image: one bilinear lookup gives both.
        self.colour_detail = np.ascontiguousarray(np.dstack([self.prior_lin, detail]).astype(np.float32))

    def sample(self, uv: np.ndarray, materials: bool = True):
        """Prior colour and paint detail (bilinear) and, if asked, material (nearest) at (N, 2) UVs."""
        n = len(uv)
        rows = max(1, -(-n // 1024))
        mx = np.zeros(rows * 1024, np.float32)
        my = np.zeros(rows * 1024, np.float32)
        mx[:n] = uv[:, 0] * self.w - 0.5
        my[:n] = uv[:, 1] * self.h - 0.5
        cd = cv2.remap(self.colour_detail, mx.reshape(rows, 1024), my.reshape(rows, 1024), cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE).reshape(-1, 4)[:n]
        mats = None
        if materials:
            j = np.clip((uv[:, 0] * self.w).astype(np.int64), 0, self.w - 1)
            i = np.clip((uv[:, 1] * self.h).astype(np.int64), 0, self.h - 1)
            mats = self.materials[i, j]
        return cd[:, :3], mats, np.ascontiguousarray(cd[:, 3])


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
    # Blur only around what was drawn: with a margin wider than the kernels the result is the same
    # as blurring the whole map (zeros there either way), at a fraction of the cost.
    for m, sigma in ((sh, 1.2), (ao, 3.2)):
        rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
        if len(rows):
            pad = int(np.ceil(4 * sigma)) + 2
            r0, r1 = max(rows[0] - pad, 0), min(rows[-1] + pad + 1, size[0])
            c0, c1 = max(cols[0] - pad, 0), min(cols[-1] + pad + 1, size[1])
            m[r0:r1, c0:c1] = cv2.GaussianBlur(m[r0:r1, c0:c1], (0, 0), sigma)
    return sh, ao


def _pow5(x: np.ndarray) -> np.ndarray:
    x2 = x * x
    return x2 * x2 * x


@dataclass
class _Shading:
    """What the stages of :func:`shade` share: the environment's light, and the world-frame view rays
    (not normalised) and hit points of the covered pixels (order of ``hits.pix``)."""

    env: object
    sun: np.ndarray
    sun_rgb: np.ndarray
    hor: np.ndarray
    amb_col: np.ndarray
    R32: np.ndarray
    ray_w: np.ndarray
    P_w: np.ndarray

    def unit_view(self, sel):
        v = self.ray_w[sel]
        v /= np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]
        return v


def shade(geo: SceneGeometry, hits: _Hits, labels: LabelMaps, look: TemplateLook, bg, env, road,
          T_world_from_cam: np.ndarray, vehicle_heights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) float32 linear radiance of the scene (before exposure and sensor effects), by stage:
    sky, vehicle shadows on the ground, the ground, the other background objects, the vehicles."""
    from synth import background as bgm

    H, W = geo.cam.height, geo.cam.width
    R = T_world_from_cam[:3, :3]
    cam_pos = T_world_from_cam[:3, 3]
    out = np.zeros((H * W, 3), np.float32)
    sun = np.asarray(env.sun_dir_world, np.float32)
    zen = np.asarray(env.sky_zenith, np.float32)
    hor = np.asarray(env.sky_horizon, np.float32)
    R32 = R.astype(np.float32)
    _shade_sky(out, geo, hits, env, R32)
    if not len(hits.pix):
        return out.reshape(H, W, 3)
    # World-frame view rays (not normalised) and hit points.
    ray_w = np.empty((len(hits.pix), 3), np.float32)
    ray_w[:, 0] = hits.rx
    ray_w[:, 1] = hits.ry
    ray_w[:, 2] = 1.0
    ray_w = xf(ray_w, R32)
    P_w = ray_w * hits.depth.astype(np.float32)[:, None]
    P_w += cam_pos.astype(np.float32)
    amb_col = (zen * 0.6 + hor * 0.4) * np.float32(env.ambient)
    sh = _Shading(env, sun, np.asarray(env.sun_rgb, np.float32), hor, amb_col, R32, ray_w, P_w)
    shadows = _shadow_of_vehicles(geo, T_world_from_cam, sun, cam_pos)
    # Background: the ground plane (normal +Z, by far the most pixels) and the other objects.
    bsel = np.flatnonzero(hits.tri >= geo.n_vehicle_faces)
    bf_all = hits.tri[bsel] - geo.n_vehicle_faces
    is_ground = bg.material[bf_all] == bgm.GROUND
    gsel = bsel[is_ground]
    _shade_ground(out, sh, hits, gsel, bg, road, shadows)
    _shade_objects(out, sh, geo, hits, bsel, bf_all, is_ground, bg)
    _shade_vehicles(out, sh, geo, hits, labels, look, R, vehicle_heights)
    return out.reshape(H, W, 3)


def _shade_sky(out: np.ndarray, geo: SceneGeometry, hits: _Hits, env, R32: np.ndarray) -> None:
    from synth import background as bgm

    H, W = geo.cam.height, geo.cam.width
    # Sky.
    empty = np.ones(H * W, bool)
    empty[hits.pix] = False
    sky_pix = np.flatnonzero(empty)
    if len(sky_pix):
        d = xf(pixel_rays(geo.cam, sky_pix).astype(np.float32), R32)
        d /= np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
        out[sky_pix] = bgm.sky_colour(env, d)


def _shadow_of_vehicles(geo: SceneGeometry, T_world_from_cam: np.ndarray, sun: np.ndarray, cam_pos: np.ndarray):
    """(shadow map, ambient-occlusion map, x0, y0, metres per cell, map size) of the vehicles'
    footprints on the ground around the camera (maps None without vehicles)."""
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
    shadow_map, ao_map = _shadow_maps(foot, sun.astype(np.float64), x0, y0, res, size) if foot else (None, None)

    return shadow_map, ao_map, x0, y0, res, size


def _shade_ground(out: np.ndarray, sh: _Shading, hits: _Hits, gsel: np.ndarray, bg, road, shadows) -> None:
    """The ground plane: road albedo, vehicle shadows and occlusion, sun and sky, mirrored sky."""
    from synth import background as bgm

    env, sun, sun_rgb, hor, amb_col, ray_w, P_w = sh.env, sh.sun, sh.sun_rgb, sh.hor, sh.amb_col, sh.ray_w, sh.P_w
    shadow_map, ao_map, x0, y0, res, size = shadows
    if len(gsel):
        gx, gy = P_w[gsel, 0], P_w[gsel, 1]
        a, spec_w = bgm.ground_albedo(env, road, gx, gy)
        if shadow_map is not None:
            j = ((gx - np.float32(x0)) * np.float32(1 / res)).astype(np.int32)
            i = ((gy - np.float32(y0)) * np.float32(1 / res)).astype(np.int32)
            ok = np.flatnonzero((i >= 0) & (i < size[0]) & (j >= 0) & (j < size[1]))
            flat_ij = i[ok] * size[1] + j[ok]
            vis = np.ones(len(gsel), np.float32)
            occl = np.ones(len(gsel), np.float32)
            vis[ok] -= shadow_map.reshape(-1)[flat_ij] * np.float32(0.9 / 255)
            occl[ok] -= ao_map.reshape(-1)[flat_ij] * np.float32(0.7 / 255)
        else:
            vis = occl = np.ones(len(gsel), np.float32)
        ndl = np.float32(max(sun[2], 0.0))
        lit = a * (amb_col[None] * occl[:, None] + sun_rgb[None] * (ndl * vis)[:, None])
        rg = ray_w[gsel]
        cz = np.clip(-rg[:, 2] / np.sqrt(np.einsum("ij,ij->i", rg, rg)), 0, 1)  # mirrored view sees the sky
        fres = spec_w * (0.1 + 0.9 * _pow5(1 - cz))
        lit *= (1 - fres)[:, None]
        lit += (hor[None] * 0.9) * (fres * occl)[:, None]
        out[hits.pix[gsel]] = lit


def _shade_objects(out: np.ndarray, sh: _Shading, geo: SceneGeometry, hits: _Hits, bsel: np.ndarray,
                   bf_all: np.ndarray, is_ground: np.ndarray, bg) -> None:
    """The background objects other than the ground: facades with windows, poles, kerbs, ..."""
    from synth import background as bgm

    env, sun, sun_rgb, amb_col, R32, P_w = sh.env, sh.sun, sh.sun_rgb, sh.amb_col, sh.R32, sh.P_w
    unit_view = sh.unit_view
    osel = bsel[~is_ground]
    if len(osel):
        bf = bf_all[~is_ground]
        mat = bg.material[bf]
        col = np.empty((len(osel), 3), np.float32)
        fn = xf(geo.background_face_normals().astype(np.float32), R32)
        fn /= np.maximum(np.sqrt(np.einsum("ij,ij->i", fn, fn)), 1e-12)[:, None]
        nrm = fn[bf]
        vd = unit_view(osel)
        flip = np.einsum("ij,ij->i", nrm, vd) > 0
        nrm[flip] *= -1
        spec_w = np.zeros(len(osel), np.float32)
        fac = mat == bgm.FACADE
        # 1-D gathers of contiguous per-face columns: row gathers of (n, 3) and (n, 4) tables and
        # boolean-mask copies of them cost several times more per pixel.
        fi = np.flatnonzero(fac)
        oi = np.flatnonzero(~fac)
        if len(fi):
            ff = bf[fi]
            pf = osel[fi]
            prm = np.ascontiguousarray(bg.param.T)  # (4, F): floor height, window pitch, fill, seed
            along_y = np.abs(fn[:, 0]) > 0.5  # facade runs along world y (the flip keeps |n_x|)
            p0, p1 = prm[0][ff], prm[1][ff]
            hc = np.where(along_y[ff], P_w[pf, 1], P_w[pf, 0])
            z = P_w[pf, 2]
            fu = (hc % p1) / p1
            fvv = (z % p0) / p0
            win = (np.abs(fu - 0.5) < prm[2][ff] / 2) & (fvv > 0.3) & (fvv < 0.85) & (z > 1.0)
            base = bg.colour[ff] * (0.8 + 0.4 * bgm.sample_noise(hc, z, 3.0))[:, None]
            base[win] = (0.02, 0.025, 0.03)
            if env.night:
                lw_ = win & (bgm.sample_noise(np.floor(hc / p1) * 7.3 + prm[3][ff],
                                              np.floor(z / p0) * 3.1, 1.0) > 0.55)
                base[lw_] = (0.9, 0.7, 0.4)
            col[fi] = base
            spec_w[fi[win]] = 0.5
        if len(oi):
            po = osel[oi]
            pz = P_w[po, 2]
            col[oi] = bg.colour[bf[oi]] * (0.75 + 0.5 * bgm.sample_noise(P_w[po, 0] + pz, P_w[po, 1] + pz,
                                                                            4.0))[:, None]
        ndl = np.clip(nrm @ sun, 0, 1)
        hemi = 0.6 + 0.4 * nrm[:, 2]
        lit = col * (amb_col[None] * hemi[:, None] + sun_rgb[None] * ndl[:, None])
        ws = np.flatnonzero(spec_w > 0)
        if len(ws):
            vw, nw = vd[ws], nrm[ws]
            refl = vw - 2 * np.einsum("ij,ij->i", vw, nw)[:, None] * nw
            env_c = bgm.sky_colour(env, refl)
            fres = spec_w[ws] * (0.1 + 0.9 * _pow5(1 - np.clip(-np.einsum("ij,ij->i", vw, nw), 0, 1)))
            lit[ws] = lit[ws] * (1 - fres[:, None]) + env_c * fres[:, None]
        if env.night and len(fi):
            glow = np.zeros(len(osel), bool)
            glow[fi] = (col[fi] > 0.5).all(1)
            lit[glow] = col[glow] * 0.6
        out[hits.pix[osel]] = lit



def _shade_vehicles(out: np.ndarray, sh: _Shading, geo: SceneGeometry, hits: _Hits, labels: LabelMaps,
                    look: TemplateLook, R: np.ndarray, vehicle_heights: np.ndarray) -> None:
    """The vehicles: albedo from the appearance and the atlas, sun and sky, Fresnel reflections,
    metallic paint, sun highlights, lamps. Every per-vehicle property is gathered per pixel, so all
    vehicles shade in one pass, by stage: materials and painted-on detail, ambient occlusion, shading
    normals, then the colour."""
    if not len(hits.veh):
        return
    vsel, vi = hits.veh, hits.vi
    tri = hits.tri[vsel]
    pv = hits.pix[vsel]
    w = hits.bary.astype(np.float32)
    fc = geo.faces[tri]
    apps = [v.appearance or _DEFAULT_APPEARANCE for v in geo.vehicles]
    uv = labels.uv.reshape(-1, 2)[pv]
    # Vehicle-frame position of each point: where the painted-on detail goes.
    pos = _interpolate(geo.vehicle_frame_vertices, fc, w)
    info = vehicle_frame_info(geo.vehicles, look.face_material)
    part_ix = labels.part.reshape(-1)[pv].astype(np.int64) - 1
    height01 = np.clip(sh.P_w[vsel, 2] / np.maximum(vehicle_heights[vi], 0.5).astype(np.float32), 0, 1)
    albedo, emit, mats, spec_w = _vehicle_materials(look, geo, uv, tri, vi, apps, height01, pos, part_ix, info)
    ao = _body_occlusion(pos, part_ix, vi, info)
    vd = sh.unit_view(vsel)
    nrm, cosv = _facing_normals(_interpolate(geo.world_vertex_normals(R), fc, w), vd)
    out[pv] = _vehicle_colour(sh, albedo, emit, mats, spec_w, ao, nrm, cosv, vd, vi, apps)


def _interpolate(values: np.ndarray, fc: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(N, 3) barycentric interpolation of per-vertex ``values`` (V, 3) over the hit faces' vertex
    indices ``fc`` (N, 3) with weights ``w`` (N, 3) float32."""
    x = values[fc[:, 0]] * w[:, 0:1]
    x += values[fc[:, 1]] * w[:, 1:2]
    x += values[fc[:, 2]] * w[:, 2:3]
    return x


def _vehicle_materials(look: TemplateLook, geo: SceneGeometry, uv: np.ndarray, tri: np.ndarray, vi: np.ndarray,
                       apps: list, height01: np.ndarray, pos: np.ndarray, part_ix: np.ndarray, info
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(albedo (N, 3), emit (N, 3), materials (N,) uint8, specular weight (N,)) of the N vehicle points:
    the atlas's prior colour and material at their UVs ``uv`` (N, 2) (or the per-face material of hit
    face ``tri`` (N,)), recoloured by the appearance ``apps[vi]`` with the relative height ``height01``
    (N,), then the painted-on detail (:func:`appm.surface_detail`, which turns pillars into paint) at
    the vehicle-frame positions ``pos`` (N, 3) of part ``part_ix`` (N,)."""
    prior, mats, det = look.sample(uv, materials=look.face_material is None)
    if look.face_material is not None:
        mats = look.face_material[tri - np.asarray(geo.f_off, np.intp)[vi]]
    albedo, emit = appm.albedo_many(prior, mats, det, height01, vi, apps)
    spec_w = np.ones(len(vi), np.float32)
    mats = np.array(mats, np.uint8)  # surface_detail turns pillars into paint
    appm.surface_detail(albedo, emit, spec_w, mats, part_ix, pos, vi, info, apps, uv)
    return albedo, emit, mats, spec_w


def _body_occlusion(pos: np.ndarray, part_ix: np.ndarray, vi: np.ndarray, info) -> np.ndarray:
    """(N,) ambient occlusion of the body at vehicle-frame ``pos`` (N, 3): the road and the car's own
    underside hide most of the sky from its lower panels; wheels sit in their arches and the underbody
    (parts from ``chassis`` on, ``part_ix`` (N,)) sees only the road."""
    zrel = (pos[:, 2] - info.lo[vi, 2]) / np.maximum(info.hi[vi, 2] - info.lo[vi, 2], np.float32(0.5))
    ao = np.clip(np.float32(0.35) + np.float32(1.6) * zrel, np.float32(0.35), np.float32(1.0))
    ao[part_ix >= PART_NAMES.index("chassis")] = np.float32(0.3)
    return ao


def _facing_normals(nrm: np.ndarray, vd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit normals (N, 3), their cosines with the unit view directions ``vd`` (N, 3)) from the
    interpolated normals ``nrm`` (N, 3, normalised in place): a back-facing normal is mirrored
    towards the viewer."""
    nrm /= np.maximum(np.sqrt(np.einsum("ij,ij->i", nrm, nrm)), 1e-12)[:, None]
    cosv = np.einsum("ij,ij->i", nrm, vd)
    back = np.flatnonzero(cosv > 0)  # back-facing: mirror towards the viewer
    if len(back):
        nb = nrm[back] - 2 * cosv[back, None] * vd[back]
        nb /= np.maximum(np.sqrt(np.einsum("ij,ij->i", nb, nb)), 1e-12)[:, None]
        nrm[back] = nb
        cosv[back] = np.einsum("ij,ij->i", nb, vd[back])
    return nrm, cosv


def _vehicle_colour(sh: _Shading, albedo: np.ndarray, emit: np.ndarray, mats: np.ndarray, spec_w: np.ndarray,
                    ao: np.ndarray, nrm: np.ndarray, cosv: np.ndarray, vd: np.ndarray, vi: np.ndarray,
                    apps: list) -> np.ndarray:
    """(N, 3) linear radiance of the N vehicle points: sun and sky on ``albedo`` (N, 3), the Fresnel
    reflection of the environment (clear coat, glass), metallic paint, sun highlights, then ``emit``
    (N, 3). ``mats`` (N,) materials, ``spec_w`` (N,) specular weights, ``ao`` (N,) occlusion,
    ``nrm`` (N, 3) unit normals with cosines ``cosv`` (N,) to the unit view directions ``vd`` (N, 3),
    ``vi`` (N,) vehicle of each point in ``apps``."""
    from synth import background as bgm

    sun, sun_rgb = sh.sun, sh.sun_rgb
    metal = np.array([a.metallic for a in apps], np.float32)[vi]
    gloss = np.array([a.gloss for a in apps], np.float32)[vi]
    refl = vd - (2 * cosv)[:, None] * nrm
    cosv = np.clip(-cosv, 0, 1)
    ndl = np.clip(nrm @ sun, 0, 1)
    hemi = 0.55 + 0.45 * nrm[:, 2]
    hemi *= ao
    lit = albedo * (sh.amb_col[None] * hemi[:, None] + sun_rgb[None] * ndl[:, None])
    phase = np.array([appm._variant(a, 4) for a in apps], np.float32)[vi]
    env_c = bgm.environment_colour(sh.env, refl, phase)
    is_paint = mats == appm.PAINT
    is_glass = mats == appm.GLASS
    pg = is_paint | is_glass | (mats == appm.HEADLIGHT) | (mats == appm.TAILLIGHT)
    f0 = np.where(is_glass, np.float32(0.07), np.where(is_paint, 0.04 + 0.06 * metal, np.float32(0.03)))
    fres = f0 + (1 - f0) * _pow5(1 - cosv)
    # Clear coat: the reflection's strength follows the paint's polish; glass is always smooth.
    fres *= np.where(is_glass, np.float32(1.0), np.where(pg, 0.4 + 0.6 * gloss, np.float32(0.2)))
    fres *= spec_w
    fres[mats == appm.TYRE] *= 0.2
    env_c *= np.minimum(ao * np.float32(1.5), np.float32(1.0))[:, None]
    col = lit * (1 - fres)[:, None]
    col += env_c * fres[:, None]
    # Metallic paint: coloured reflection of the environment.
    mp = np.flatnonzero(is_paint & (metal > 0.3))
    if len(mp):
        col[mp] += albedo[mp] * env_c[mp] * (0.5 * metal[mp] * gloss[mp])[:, None]
    # Sun highlight (exponents >= 20: below ndh = 0.5 it is under 1e-6 and not worth evaluating).
    hvec = sun[None] - vd
    hvec /= np.maximum(np.sqrt(np.einsum("ij,ij->i", hvec, hvec)), 1e-12)[:, None]
    ndh = np.einsum("ij,ij->i", nrm, hvec)
    hl = np.flatnonzero((ndh > 0.5) & (ndl > 0))
    if len(hl):
        g = gloss[hl]
        expo = 20 + 400 * g
        spec = np.exp(expo * np.log(ndh[hl])) * np.where(pg[hl], 0.8 * g, np.float32(0.05)) * ndl[hl]
        col[hl] += spec[:, None] * sun_rgb[None]
    col += emit
    return col


_BANK = None


def _noise_bank() -> np.ndarray:
    """(1100, 2100, 3) float32 zero-mean, unit-variance sensor noise, fixed; each image takes a
    random crop of it. Like a demosaiced Bayer sensor's, it is spatially correlated (white noise
    blurred over about a pixel, as interpolating the colour mosaic does) and mostly shared by the
    three channels (luminance noise), not independent per pixel and channel: independent noise at
    the same level reads as a fine speckle no real camera shows, and measurably confuses the
    detector (see the README's synthetic-realism section)."""
    global _BANK
    if _BANK is None:
        rng = np.random.default_rng(2024)
        white = rng.standard_normal((1100, 2100, 4), dtype=np.float32)
        common = white[..., 3:4]
        b = np.empty((1100, 2100, 3), np.float32)
        b[...] = common * np.float32(0.8)
        b += white[..., :3] * np.float32(0.6)
        # Separable 5-tap Gaussian (sigma 0.7 px) in numpy, not OpenCV: the bank is made in the
        # parent before it forks the workers (dataset.py), and a fork after OpenCV has started its
        # thread pool leaves the children's pool dead (their first cv2 call hangs).
        g = np.exp(-np.arange(-2, 3) ** 2 / (2 * 0.7 ** 2)).astype(np.float32)
        g /= g.sum()
        for axis in (0, 1):
            acc = b * g[2]
            for k, wk in ((1, g[3]), (2, g[4])):
                acc += (np.roll(b, k, axis) + np.roll(b, -k, axis)) * wk
            b = acc
        b /= b.reshape(-1, 3).std(0)
        _BANK = np.ascontiguousarray(b)
    return _BANK


@dataclass(frozen=True)
class SensorSetup:
    """Per-image (or per-clip) camera properties: exposure gain, blur, lens vignetting, tone curve
    and compression.

    ``blur`` is ``{"kind": "none"}``, ``{"kind": "gaussian", "sigma_px": s}`` or ``{"kind": "motion",
    "length_px": n, "angle_rad": a}`` (a line kernel ``n`` pixels long, image-x towards image-y);
    a motion blur may also carry ``sigma_px`` (defocus applied as well).
    """

    gain: float
    blur: dict
    vignetting: float
    contrast: float = 1.0
    """Slope of the tone curve around mid grey in log exposure (1 = linear; cameras use about 1.1-1.4)."""
    jpeg_quality: int = 0
    """JPEG quality the image is compressed and decoded with (0 = uncompressed)."""


def draw_blur(rng: np.random.Generator) -> dict:
    """A random blur of a still image: defocus, a short motion streak or a slight softness."""
    u = rng.random()
    if u < 0.45:
        return {"kind": "gaussian", "sigma_px": round(float(rng.uniform(0.3, 1.0)), 4)}
    if u < 0.7:
        n = int(rng.integers(3, 8))
        return {"kind": "motion", "length_px": n, "angle_rad": round(float(rng.uniform(-0.3, 0.3)), 4)}
    return {"kind": "gaussian", "sigma_px": 0.5}


def draw_sensor_setup(rng: np.random.Generator) -> SensorSetup:
    gain = float(rng.uniform(0.8, 1.25))
    blur = draw_blur(rng)
    vig = round(float(rng.uniform(0.0, 0.25)), 4)
    return SensorSetup(gain=gain, blur=blur, vignetting=vig, **draw_camera_response(rng))


def draw_camera_response(rng: np.random.Generator) -> dict:
    """Tone-curve contrast and JPEG quality of a camera (``SensorSetup`` fields)."""
    contrast = round(float(rng.uniform(1.3, 1.7)), 4)
    jpeg = int(rng.integers(70, 96)) if rng.random() < 0.5 else 0
    return {"contrast": contrast, "jpeg_quality": jpeg}


def motion_kernel(length_px: int, angle_rad: float) -> np.ndarray:
    """Normalised line kernel ``length_px`` long at ``angle_rad`` (0 = along image x)."""
    n = max(int(length_px), 1)
    k = np.zeros((n, n), np.float32)
    c = (n - 1) / 2
    for t in np.linspace(-c, c, 4 * n):
        k[round(c + t * np.sin(angle_rad)), round(c + t * np.cos(angle_rad))] = 1
    return k / k.sum()


def apply_blur(x: np.ndarray, blur: dict) -> np.ndarray:
    if blur.get("sigma_px", 0) > 0:
        x = cv2.GaussianBlur(x, (0, 0), float(blur["sigma_px"]))
    if blur["kind"] == "motion" and blur["length_px"] > 1:
        x = cv2.filter2D(x, -1, motion_kernel(blur["length_px"], blur["angle_rad"]))
    return x


_VIG_CACHE: dict[tuple[int, int], np.ndarray] = {}


def _radius2(H: int, W: int) -> np.ndarray:
    r2 = _VIG_CACHE.get((H, W))
    if r2 is None:
        yy, xx = np.ogrid[0:H, 0:W]
        r2 = (((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (H / 2)) ** 2).astype(np.float32)
        _VIG_CACHE.clear()
        _VIG_CACHE[(H, W)] = r2
    return r2


def _tone(x: np.ndarray, contrast: float) -> np.ndarray:
    """Camera response on non-negative linear exposure ``x`` (float32, modified in place): a power
    law around mid grey (0.18) with slope ``contrast`` in log exposure -- deeper shadows and
    brighter highlights, the S-shaped look of a real camera's curve -- then a soft shoulder
    x / (1 + x / 4) (white at x = 4/3)."""
    if contrast != 1.0:
        x *= np.float32(1 / 0.18)
        np.power(x, np.float32(contrast), out=x)
        x *= np.float32(0.18)
    t = x * np.float32(0.25)
    t += 1.0
    x /= t
    return x


def sensor(radiance: np.ndarray, env, rng: np.random.Generator,
           setup: SensorSetup | None = None) -> tuple[np.ndarray, dict]:
    """Exposure, tone curve, blur (defocus or motion), vignetting, sensor noise and JPEG -> sRGB uint8.

    ``setup`` (gain, blur, vignetting, tone curve, compression) is drawn from ``rng`` when not given;
    a clip passes one that stays fixed (or follows the camera's motion), so only the noise changes
    from frame to frame.
    """
    H, W, _ = radiance.shape
    if setup is None:
        setup = draw_sensor_setup(rng)
    x = radiance * np.float32(env.exposure * setup.gain)
    x = apply_blur(x, setup.blur)  # optics blur the scene's radiance, before the sensor's response
    vig = setup.vignetting
    if vig > 0:
        x *= (1 - np.float32(vig * 0.5) * _radius2(H, W))[..., None]
    # Noise in linear sensor units before the tone curve (shot noise grows with the signal), at the
    # levels of a daylight automotive camera: read noise of a few codes at the dark end.
    sigma = float(rng.uniform(0.001, 0.006))
    shot = float(rng.uniform(0.002, 0.012))
    if env.night:  # high gain
        sigma *= 3.0
    bank = _noise_bank()
    oy = int(rng.integers(0, bank.shape[0] - H + 1)) if bank.shape[0] > H else 0
    ox = int(rng.integers(0, bank.shape[1] - W + 1)) if bank.shape[1] > W else 0
    if bank.shape[0] >= H and bank.shape[1] >= W:
        noise = bank[oy:oy + H, ox:ox + W]
    else:
        noise = rng.standard_normal((H, W, 3), dtype=np.float32)
    amp = np.maximum(x, 0)
    np.sqrt(amp, out=amp)
    amp *= np.float32(shot)
    amp += np.float32(sigma)
    amp *= noise
    x += amp
    np.maximum(x, 0, out=x)
    x = _tone(x, setup.contrast)
    img = appm.linear_to_srgb_u8(x)
    if setup.jpeg_quality:
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, int(setup.jpeg_quality)])
        if ok:
            img = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return img, {"blur": setup.blur, "exposure_gain": round(setup.gain, 6), "vignetting": round(vig, 4),
                 "read_noise": round(sigma, 5), "shot_noise": round(shot, 5), "contrast": setup.contrast,
                 "jpeg_quality": setup.jpeg_quality}
