"""Vehicle appearance: a material map of the template atlas and per-vehicle recolouring.

The template's prior atlas (``template.prior_atlas``) carries the generic look of a car (panel
lines, grille, lights, glass, tyres). :func:`material_atlas` classifies every texel into a material
(paint, glass, head/tail light, tyre, rim, black trim, plate) from its part and prior colour; a
:class:`VehicleAppearance` then says what each material looks like on one vehicle (paint colour and
finish, window tint, light state, tyre shade, dirt). :func:`albedo` maps prior texels + materials +
appearance to linear RGB; the renderer evaluates it only at visible pixels and
:func:`recolour_atlas` applies it to the whole atlas (the same function, for export or inspection).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.types import PART_NAMES

PAINT, GLASS, HEADLIGHT, TAILLIGHT, TYRE, RIM, TRIM, PLATE = range(8)
MATERIAL_NAMES = ("paint", "glass", "headlight", "taillight", "tyre", "rim", "trim", "plate")

MATERIAL_FROM_NAME = {"paint": PAINT, "glass": GLASS, "headlight": HEADLIGHT, "taillight": TAILLIGHT, "tyre": TYRE,
                      "rim": RIM, "trim": TRIM, "grille": TRIM, "chassis": TRIM, "plate": PLATE}
"""Material classes of the vehicle model's per-face prior materials (``template.MATERIAL_NAMES``)."""

_PID = {n: i for i, n in enumerate(PART_NAMES)}

# Typical car paint colours (sRGB) and how often they occur (white, black, grey and silver dominate).
_PAINTS = np.array([
    (235, 235, 232), (20, 20, 22), (120, 122, 126), (185, 188, 192), (150, 20, 24), (25, 45, 110),
    (60, 70, 60), (170, 150, 110), (200, 90, 20), (230, 200, 40), (90, 20, 40), (40, 110, 160),
    (80, 50, 35), (245, 245, 245), (10, 30, 60), (100, 140, 80),
], dtype=np.float64)
_PAINT_P = np.array([20, 18, 14, 14, 6, 6, 2, 3, 2, 1, 2, 3, 2, 4, 2, 1], dtype=np.float64)
_PAINT_P /= _PAINT_P.sum()


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=np.float32) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


_LUT_N = 16384
_t = np.arange(_LUT_N, dtype=np.float64) / (_LUT_N - 1)
_SRGB_LUT = np.round(255.0 * np.where(_t <= 0.0031308, 12.92 * _t, 1.055 * np.power(_t, 1 / 2.4) - 0.055)
                     ).astype(np.uint8)
del _t


def linear_to_srgb_u8(x: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> 8-bit sRGB (table with 16384 entries: exact to within one code at the dark end)."""
    idx = np.clip(np.asarray(x, np.float32) * np.float32(_LUT_N - 1) + np.float32(0.5), 0, _LUT_N - 1)
    return _SRGB_LUT[idx.astype(np.int32)]


@dataclass(frozen=True)
class VehicleAppearance:
    """How one vehicle looks (all colours linear RGB in [0, 1])."""

    paint: tuple[float, float, float]
    metallic: float
    """0 matte/solid .. 1 metallic flake (stronger, tighter reflections)."""
    gloss: float
    """0 dull .. 1 freshly polished (specular strength)."""
    glass_tint: tuple[float, float, float]
    headlights_on: bool
    brake_lights_on: bool
    tyre_shade: float
    """Tyre albedo, 0.02 (new black) .. 0.08 (worn grey)."""
    rim: tuple[float, float, float]
    dirt: float
    """0 clean .. 1 muddy (brown, concentrated on the lower body)."""

    def to_json(self) -> dict:
        return {"paint_linear_rgb": [round(float(c), 6) for c in self.paint], "metallic": round(self.metallic, 6),
                "gloss": round(self.gloss, 6), "glass_tint_linear_rgb": [round(float(c), 6) for c in self.glass_tint],
                "headlights_on": self.headlights_on, "brake_lights_on": self.brake_lights_on,
                "tyre_shade": round(self.tyre_shade, 6), "rim_linear_rgb": [round(float(c), 6) for c in self.rim],
                "dirt": round(self.dirt, 6)}


def sample_appearance(rng: np.random.Generator, night: bool = False) -> VehicleAppearance:
    base = _PAINTS[rng.choice(len(_PAINTS), p=_PAINT_P)]
    base = np.clip(base * rng.uniform(0.85, 1.12) + rng.normal(0, 6, 3), 0, 255)
    paint = tuple(float(c) for c in srgb_to_linear(base))
    metallic = float(rng.uniform(0.5, 1.0) if rng.random() < 0.55 else rng.uniform(0.0, 0.2))
    gloss = float(rng.uniform(0.2, 1.0))
    t = rng.uniform(0.015, 0.08)
    tint = (t * rng.uniform(0.8, 1.0), t * rng.uniform(0.85, 1.05), t * rng.uniform(0.9, 1.2))
    g = rng.uniform(0.25, 0.6)
    rim = (g, g, g * rng.uniform(0.95, 1.05)) if rng.random() < 0.8 else (0.03, 0.03, 0.03)
    return VehicleAppearance(
        paint=paint, metallic=metallic, gloss=gloss, glass_tint=tuple(float(c) for c in tint),
        headlights_on=bool(night or rng.random() < 0.25), brake_lights_on=bool(rng.random() < 0.3),
        tyre_shade=float(rng.uniform(0.02, 0.08)), rim=tuple(float(c) for c in rim),
        dirt=float(rng.uniform(0.0, 0.7) ** 2))


def _luma(rgb_u8: np.ndarray) -> np.ndarray:
    c = rgb_u8.astype(np.float32) / 255.0
    return 0.299 * c[..., 0] + 0.587 * c[..., 1] + 0.114 * c[..., 2]


def material_atlas(prior_atlas: np.ndarray, atlas_part: np.ndarray) -> np.ndarray:
    """(H, W) uint8 material per texel (PAINT .. PLATE) from the part and prior colour of the texel."""
    prior = np.asarray(prior_atlas)
    part = np.asarray(atlas_part)
    y = _luma(prior)
    r, g, b = (prior[..., i].astype(np.float32) for i in range(3))
    mat = np.full(part.shape, PAINT, np.uint8)
    glass_parts = np.isin(part, [_PID["front_windshield"], _PID["rear_windshield"]])
    mat[glass_parts] = GLASS
    side = np.isin(part, [_PID[n] for n in ("left_doors", "right_doors", "left_rear_quarter",
                                             "right_rear_quarter", "roof", "trunk")])
    dark = y < 0.2
    mat[side & dark & (b >= r - 5)] = GLASS
    wheels = np.isin(part, [_PID[n] for n in PART_NAMES if n.startswith("wheel")])
    mat[wheels] = np.where(y[wheels] < 0.22, TYRE, RIM)
    mat[part == _PID["chassis"]] = TRIM
    front = part == _PID["front_face"]
    mat[front & (y > 0.75)] = HEADLIGHT
    mat[front & (y < 0.15)] = TRIM
    rear = part == _PID["rear_face"]
    mat[rear & (r > 1.6 * g) & (r > 80)] = TAILLIGHT
    mat[rear & (y < 0.15)] = TRIM
    mat[rear & (y > 0.85)] = PLATE
    return mat


def paint_detail(prior_atlas: np.ndarray, materials: np.ndarray) -> np.ndarray:
    """(H, W) float32 multiplicative detail of the prior atlas relative to its median paint luma."""
    y = _luma(np.asarray(prior_atlas))
    paint = materials == PAINT
    ref = float(np.median(y[paint])) if paint.any() else 0.5
    return np.clip(y / max(ref, 1e-3), 0.4, 1.4).astype(np.float32)


def albedo(prior_lin: np.ndarray, materials: np.ndarray, detail: np.ndarray, height01: np.ndarray,
           app: VehicleAppearance) -> tuple[np.ndarray, np.ndarray]:
    """Linear RGB albedo (N, 3) and emission (N, 3) of N texels of one vehicle.

    ``prior_lin`` (N, 3) linear prior colour, ``materials`` (N,) uint8, ``detail`` (N,) paint detail,
    ``height01`` (N,) height of the surface point over the vehicle height in [0, 1] (dirt).
    """
    return albedo_many(prior_lin, materials, detail, height01, np.zeros(len(materials), np.intp), [app])


def albedo_many(prior_lin: np.ndarray, materials: np.ndarray, detail: np.ndarray, height01: np.ndarray,
                vehicle: np.ndarray, apps: list[VehicleAppearance]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`albedo` of texels of several vehicles at once: texel i belongs to ``apps[vehicle[i]]``."""
    n = len(materials)
    out = np.empty((n, 3), np.float32)
    emit = np.zeros((n, 3), np.float32)
    f32 = lambda key: np.array([key(a) for a in apps], np.float32)
    m = materials
    sel = np.flatnonzero(m == PAINT)
    out[sel] = f32(lambda a: a.paint)[vehicle[sel]] * detail[sel, None]
    sel = np.flatnonzero(m == GLASS)
    out[sel] = f32(lambda a: a.glass_tint)[vehicle[sel]]
    sel = np.flatnonzero(m == HEADLIGHT)
    out[sel] = np.clip(prior_lin[sel] * 0.9, 0, 1)
    on = np.array([a.headlights_on for a in apps], bool)
    emit[sel[on[vehicle[sel]]]] = (2.5, 2.4, 2.1)
    sel = np.flatnonzero(m == TAILLIGHT)
    out[sel] = (0.35, 0.02, 0.02)
    on = np.array([a.brake_lights_on for a in apps], bool)
    emit[sel[on[vehicle[sel]]]] = (2.2, 0.05, 0.03)
    sel = np.flatnonzero(m == TYRE)
    out[sel] = f32(lambda a: a.tyre_shade)[vehicle[sel], None]
    sel = np.flatnonzero(m == RIM)
    out[sel] = f32(lambda a: a.rim)[vehicle[sel]]
    sel = np.flatnonzero(m == TRIM)
    out[sel] = prior_lin[sel] * 0.6 + 0.008
    sel = np.flatnonzero(m == PLATE)
    out[sel] = prior_lin[sel]
    dirt = f32(lambda a: a.dirt)
    if (dirt > 0).any():
        w = (dirt[vehicle] * np.clip(1.2 - 1.8 * np.asarray(height01, np.float32), 0.0, 1.0))[:, None]
        mud = np.array([0.09, 0.07, 0.045], np.float32)
        out *= 1 - w
        out += mud * w
    return out, emit


def recolour_atlas(prior_atlas: np.ndarray, atlas_part: np.ndarray, app: VehicleAppearance) -> np.ndarray:
    """(H, W, 3) uint8 sRGB atlas of one vehicle (dirt at mid height; the renderer uses true height)."""
    mats = material_atlas(prior_atlas, atlas_part)
    det = paint_detail(prior_atlas, mats)
    lin = srgb_to_linear(prior_atlas).reshape(-1, 3)
    a, e = albedo(lin, mats.reshape(-1), det.reshape(-1), np.full(mats.size, 0.3, np.float32), app)
    return linear_to_srgb_u8(np.clip(a + e, 0, 1)).reshape(prior_atlas.shape)


@dataclass(frozen=True)
class VehicleFrameInfo:
    """Per-vehicle geometry the surface detail is placed by (vehicle frame: x forward, y left, z up,
    metres; arrays have one row per vehicle of the scene)."""

    lo: np.ndarray
    """(n, 3) bounding-box minimum of the mesh."""
    hi: np.ndarray
    """(n, 3) bounding-box maximum."""
    doors: np.ndarray
    """(n, 3) door span along x (min, max) and the beltline height (lowest side-glass z)."""
    wheels: np.ndarray
    """(n, 4, 3) per wheel part (PART_NAMES order) the hub centre x, z and the tyre radius."""
    plate: np.ndarray
    """(n, 2) lowest and highest z of the number-plate faces (both plates)."""
    quarter_glass: np.ndarray
    """(n, 2) x span (min, max) of the rear-quarter side glass."""
    charts: np.ndarray
    """(18, 4) atlas UV box (u min, u max, v min, v max) of each part's chart (template topology)."""


def _variant(app: VehicleAppearance, k: int) -> float:
    """A fixed pseudo-random number in [0, 1) per vehicle look and key ``k``, from the appearance
    itself: styling choices (bumper finish, rim design) need no extra random draws, so adding them
    leaves every scene's layout and colours as they were."""
    h = np.sin(np.float64(app.paint[0] * 12.9898 + app.paint[1] * 78.233 + app.tyre_shade * 3743.1
                          + app.gloss * 311.7 + k * 17.17)) * 43758.5453
    return float(h - np.floor(h))


def surface_detail(albedo: np.ndarray, emit: np.ndarray, spec: np.ndarray, materials: np.ndarray,
                   part: np.ndarray, pos: np.ndarray, vehicle: np.ndarray, info: VehicleFrameInfo,
                   apps: list[VehicleAppearance], uv: np.ndarray | None = None) -> None:
    """Painted-on detail of real cars that the template's coarse faces and atlas lack, placed by the
    vehicle-frame position ``pos`` (N, 3) of each shaded point (in place on ``albedo`` (N, 3),
    ``emit`` (N, 3) and the specular weight ``spec`` (N,)): panel gaps and door handles, bumpers
    (painted or black plastic), a number plate with characters, grille slats, headlight housings,
    rim spokes and tyre sidewalls, the B-pillar, the A- and C-pillars (body colour) framing the
    windscreens and the black ceramic band at the glass edges. Only colours and ``materials`` (in
    place: pillars become paint) change; labels follow the geometry.

    ``materials`` (N,) uint8 material, ``part`` (N,) part index, ``vehicle`` (N,) vehicle of each point,
    ``uv`` (N, 2) atlas UV (placement inside a part's chart; pillars and bands are skipped without it).

    The stages below run in this order (a later one paints over an earlier one), each in place on the
    same (N,) points.
    """
    x, z = pos[:, 0], pos[:, 2]
    v = vehicle
    face = (part == _PID["front_face"]) | (part == _PID["rear_face"])
    paint = materials == PAINT
    zt = np.array([0.42 + 0.14 * _variant(a, 2) for a in apps], np.float32)[v]  # bumper top, (N,)
    black_bumper = np.array([_variant(a, 1) < 0.4 for a in apps], bool)
    _bumpers(albedo, spec, materials, face, paint, z, zt, black_bumper[v])
    side = np.isin(part, (_PID["left_doors"], _PID["right_doors"]))
    d0, d1 = info.doors[v, 0], info.doors[v, 1]
    t = (x - d0) / np.maximum(d1 - d0, np.float32(0.5))  # position along the doors, (N,)
    _side_panels(albedo, spec, materials, part, face, paint, side, t, z, info.doors[v, 2])
    paint_rgb = np.array([a.paint for a in apps], np.float32)
    if uv is not None:
        _windscreen_pillars(albedo, materials, part, uv, v, info.charts, paint_rgb)
        _c_pillars(albedo, materials, part, x, v, info.quarter_glass, paint_rgb)
    _plates(albedo, materials, pos, v, info.plate, paint_rgb)
    _grilles(albedo, materials, face, z, zt)
    _lamps(albedo, spec, materials, pos, v, info)
    rim_spokes = np.array([5 + int(_variant(a, 3) * 4) for a in apps], np.float32)
    _wheels(albedo, spec, materials, part, x, z, v, info.wheels, rim_spokes)


def _bumpers(albedo: np.ndarray, spec: np.ndarray, materials: np.ndarray, face: np.ndarray, paint: np.ndarray,
             z: np.ndarray, zt: np.ndarray, black: np.ndarray) -> None:
    """Bumpers (in place): black plastic below the bumper top ``zt`` (N,) on the points whose car has
    ``black`` (N,) bumpers, a shut line along that top. ``face`` (N,) front/rear face points,
    ``paint`` (N,) painted points, ``z`` (N,) height."""
    f32 = np.float32
    fb = np.flatnonzero(face & (paint | (materials == TRIM)) & (z < zt))
    if len(fb):
        blk = fb[black[fb]]
        albedo[blk] = albedo[blk] * f32(0.15) + f32(0.025)
        spec[blk] *= f32(0.3)
    seam = np.flatnonzero(face & paint & (np.abs(z - zt) < f32(0.012)))
    albedo[seam] *= f32(0.25)


def _side_panels(albedo: np.ndarray, spec: np.ndarray, materials: np.ndarray, part: np.ndarray,
                 face: np.ndarray, paint: np.ndarray, side: np.ndarray, t: np.ndarray, z: np.ndarray,
                 belt: np.ndarray) -> None:
    """Side panels (in place): door shut lines and handles at fractions of the door span ``t`` (N,)
    below the beltline ``belt`` (N,), a dark sill, the black B-pillar between the side windows.
    ``side`` (N,) door-part points; ``face``, ``paint``, ``z`` as :func:`_bumpers`."""
    f32 = np.float32
    sp = np.flatnonzero(side & paint)
    if len(sp):
        ts, zs = t[sp], z[sp]
        gap = (np.abs(ts - 0.01) < 0.006) | (np.abs(ts - 0.5) < 0.006) | (np.abs(ts - 0.99) < 0.006)
        handle = ((np.abs(ts - 0.3) < 0.035) | (np.abs(ts - 0.8) < 0.035)) & \
            (np.abs(zs - (belt[sp] - 0.1)) < 0.018)
        albedo[sp[gap]] *= f32(0.3)
        albedo[sp[handle]] = albedo[sp[handle]] * f32(0.5) + f32(0.01)
    sill = np.flatnonzero(~face & (paint | (materials == TRIM)) & (z < f32(0.3)) & (part != _PID["chassis"]))
    albedo[sill] *= f32(0.55)
    # B-pillar: black trim between the front and rear side windows.
    bp = np.flatnonzero(side & (materials == GLASS) & (np.abs(t - 0.5) < 0.035))
    albedo[bp] = f32(0.02)
    spec[bp] *= f32(0.5)


def _windscreen_pillars(albedo: np.ndarray, materials: np.ndarray, part: np.ndarray, uv: np.ndarray,
                        v: np.ndarray, charts: np.ndarray, paint_rgb: np.ndarray) -> None:
    """Windscreens (in place): body-coloured pillars at the sides (their ``materials`` become paint), a
    black ceramic band along the edges. The charts (``charts`` (18, 4) UV boxes) map across the car to
    u and along it to v; ``uv`` (N, 2) atlas UV, ``v`` (N,) vehicle, ``paint_rgb`` (n, 3) per vehicle."""
    f32 = np.float32
    for name, pillar, top, bottom in (("front_windshield", 0.06, 0.95, 0.05), ("rear_windshield", 0.1, 0.05, 0.93)):
        pid = _PID[name]
        g = np.flatnonzero((part == pid) & (materials == GLASS))
        if not len(g):
            continue
        u0, u1, v0, v1 = charts[pid]
        a = (uv[g, 0] - u0) / max(u1 - u0, 1e-6)
        b = (uv[g, 1] - v0) / max(v1 - v0, 1e-6)
        edge = np.minimum(a, 1 - a)
        pil = edge < pillar
        band = ~pil & ((edge < pillar + 0.035) | (b < min(top, bottom)) | (b > max(top, bottom)))
        albedo[g[pil]] = paint_rgb[v[g[pil]]]
        materials[g[pil]] = PAINT
        albedo[g[band]] = f32(0.012)


def _c_pillars(albedo: np.ndarray, materials: np.ndarray, part: np.ndarray, x: np.ndarray, v: np.ndarray,
               quarter_glass: np.ndarray, paint_rgb: np.ndarray) -> None:
    """Rear side glass (in place): its rear half is the body-coloured C-pillar on most cars (``materials``
    become paint). ``x`` (N,) position along the car, ``quarter_glass`` (n, 2) the glass's x span."""
    q = np.flatnonzero(np.isin(part, (_PID["left_rear_quarter"], _PID["right_rear_quarter"])) & (materials == GLASS))
    if len(q):
        q0, q1 = quarter_glass[v[q], 0], quarter_glass[v[q], 1]
        cp = x[q] < q0 + np.float32(0.55) * (q1 - q0)
        albedo[q[cp]] = paint_rgb[v[q[cp]]]
        materials[q[cp]] = PAINT


def _plates(albedo: np.ndarray, materials: np.ndarray, pos: np.ndarray, v: np.ndarray, plate: np.ndarray,
            paint_rgb: np.ndarray) -> None:
    """Number plates (in place): white with dark characters. A real plate is about 0.5 x 0.11 m: the
    rest of the template's plate patch is the body-coloured recess around it. ``pos`` (N, 3) vehicle
    frame, ``plate`` (n, 2) the plate faces' z span, ``paint_rgb`` (n, 3)."""
    f32 = np.float32
    pl = np.flatnonzero(materials == PLATE)
    if len(pl):
        zc = (plate[v[pl], 0] + plate[v[pl], 1]) / 2
        zl, yl = pos[pl, 2] - zc, np.abs(pos[pl, 1])
        on = (np.abs(zl) < f32(0.06)) & (yl < f32(0.26))
        cell = (yl / f32(0.05)) % f32(1.0)
        chars = on & (np.abs(zl) < f32(0.035)) & (yl < f32(0.22)) & ((cell < 0.25) | ((cell > 0.5) & (cell < 0.7)))
        albedo[pl] = paint_rgb[v[pl]] * f32(0.8)
        albedo[pl[on]] = f32(0.6)
        albedo[pl[chars]] = f32(0.02)


def _grilles(albedo: np.ndarray, materials: np.ndarray, face: np.ndarray, z: np.ndarray, zt: np.ndarray) -> None:
    """Grilles (in place): dark slats on the front/rear trim above the bumper top ``zt`` (N,)."""
    f32 = np.float32
    gr = np.flatnonzero(face & (materials == TRIM) & (z >= zt))
    if len(gr):
        slat = (z[gr] % f32(0.035)) < f32(0.012)
        albedo[gr] = f32(0.015)
        albedo[gr[slat]] = f32(0.09)


def _lamps(albedo: np.ndarray, spec: np.ndarray, materials: np.ndarray, pos: np.ndarray, v: np.ndarray,
           info: VehicleFrameInfo) -> None:
    """Headlights (in place): a clear housing over a chrome reflector (mostly reflection, not a white
    patch); tail lights: lens ribs. ``pos`` (N, 3) vehicle frame, ``v`` (N,) vehicle."""
    f32 = np.float32
    hl = np.flatnonzero(materials == HEADLIGHT)
    if len(hl):
        # Housing: dark behind clear glass (its look is the reflection); the lamp's reflector is a
        # bright bowl at the outboard end of each light.
        hw = (info.hi[v[hl], 1] - info.lo[v[hl], 1]) / 2
        albedo[hl] = albedo[hl] * f32(0.25) + f32(0.02)
        spec[hl] = f32(1.0)
        lamp = np.abs(np.abs(pos[hl, 1]) - (hw - f32(0.22))) < f32(0.09)
        albedo[hl[lamp]] = f32(0.55)
    tl = np.flatnonzero(materials == TAILLIGHT)
    if len(tl):  # lens ribs
        rib = (pos[tl, 2] % f32(0.05)) < f32(0.015)
        albedo[tl[rib]] *= f32(0.6)
        spec[tl] = f32(0.8)


def _wheels(albedo: np.ndarray, spec: np.ndarray, materials: np.ndarray, part: np.ndarray, x: np.ndarray,
            z: np.ndarray, v: np.ndarray, wheels: np.ndarray, rim_spokes: np.ndarray) -> None:
    """Wheels (in place): spokes of the rim (dark gaps show the brake), the tyre sidewall ring.
    ``wheels`` (n, 4, 3) hub x, z and tyre radius per wheel part; ``rim_spokes`` (n,) spokes per car."""
    f32 = np.float32
    wheel = np.flatnonzero(part >= _PID["wheel_front_left"])
    if len(wheel):
        k = part[wheel] - _PID["wheel_front_left"]
        c = wheels[v[wheel], k]
        dx, dz = x[wheel] - c[:, 0], z[wheel] - c[:, 1]
        r = np.sqrt(dx * dx + dz * dz) / np.maximum(c[:, 2], f32(0.1))
        ang = np.arctan2(dz, dx)
        m = materials[wheel]
        rim = m == RIM
        gaps = rim & (r > 0.3) & (r < 0.9) & (np.cos(ang * rim_spokes[v[wheel]]) < -0.2)
        albedo[wheel[gaps]] = f32(0.02)
        hub = rim & (r < 0.18)
        albedo[wheel[hub]] *= f32(0.6)
        tyre = m == TYRE
        wall = tyre & (r > 0.62) & (r < 0.7)
        albedo[wheel[wall]] *= f32(1.6)
        spec[wheel[tyre]] *= f32(0.3)
