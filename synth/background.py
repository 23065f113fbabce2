"""Procedural street surroundings: ground (road, markings, parking, sidewalks, verges), buildings with
windows, trees and poles, the sky, and their shading. No third-party images are used.

Geometry is built in the world frame as triangles carrying a material and a base colour; the ground
is one large quad whose look is decided per pixel from the world (x, y) of the hit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from synth.layout import Road

GROUND, FACADE, ROOF, TRUNK, CROWN, POLE = range(6)


@dataclass
class Background:
    vertices: np.ndarray
    """(V, 3) float64 world frame."""
    faces: np.ndarray
    """(F, 3) int64."""
    material: np.ndarray
    """(F,) uint8 material id (GROUND .. POLE)."""
    colour: np.ndarray
    """(F, 3) float32 linear base colour."""
    param: np.ndarray
    """(F, 4) float32 per-object parameters (facade: floor height, window pitch, window fill, seed)."""


@dataclass(frozen=True)
class Environment:
    sun_dir_world: tuple[float, float, float]
    """Unit vector towards the sun."""
    sun_rgb: tuple[float, float, float]
    sky_zenith: tuple[float, float, float]
    sky_horizon: tuple[float, float, float]
    ambient: float
    exposure: float
    cloudiness: float
    asphalt: tuple[float, float, float]
    wetness: float
    night: bool

    def to_json(self) -> dict:
        r = lambda t: [round(float(c), 6) for c in t]
        return {"sun_dir_world": r(self.sun_dir_world), "sun_rgb": r(self.sun_rgb), "sky_zenith": r(self.sky_zenith),
                "sky_horizon": r(self.sky_horizon), "ambient": round(self.ambient, 6),
                "exposure": round(self.exposure, 6), "cloudiness": round(self.cloudiness, 6),
                "asphalt": r(self.asphalt), "wetness": round(self.wetness, 6), "night": self.night}


def sample_environment(rng: np.random.Generator) -> Environment:
    night = bool(rng.random() < 0.08)
    elev = np.radians(rng.uniform(8, 70)) if not night else np.radians(rng.uniform(20, 60))
    az = rng.uniform(0, 2 * np.pi)
    sun = (np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev))
    overcast = float(rng.uniform(0, 1) ** 1.5)
    warm = rng.uniform(0, 1) * (1.0 - np.sin(elev))
    sun_rgb = np.array([1.0, 0.95 - 0.15 * warm, 0.88 - 0.35 * warm]) * (3.2 * (1 - 0.85 * overcast))
    zen = np.array([0.12, 0.25, 0.6]) * (1 - overcast) + np.array([0.45, 0.47, 0.5]) * overcast
    hor = np.array([0.55, 0.65, 0.8]) * (1 - overcast) + np.array([0.7, 0.7, 0.72]) * overcast
    amb = float(rng.uniform(0.5, 0.9) * (1 + 0.6 * overcast))
    if night:
        sun_rgb = sun_rgb * 0.04
        zen, hor = zen * 0.02, hor * 0.04 + np.array([0.02, 0.015, 0.005])
        amb *= 0.2  # street lighting
    g = rng.uniform(0.035, 0.09)
    asphalt = (g, g * rng.uniform(0.97, 1.02), g * rng.uniform(0.98, 1.06))
    return Environment(sun_dir_world=tuple(float(v) for v in sun), sun_rgb=tuple(float(v) for v in sun_rgb),
                       sky_zenith=tuple(float(v) for v in zen), sky_horizon=tuple(float(v) for v in hor),
                       ambient=amb, exposure=float(rng.uniform(0.7, 1.4) * (6.0 if night else 1.0)),
                       cloudiness=overcast, asphalt=tuple(float(v) for v in asphalt),
                       wetness=float(rng.uniform(0, 1) ** 4), night=night)


class _Builder:
    def __init__(self):
        self.v, self.f, self.m, self.c, self.p = [], [], [], [], []
        self.n = 0

    def add(self, verts, faces, material, colour, param=(0, 0, 0, 0)):
        verts = np.asarray(verts, np.float64)
        faces = np.asarray(faces, np.int64)
        self.v.append(verts)
        self.f.append(faces + self.n)
        self.n += len(verts)
        self.m.append(np.full(len(faces), material, np.uint8))
        self.c.append(np.tile(np.asarray(colour, np.float32), (len(faces), 1)))
        self.p.append(np.tile(np.asarray(param, np.float32), (len(faces), 1)))

    def box(self, lo, hi, material, colour, param=(0, 0, 0, 0), top_material=None):
        x0, y0, z0 = lo
        x1, y1, z1 = hi
        v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                      [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])
        sides = np.array([[0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
        top = np.array([[4, 5, 6], [4, 6, 7]])
        self.add(v, sides, material, colour, param)
        self.add(v, top, material if top_material is None else top_material, colour, param)

    def blob(self, centre, radius, material, colour, rng, squash=1.0):
        """Low-poly irregular sphere (an icosahedron subdivided once, jittered)."""
        t = (1 + 5 ** 0.5) / 2
        v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
                      [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
        f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                      [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                      [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        v *= rng.uniform(0.8, 1.15, (len(v), 1))
        v[:, 2] *= squash
        self.add(centre + radius * v, f, material, colour)

    def build(self) -> Background:
        return Background(np.concatenate(self.v), np.concatenate(self.f), np.concatenate(self.m),
                          np.concatenate(self.c), np.concatenate(self.p))


def _facade_colour(rng):
    pal = np.array([[0.55, 0.5, 0.45], [0.35, 0.3, 0.28], [0.6, 0.58, 0.55], [0.45, 0.25, 0.18],
                    [0.3, 0.32, 0.35], [0.7, 0.65, 0.5], [0.5, 0.52, 0.5], [0.25, 0.2, 0.18]])
    return pal[rng.integers(len(pal))] * rng.uniform(0.5, 1.1) * 0.6


def build_background(rng: np.random.Generator, road: Road, x_min: float, x_max: float) -> Background:
    """Buildings, trees and poles along both sides of the road between x_min and x_max."""
    b = _Builder()
    far = 2000.0
    b.add([[x_min - 50, -far, 0], [far, -far, 0], [far, far, 0], [x_min - 50, far, 0]], [[0, 1, 2], [0, 2, 3]],
          GROUND, (1, 1, 1))
    for side in (-1, 1):
        kerb = road.y_right_edge if side < 0 else road.y_left_edge
        front = kerb + side * (road.sidewalk + road.building_setback)
        x = x_min - rng.uniform(0, 10)
        while x < x_max:
            w = rng.uniform(6, 28)
            if road.cross_x is not None and x + w > road.cross_x - road.cross_half_width - road.sidewalk \
                    and x < road.cross_x + road.cross_half_width + road.sidewalk:
                x = road.cross_x + road.cross_half_width + road.sidewalk + rng.uniform(0, 4)
                continue
            if rng.random() < 0.12:  # gap (alley, lot)
                x += w
                continue
            h = rng.uniform(5, 35) if rng.random() < 0.8 else rng.uniform(3, 8)
            depth = rng.uniform(8, 20)
            inset = rng.uniform(0, 3)
            y0 = front + side * inset
            y1 = y0 + side * depth
            param = (rng.uniform(2.8, 3.8), rng.uniform(1.8, 4.0), rng.uniform(0.3, 0.75), rng.uniform(0, 1000))
            b.box([x, min(y0, y1), 0], [x + w, max(y0, y1), h], FACADE, _facade_colour(rng), param, ROOF)
            x += w + rng.uniform(0, 1.5)
        # Trees and poles on the sidewalk.
        ys = kerb + side * rng.uniform(0.6, max(0.7, road.sidewalk - 0.4))
        x = x_min + rng.uniform(0, 15)
        spacing = rng.uniform(8, 25)
        trees = rng.random() < 0.7
        while x < x_max and trees:
            if road.cross_x is None or abs(x - road.cross_x) > road.cross_half_width + road.sidewalk + 1:
                th = rng.uniform(1.8, 3.5)
                b.box([x - 0.15, ys - 0.15, 0], [x + 0.15, ys + 0.15, th + 0.5], TRUNK,
                      np.array([0.09, 0.06, 0.04]) * rng.uniform(0.7, 1.2))
                g = np.array([0.05, 0.12, 0.03]) * rng.uniform(0.6, 1.5)
                r = rng.uniform(1.3, 3.0)
                b.blob(np.array([x, ys, th + r * 0.8]), r, CROWN, g, rng, squash=rng.uniform(0.8, 1.3))
            x += spacing * rng.uniform(0.7, 1.3)
        if rng.random() < 0.6:
            x = x_min + rng.uniform(0, 30)
            while x < x_max:
                yp = kerb + side * 0.4
                b.box([x - 0.08, yp - 0.08, 0], [x + 0.08, yp + 0.08, rng.uniform(6, 9)], POLE, (0.2, 0.2, 0.21))
                x += rng.uniform(25, 45)
    if road.cross_x is not None and road.stop_line_x is not None and rng.random() < 0.8:
        # Traffic light pole at the corner.
        xp, yp = road.stop_line_x - 0.5, road.y_right_edge - 0.6
        b.box([xp - 0.1, yp - 0.1, 0], [xp + 0.1, yp + 0.1, 5.5], POLE, (0.05, 0.05, 0.05))
        b.box([xp - 0.2, yp - 0.2, 4.3], [xp + 0.2, yp + 0.2, 5.4], POLE, (0.03, 0.03, 0.03))
    return b.build()


# ----------------------------------------------------------------------------------------------
# Shading helpers
# ----------------------------------------------------------------------------------------------

_NOISE = None


def noise_tile() -> np.ndarray:
    """(256, 256) float32 tileable smooth value noise in [0, 1] (fixed, seed-independent)."""
    global _NOISE
    if _NOISE is None:
        import cv2

        rng = np.random.default_rng(12345)
        acc = np.zeros((256, 256), np.float32)
        amp, tot = 1.0, 0.0
        for cells in (8, 16, 32, 64, 128):
            base = rng.random((cells, cells)).astype(np.float32)
            up = cv2.resize(np.tile(base, (3, 3)), (768, 768), interpolation=cv2.INTER_CUBIC)[256:512, 256:512]
            acc += amp * up
            tot += amp
            amp *= 0.6
        acc /= tot
        acc = (acc - acc.min()) / (acc.max() - acc.min())
        _NOISE = acc
    return _NOISE


def sample_noise(x: np.ndarray, y: np.ndarray, scale: float) -> np.ndarray:
    n = noise_tile().reshape(-1)
    i = np.floor(y * np.float32(scale)).astype(np.int32) & 255
    j = np.floor(x * np.float32(scale)).astype(np.int32) & 255
    i <<= 8
    i |= j
    return n[i]


def _pow2k(x: np.ndarray, k: int) -> np.ndarray:
    """x ** (2 ** k) by repeated squaring (np.power with a scalar exponent is a slow generic pow)."""
    for _ in range(k):
        x = x * x
    return x


def sky_colour(env: Environment, dirs_world: np.ndarray) -> np.ndarray:
    """(N, 3) linear sky radiance for unit world directions (N, 3)."""
    dirs_world = np.asarray(dirs_world, np.float32)
    z = np.clip(dirs_world[:, 2], -1, 1)
    t = np.sqrt(np.clip(z, 0, 1))
    zen, hor = np.asarray(env.sky_zenith, np.float32), np.asarray(env.sky_horizon, np.float32)
    col = hor[None] + (zen - hor)[None] * t[:, None]
    sun = np.asarray(env.sun_dir_world, np.float32)
    cosang = dirs_world @ sun
    # The glow is below 1e-5 for cos < 0.3 (the lobes are cos^8 and cos^64): skip those directions.
    near = np.flatnonzero(cosang > 0.3)
    if len(near):
        c = np.minimum(cosang[near], 1)
        c8 = _pow2k(c, 3)
        glow = _pow2k(c8, 3) * 2.0 + c8 * np.float32(0.15)
        col[near] += glow[:, None] * (np.asarray(env.sun_rgb, np.float32) * np.float32(0.3))[None]
    if env.cloudiness > 0.05:
        safe = np.maximum(z, np.float32(0.03))
        u, v = dirs_world[:, 0] / safe, dirs_world[:, 1] / safe
        c = sample_noise(u * 40, v * 40, 1.0)
        c = np.clip((c - np.float32(1 - env.cloudiness)) * 3, 0, 1)[:, None]
        col += c * ((hor[None] * 1.1 + 0.05) - col)
    below = z < 0
    col[below] = hor * 0.6
    return col


def ground_albedo(env: Environment, road: Road, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear albedo (N, 3) and specular weight (N,) of the ground at world (x, y)."""
    x = np.asarray(x, np.float32)
    y = np.asarray(y, np.float32)
    n = len(x)
    lw = road.lane_width
    asph = np.asarray(env.asphalt, np.float32)
    nz = sample_noise(x, y, 6.0)
    on_main = (y >= road.y_right_edge) & (y <= road.y_left_edge)
    on_cross = np.zeros(n, bool) if road.cross_x is None else np.abs(x - road.cross_x) <= road.cross_half_width
    on_road = on_main | on_cross
    walk = ((y < road.y_right_edge) & (y >= road.y_right_edge - road.sidewalk)) | \
        ((y > road.y_left_edge) & (y <= road.y_left_edge + road.sidewalk))
    walk &= ~on_road
    alb = np.empty((n, 3), np.float32)
    spec = np.zeros(n, np.float32)
    gi = np.flatnonzero(~(on_road | walk))  # verge (grass / dirt)
    alb[gi] = np.array([0.08, 0.1, 0.05], np.float32) * (0.6 + 0.8 * nz[gi])[:, None]
    wi = np.flatnonzero(walk)
    if len(wi):
        xw, yw = x[wi], y[wi]
        shade = 0.8 + 0.3 * nz[wi]
        # Paving joints on the sidewalk.
        shade[(np.abs((xw % 1.5) - 0.75) > 0.72) | (np.abs((yw % 1.5) - 0.75) > 0.72)] *= 0.7
        alb[wi] = np.array([0.28, 0.27, 0.25], np.float32) * shade[:, None]
    ri = np.flatnonzero(on_road)
    if not len(ri):
        return alb, spec
    xr, yr = x[ri], y[ri]
    nz_r = nz[ri]
    nz2 = sample_noise(xr + 91.0, yr + 17.0, 0.7)
    alb[ri] = asph[None] * ((0.75 + 0.5 * nz_r) * (0.85 + 0.3 * nz2))[:, None]
    spec[ri] = 0.04 + 0.4 * env.wetness
    # Markings (only on the main road outside the crossing, and stop line / zebra), on road pixels.
    white = np.array([0.7, 0.7, 0.68], np.float32)
    yellow = np.array([0.6, 0.45, 0.08], np.float32)
    on_main_r = on_main[ri]
    mainr = on_main_r & ~on_cross[ri]
    mk_r = np.zeros(len(ri), bool)
    dash = (xr % 9.0) < 3.0
    for k in range(1, road.lanes_ego):
        mk_r |= mainr & (np.abs(yr + k * lw) < 0.075) & dash
    for k in range(1, road.lanes_oncoming):
        mk_r |= mainr & (np.abs(yr - k * lw) < 0.075) & dash
    edge_r = -road.lanes_ego * lw
    edge_l = road.lanes_oncoming * lw
    mk_r |= mainr & (np.abs(yr - edge_r) < 0.08)
    if road.lanes_oncoming:
        mk_r |= mainr & (np.abs(yr - edge_l) < 0.08)
    centre_r = mainr & (np.abs(yr) < 0.1) & (road.lanes_oncoming > 0)
    if road.parking_right > 3:
        mk_r |= mainr & (yr < edge_r) & (np.abs((xr % 2.7) - 1.35) > 1.29)
    if road.parking_left > 3:
        mk_r |= mainr & (yr > edge_l) & (np.abs((xr % 2.7) - 1.35) > 1.29)
    if road.stop_line_x is not None:
        mk_r |= on_main_r & (np.abs(xr - road.stop_line_x) < 0.25) & (yr < 0) & (yr > edge_r)
        zebra_x = road.stop_line_x + 1.0
        mk_r |= on_main_r & (xr > zebra_x) & (xr < zebra_x + 3.0) & ((yr % 1.0) < 0.5)
    wear = nz2 > 0.25
    m = np.flatnonzero(mk_r & wear)
    alb[ri[m]] = white * (0.7 + 0.3 * nz_r[m, None])
    alb[ri[centre_r & wear]] = yellow
    return alb, spec


def environment_colour(env: Environment, dirs_world: np.ndarray, phase: float = 0.0) -> np.ndarray:
    """(N, 3) linear radiance seen along unit world directions (N, 3) by a mirror-like surface in the
    street: the sky above a skyline of buildings and trees (its elevation, 4-35 degrees, and facade
    brightness vary with azimuth; ``phase``, a scalar or (N,), shifts the pattern: one value per vehicle), and the lit
    road below the horizon. Reflections in paint and glass are what make a car read as a car: the
    sharp horizon line across the body and the dark-and-bright banding of the greenhouse, which a
    reflection of the sky gradient alone does not give."""
    d = np.asarray(dirs_world, np.float32)
    col = sky_colour(env, d)
    z = d[:, 2]
    ph = np.asarray(phase, np.float32)
    az = np.arctan2(d[:, 1], d[:, 0]) * np.float32(1 / (2 * np.pi)) + ph
    # Skyline height: coarse value noise over azimuth (about 20 features around the horizon).
    n1 = sample_noise(az * np.float32(256), np.broadcast_to(ph * np.float32(37), z.shape), np.float32(0.08))
    elev = np.float32(0.07) + np.float32(0.55) * n1
    bld = np.flatnonzero((z >= 0) & (z < np.sin(elev)))
    sun = np.asarray(env.sun_rgb, np.float32)
    amb = (np.asarray(env.sky_zenith, np.float32) * 0.6 + np.asarray(env.sky_horizon, np.float32) * 0.4) \
        * np.float32(env.ambient)
    if len(bld):
        # Facades and foliage at street distance: mid-dark, in sun or shade by azimuth, with window rows.
        n2 = sample_noise(az[bld] * np.float32(256) + np.float32(91), z[bld] * np.float32(40), np.float32(1.0))
        lit = np.where(sample_noise(az[bld] * np.float32(256), np.float32(7), np.float32(0.03)) > 0.5,
                       np.float32(0.35), np.float32(0.0))
        alb = np.float32(0.08) + np.float32(0.22) * n2
        win = ((z[bld] * np.float32(60)) % np.float32(1.0)) < np.float32(0.45)
        alb[win] *= np.float32(0.35)
        col[bld] = alb[:, None] * (amb[None] + sun[None] * lit[:, None])
    below = np.flatnonzero(z < 0)
    if len(below):
        road = np.asarray(env.asphalt, np.float32) * (amb + sun * max(env.sun_dir_world[2], 0.0))
        col[below] = road[None] * (np.float32(0.8) + np.float32(0.4) * sample_noise(
            az[below] * np.float32(256), z[below] * np.float32(30), np.float32(1.0)))[:, None]
    return col
