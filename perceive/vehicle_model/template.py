"""Procedural part-labelled vehicle template: one fixed topology, geometry a function of parameters.

The body is a closed quad grid with the topology of a subdivided box (the surface of an
``NX x NY x NZ`` cell grid), triangulated; each of the four wheels is a separate closed cylinder.
Every vehicle produced by :func:`vehicle_vertices` has the **same vertices in the same order and the
same faces** -- only positions change -- which is what the PCA basis (paper eq. 2) needs.

Grid addressing (``i`` along the length, ``j`` across, ``k`` up)::

    i = 0 front face ... i = NX rear face          (columns, front to rear)
    j = 0 right side (y < 0) ... j = NY left side   (s = -1 + 2 j / NY, y = s * half width)
    k = 0 chassis (bottom) ... k = NZ top surface   (rows; k <= KB is the lower body band,
                                                      KB..NZ the greenhouse / shoulder band)

The top surface follows a side-view profile ``P0..P5`` (hood front edge, windshield base, roof
front, roof rear, rear-glass bottom, rear top edge); its column ranges are the top parts::

    [0, a1) hood   [a1, a2) front_windshield   [a2, a4) roof   [a4, a5) rear_windshield
    [a5, NX) trunk (deck for a notchback, tailgate panel below the glass for a hatchback/SUV/van,
    bed cover for a pickup)

The sides are split at columns ``a1`` (front door leading edge) and ``a3`` (rear door trailing
edge): fender ``[0, a1)``, doors ``[a1, a3)`` (side windows and the mirror included), rear quarter
``[a3, NX)``. ``i = 0`` is ``front_face``, ``i = NX`` is ``rear_face``, ``k = 0`` is ``chassis``.
This keeps the paper's three rules (§4): every part is one or more whole components (integral),
exists on all seven types (universal; the merged doors cover 2- and 4-door cars), and looks
distinct (unique).

Resolution (``TemplateConfig``), measured by ``permo template info``:

=========  =====================  ========  ========  ======
preset     grid NX x NY x NZ      vertices  faces     atlas
=========  =====================  ========  ========  ======
DEFAULT    31 x 14 x 13, 24-gon   2336      4652      512
FINE       62 x 28 x 26, 48-gon   8738      17456     1024
=========  =====================  ========  ========  ======

(body ``(NX+1)(NY+1)(NZ+1) - (NX-1)(NY-1)(NZ-1)`` vertices, ``4 (NX NY + NY NZ + NZ NX)``
triangles; each wheel ``3 n + 2`` vertices and ``6 n`` triangles). DEFAULT is sized for fitting
on a CPU (a few thousand vertices: a PCA shape is one (V*3 x r) product, ~0.1 ms); FINE is for
renders that need smoother silhouettes.

Known limitation: behind the rear doors the greenhouse band joins belt points pinned above the
rear arch to a rear-window edge further forward; on steep-pillar shapes (notchbacks, pickups) a
few of those thin faces (mean 9, at most 38 of the 1612 side triangles on the library) flip in
side view, a shallow crease inside the rear quarter (the part labels there stay right).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from core.types import PART_NAMES

PART_INDEX = {name: i for i, name in enumerate(PART_NAMES)}

MATERIAL_NAMES: tuple[str, ...] = (
    "paint", "glass", "tyre", "rim", "headlight", "taillight", "grille", "plate", "chassis", "trim",
)
"""Prior-appearance materials (index = ``Template.face_material`` value)."""
MATERIAL_INDEX = {name: i for i, name in enumerate(MATERIAL_NAMES)}

WHEEL_PARTS = ("wheel_front_left", "wheel_front_right", "wheel_rear_left", "wheel_rear_right")

SHOULDER_M = 0.04
"""Minimum height of the greenhouse/shoulder band (metres): keeps the band's faces non-degenerate
on hood and trunk columns, where the top edge sits at the beltline."""


# --------------------------------------------------------------------------------------------
# Configuration and shape parameters
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TemplateConfig:
    """Resolution of the template. Changing it changes the topology (a basis is tied to one)."""

    n_hood: int = 7
    """Columns (along x) of the hood and front fenders."""
    n_windshield: int = 5
    """Columns of the front windshield."""
    n_roof_front: int = 5
    """Roof columns above the doors (ahead of the rear-door trailing edge)."""
    n_roof_rear: int = 4
    """Roof columns above the rear quarter."""
    n_rear_window: int = 5
    """Columns of the rear windshield."""
    n_trunk: int = 5
    """Columns of the trunk / tailgate / bed cover."""
    n_across: int = 14
    """Cells across the width (NY); must be even so the centre line y = 0 is a grid line."""
    n_lower: int = 9
    """Rows of the lower body band (sill to beltline), KB."""
    n_upper: int = 4
    """Rows of the greenhouse / shoulder band (beltline to the top edge)."""
    n_front_overhang: int = 1
    """Fender columns ahead of the front wheel arch."""
    n_arch: int = 5
    """Columns spanning each wheel arch (its outline is a half polygon on the arch circle)."""
    n_arch_gap: int = 1
    """Rear-quarter columns between the rear door's trailing edge and the rear arch."""
    n_below_arch: int = 4
    """Lower-band rows from the sill to the arch outline (axle height outside the arches)."""
    wheel_segments: int = 24
    """Polygon sides of each wheel."""
    atlas_size: int = 512
    """Texture atlas width = height, texels."""
    gutter_texels: int = 4
    """Empty texels kept around each chart (so bilinear lookups and mip levels do not bleed)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"TemplateConfig.{f.name} must be a positive integer, got {v!r}")
        if self.n_across % 2:
            raise ValueError("TemplateConfig.n_across must be even")
        if self.n_trunk < 2 or self.wheel_segments < 8 or self.n_arch < 3:
            raise ValueError("TemplateConfig is too coarse (need n_trunk >= 2, n_arch >= 3, "
                             "wheel_segments >= 8)")
        if self.n_hood < self.n_front_overhang + self.n_arch + 1:
            raise ValueError("TemplateConfig: n_hood must exceed n_front_overhang + n_arch")
        if self.n_roof_rear + self.n_rear_window + self.n_trunk < self.n_arch_gap + self.n_arch + 1:
            raise ValueError("TemplateConfig: too few rear-quarter columns for the rear arch")
        if not 2 <= self.n_below_arch <= self.n_lower - 2:
            raise ValueError("TemplateConfig: need 2 <= n_below_arch <= n_lower - 2")

    @property
    def nx(self) -> int:
        return (self.n_hood + self.n_windshield + self.n_roof_front + self.n_roof_rear
                + self.n_rear_window + self.n_trunk)

    @property
    def nz(self) -> int:
        return self.n_lower + self.n_upper

    def to_dict(self) -> dict:
        return asdict(self)


DEFAULT = TemplateConfig()
FINE = TemplateConfig(n_hood=14, n_windshield=10, n_roof_front=10, n_roof_rear=8, n_rear_window=10,
                      n_trunk=10, n_across=28, n_lower=18, n_upper=8, n_front_overhang=2, n_arch=10,
                      n_arch_gap=2, n_below_arch=8, wheel_segments=48, atlas_size=1024, gutter_texels=6)
PRESETS = {"default": DEFAULT, "fine": FINE}


@dataclass(frozen=True)
class VehicleParams:
    """Shape parameters of one procedural vehicle. Lengths in metres (vehicle frame), angles in
    degrees. Heights are above the ground (z = 0)."""

    length: float
    """Bumper to bumper (x extent of the body)."""
    width: float
    """Body width without mirrors (y extent)."""
    height: float
    """Roof top above the ground (z extent)."""
    wheelbase: float
    """Front axle to rear axle."""
    front_overhang: float
    """Front bumper to front axle."""
    wheel_radius: float
    """Tyre outer radius."""
    tyre_width: float
    """Tyre section width."""
    wheel_inset: float
    """How far the tyre's outer face sits inside the body side."""
    ground_clearance: float
    """Height of the underbody (chassis plane)."""
    hood_length: float
    """Front bumper to the windshield base (the cowl), along x."""
    hood_front_height: float
    """Height of the hood's leading edge (top of the front face)."""
    cowl_height: float
    """Height of the windshield base."""
    beltline_height: float
    """Height of the side-window sill line."""
    windshield_rake: float
    """Windshield angle above the horizontal."""
    rear_window_rake: float
    """Rear-glass angle above the horizontal (about 90 for a pickup cab or a van's rear doors)."""
    deck_height: float
    """Height of the rear glass's bottom edge."""
    deck_length: float
    """Along x from the rear glass's bottom edge to the rear top edge (notchback deck, pickup bed)."""
    rear_top_height: float
    """Height of the rear face's top edge (deck rear edge, or tailgate panel bottom)."""
    roof_width_ratio: float
    """Roof width / body width (tumblehome)."""
    roof_crown: float
    """Rise of the roof centre line above its side edges."""
    front_slope: float
    """Horizontal setback of the hood leading edge behind the bumper line."""
    rear_slope: float
    """Horizontal setback of the rear top edge ahead of the rear bumper line."""
    nose_round: float
    """Plan-view bulge of the front face centre ahead of its corners."""
    tail_round: float
    """Plan-view bulge of the rear face centre behind its corners."""
    corner_inset: float
    """Plan-view narrowing of the body at the bumper corners."""
    mirror_out: float
    """How far the door mirror sticks out of the side."""

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    def as_array(self) -> np.ndarray:
        return np.array([getattr(self, n) for n in self.names()], dtype=np.float64)

    @classmethod
    def from_array(cls, a) -> VehicleParams:
        return cls(**{n: float(v) for n, v in zip(cls.names(), a, strict=True)})

    # ---- derived quantities -------------------------------------------------------------
    @property
    def rear_overhang(self) -> float:
        return self.length - self.wheelbase - self.front_overhang

    @property
    def arch_radius(self) -> float:
        """Wheel-arch radius: tyre plus a running clearance."""
        return self.wheel_radius + 0.045

    def profile_points(self) -> np.ndarray:
        """(6, 2) side-view top-edge knots P0..P5 as (x, z), front to rear."""
        xf, xr = self.length / 2, -self.length / 2
        edge_z = self.height - self.roof_crown
        p0 = (xf - self.nose_round - self.front_slope, self.hood_front_height)
        p1 = (xf - self.hood_length, self.cowl_height)
        p2 = (p1[0] - (edge_z - self.cowl_height) / math.tan(math.radians(self.windshield_rake)), edge_z)
        p5 = (xr + self.tail_round + self.rear_slope, self.rear_top_height)
        p4 = (p5[0] + self.deck_length, self.deck_height)
        p3 = (p4[0] + (edge_z - self.deck_height) / math.tan(math.radians(self.rear_window_rake)), edge_z)
        return np.array([p0, p1, p2, p3, p4, p5], dtype=np.float64)

    def check(self) -> list[str]:
        """Reasons this parameter set cannot make a valid (non-folding) body; empty when valid."""
        bad = []
        p = self.profile_points()
        if np.any(np.diff(p[:, 0]) >= 0):
            bad.append("side-view profile x positions are not strictly decreasing front to rear")
        if p[2, 0] - p[3, 0] < 0.3:
            bad.append(f"roof shorter than 0.3 m ({p[2, 0] - p[3, 0]:.2f} m)")
        if not (self.ground_clearance < self.rear_top_height - 0.2 and
                self.ground_clearance < self.hood_front_height - 0.2):
            bad.append("front or rear face too short")
        if self.cowl_height >= self.height - self.roof_crown - 0.2:
            bad.append("cowl too high")
        if self.deck_height >= self.height - self.roof_crown - 0.15:
            bad.append("rear glass bottom too high")
        if self.rear_top_height > self.deck_height + 1e-6:
            bad.append("rear top edge above the rear glass bottom")
        ra = self.arch_radius
        x_fa = self.length / 2 - self.front_overhang
        x_ra = x_fa - self.wheelbase
        if self.front_overhang < ra + 0.15 or self.rear_overhang < ra + 0.15:
            bad.append("overhang too short for the wheel arch")
        if self.wheelbase < 2 * ra + 0.8:
            bad.append("wheelbase too short for doors")
        if (x_fa - ra - 0.06) > p[1, 0] + 0.7 or (x_ra + ra + 0.06) < p[4, 0] - 1.2:
            bad.append("doors do not line up with the greenhouse")
        if self.beltline_height < 2 * self.wheel_radius + 0.08:
            bad.append("beltline below the wheel arches")
        # The top edge (hood, deck) must clear the arch outline with room for two rows.
        for xa in (x_fa, x_ra):
            for dx in (-ra, 0.0, ra):
                z_edge = float(np.interp(xa + dx, p[::-1, 0], p[::-1, 1]))
                z_belt = min(self.beltline_height, z_edge - SHOULDER_M)
                arch_z = self.wheel_radius + ra * math.sqrt(max(0.0, 1 - (dx / ra) ** 2))
                if z_belt < arch_z + 0.08:
                    bad.append("top edge too low above a wheel arch")
                    break
        if not (0.5 < self.roof_width_ratio <= 1.0):
            bad.append("roof_width_ratio outside (0.5, 1]")
        return bad


def reference_params() -> VehicleParams:
    """A mid-size hatchback-like reference used only to lay out UV charts (texel density per part)."""
    return VehicleParams(
        length=4.55, width=1.84, height=1.58, wheelbase=2.75, front_overhang=0.92, wheel_radius=0.34,
        tyre_width=0.225, wheel_inset=0.035, ground_clearance=0.16, hood_length=1.22,
        hood_front_height=0.82, cowl_height=1.0, beltline_height=1.02, windshield_rake=29.0,
        rear_window_rake=50.0, deck_height=1.04, deck_length=0.12, rear_top_height=0.8,
        roof_width_ratio=0.8, roof_crown=0.035, front_slope=0.16, rear_slope=0.1, nose_round=0.09,
        tail_round=0.07, corner_inset=0.09, mirror_out=0.16)


# --------------------------------------------------------------------------------------------
# Topology (fixed per config)
# --------------------------------------------------------------------------------------------

# Cube faces of the body grid.
FACE_FRONT, FACE_REAR, FACE_RIGHT, FACE_LEFT, FACE_BOTTOM, FACE_TOP = range(6)


@dataclass(frozen=True)
class GridTopology:
    """Index bookkeeping of the body grid and the wheels (internal; derived from a config)."""

    config: TemplateConfig
    nx: int
    ny: int
    nz: int
    kb: int
    """Row of the beltline (top of the lower band)."""
    a: tuple[int, int, int, int, int]
    """Column knots a1..a5 (see module docstring)."""
    vid: np.ndarray
    """(nx+1, ny+1, nz+1) int32 body vertex id at a surface grid node, -1 inside."""
    n_body: int
    """Number of body vertices (they come first)."""
    wheel_offset: tuple[int, int, int, int]
    """First vertex index of each wheel, order of WHEEL_PARTS."""
    n_vertices: int
    faces: np.ndarray
    """(F, 3) int32, outward (checked against the reference shape)."""
    face_part: np.ndarray
    """(F,) int16."""
    face_material: np.ndarray
    """(F,) uint8 index into MATERIAL_NAMES."""
    face_patch: np.ndarray
    """(F,) int16: body cube face (0..5) or 6 + 3 * wheel + island (tread, outer cap, inner cap)."""
    face_cell: np.ndarray
    """(F, 2) int32: the grid cell (a, b) of a body face on its cube face (UV layout input)."""
    mirror_vertex: np.ndarray
    """(V,) int32."""


def _segment_columns(cfg: TemplateConfig) -> tuple[int, int, int, int, int]:
    a1 = cfg.n_hood
    a2 = a1 + cfg.n_windshield
    a3 = a2 + cfg.n_roof_front
    a4 = a3 + cfg.n_roof_rear
    a5 = a4 + cfg.n_rear_window
    return a1, a2, a3, a4, a5


class _Faces:
    """Triangles being collected with their part, material, cube face (patch) and grid cell."""

    def __init__(self) -> None:
        self.faces, self.parts, self.mats, self.patch, self.cells = [], [], [], [], []

    @staticmethod
    def quad(v00, v10, v11, v01, flip_diag: bool):
        # Two triangles of the quad v00-v10-v11-v01 (counter-clockwise as listed).
        if flip_diag:
            return [(v00, v10, v01), (v10, v11, v01)]
        return [(v00, v10, v11), (v00, v11, v01)]

    def add(self, tris, part, mat, face_id, cell) -> None:
        for t in tris:
            self.faces.append(t)
            self.parts.append(PART_INDEX[part])
            self.mats.append(MATERIAL_INDEX[mat])
            self.patch.append(face_id)
            self.cells.append(cell)


def _region_front(j: int, k: int, ny: int, kb: int) -> str:
    """Material of front-face cell (j, k); regions as fractions of the grid."""
    s = -1 + 2 * (j + 0.5) / ny
    t = (k + 0.5) / kb
    if k >= kb:
        return "paint"
    if 0.62 < t < 0.95 and 0.5 < abs(s) < 0.93:
        return "headlight"
    if 0.55 < t < 0.95 and abs(s) < 0.42:
        return "grille"
    if 0.2 < t < 0.42 and abs(s) < 0.3:
        return "plate"
    if t < 0.18:
        return "trim"
    return "paint"


def _region_rear(j: int, k: int, ny: int, kb: int) -> str:
    """Material of rear-face cell (j, k)."""
    s = -1 + 2 * (j + 0.5) / ny
    t = (k + 0.5) / kb
    if k >= kb:
        return "paint"
    if 0.6 < t < 0.97 and 0.55 < abs(s) < 0.95:
        return "taillight"
    if 0.45 < t < 0.8 and abs(s) < 0.3:
        return "plate"
    if t < 0.2:
        return "trim"
    return "paint"


def _body_faces(f: _Faces, vid: np.ndarray, cfg: TemplateConfig) -> None:
    """The body's quads on the six cube faces, with their parts and materials."""
    nx, ny, nz, kb = cfg.nx, cfg.n_across, cfg.nz, cfg.n_lower
    a1, a2, a3, a4, a5 = _segment_columns(cfg)
    quad, add = f.quad, f.add
    half = ny // 2
    # ---- top (k = nz): cell (i, j)
    for i in range(nx):
        part = ("hood" if i < a1 else "front_windshield" if i < a2 else "roof" if i < a4
                else "rear_windshield" if i < a5 else "trunk")
        mat = "glass" if part in ("front_windshield", "rear_windshield") else "paint"
        for j in range(ny):
            v = (vid[i, j, nz], vid[i + 1, j, nz], vid[i + 1, j + 1, nz], vid[i, j + 1, nz])
            # Diagonals mirrored about y = 0 so every triangle has an exact mirror triangle.
            add(quad(*v, flip_diag=j >= half), part, mat, FACE_TOP, (i, j))
    # ---- bottom (k = 0)
    for i in range(nx):
        for j in range(ny):
            v = (vid[i, j, 0], vid[i + 1, j, 0], vid[i + 1, j + 1, 0], vid[i, j + 1, 0])
            add(quad(*v, flip_diag=j >= half), "chassis", "chassis", FACE_BOTTOM, (i, j))
    # ---- front (i = 0) and rear (i = nx): cell (j, k)
    for face_id, i, part, region in ((FACE_FRONT, 0, "front_face", _region_front),
                                     (FACE_REAR, nx, "rear_face", _region_rear)):
        for j in range(ny):
            for k in range(nz):
                v = (vid[i, j, k], vid[i, j + 1, k], vid[i, j + 1, k + 1], vid[i, j, k + 1])
                add(quad(*v, flip_diag=j >= half), part, region(j, k, ny, kb), face_id, (j, k))
    # ---- sides (j = 0 right, j = ny left): cell (i, k)
    for face_id, j, side in ((FACE_RIGHT, 0, "right"), (FACE_LEFT, ny, "left")):
        for i in range(nx):
            part = (f"{side}_front_fender" if i < a1 else f"{side}_doors" if i < a3
                    else f"{side}_rear_quarter")
            for k in range(nz):
                # Side windows: greenhouse band between A- and C-pillar, B-pillar left painted.
                glass = k >= kb and a1 + 1 <= i < a5 - 1 and i != a3 - 1
                mat = "glass" if glass else ("trim" if k == 0 else "paint")
                v = (vid[i, j, k], vid[i + 1, j, k], vid[i + 1, j, k + 1], vid[i, j, k + 1])
                add(quad(*v, flip_diag=False), part, mat, face_id, (i, k))


def _wheel_faces(f: _Faces, n: int, n_body: int) -> tuple[list[int], int]:
    """The four wheels' triangles (``n`` segments each) after the body's vertices: (first vertex of
    each wheel, total number of vertices). Per wheel: [outer ring n][rim ring n][hub 1][inner ring n]
    [inner centre 1]."""
    quad, add = f.quad, f.add
    wheel_offset = []
    base = n_body
    for w, part in enumerate(WHEEL_PARTS):
        wheel_offset.append(base)
        outer = base + np.arange(n)
        rim = base + n + np.arange(n)
        hub = base + 2 * n
        inner = base + 2 * n + 1 + np.arange(n)
        icen = base + 3 * n + 1
        for m in range(n):
            m2 = (m + 1) % n
            add(quad(outer[m], outer[m2], inner[m2], inner[m], False), part, "tyre", 6 + 3 * w, (m, 0))
            add(quad(outer[m], outer[m2], rim[m2], rim[m], False), part, "tyre", 6 + 3 * w + 1, (m, 0))
            add([(rim[m], rim[m2], hub)], part, "rim", 6 + 3 * w + 1, (m, 1))
            add([(inner[m], inner[m2], icen)], part, "chassis", 6 + 3 * w + 2, (m, 0))
        base += 3 * n + 2
    return wheel_offset, base


def build_topology(cfg: TemplateConfig) -> GridTopology:
    """Vertex ids, faces, parts and materials for ``cfg`` (pure function of the config)."""
    nx, ny, nz, kb = cfg.nx, cfg.n_across, cfg.nz, cfg.n_lower
    vid = -np.ones((nx + 1, ny + 1, nz + 1), dtype=np.int32)
    ii, jj, kk = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), np.arange(nz + 1), indexing="ij")
    surf = (ii == 0) | (ii == nx) | (jj == 0) | (jj == ny) | (kk == 0) | (kk == nz)
    vid[surf] = np.arange(int(surf.sum()), dtype=np.int32)  # C order: deterministic
    n_body = int(surf.sum())
    f = _Faces()
    _body_faces(f, vid, cfg)
    n = cfg.wheel_segments
    wheel_offset, n_vertices = _wheel_faces(f, n, n_body)

    # ---- mirror map: body j <-> ny - j; wheels left <-> right with the same local order
    mirror = np.empty(n_vertices, dtype=np.int32)
    mirror[vid[surf]] = vid[ii[surf], ny - jj[surf], kk[surf]]
    per_wheel = 3 * n + 2
    for wa, wb in ((0, 1), (2, 3)):
        la = wheel_offset[wa] + np.arange(per_wheel)
        lb = wheel_offset[wb] + np.arange(per_wheel)
        mirror[la] = lb
        mirror[lb] = la

    return GridTopology(
        config=cfg, nx=nx, ny=ny, nz=nz, kb=kb, a=_segment_columns(cfg), vid=vid, n_body=n_body,
        wheel_offset=tuple(wheel_offset), n_vertices=n_vertices,
        faces=np.asarray(f.faces, dtype=np.int32), face_part=np.asarray(f.parts, dtype=np.int16),
        face_material=np.asarray(f.mats, dtype=np.uint8), face_patch=np.asarray(f.patch, dtype=np.int16),
        face_cell=np.asarray(f.cells, dtype=np.int32), mirror_vertex=mirror)


# --------------------------------------------------------------------------------------------
# Geometry (pure function of parameters)
# --------------------------------------------------------------------------------------------


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _piecewise(knots_i: list[int], knots_v: list[float], n: int) -> np.ndarray:
    """Values at columns 0..n, linear between (index, value) knots."""
    return np.interp(np.arange(n + 1, dtype=np.float64), np.asarray(knots_i, float), np.asarray(knots_v, float))


def _top_profile(p: VehicleParams, topo: GridTopology, x_split: float) -> tuple[np.ndarray, np.ndarray]:
    """(nx+1,) x and z of the side-view top edge, with a gentle bow inside each segment."""
    cfg = topo.config
    P = p.profile_points()
    a1, a2, a3, a4, a5 = topo.a
    nx = topo.nx
    edge_z = P[2, 1]
    knots = [(0, P[0]), (a1, P[1]), (a2, P[2]), (a3, np.array([x_split, edge_z])), (a4, P[3]),
             (a5, P[4]), (nx, P[5])]
    # Bow (metres, along the outward normal of each straight segment) per segment.
    bows = [0.025, 0.02, 0.0, 0.0, 0.015, 0.02]
    xs = np.empty(nx + 1)
    zs = np.empty(nx + 1)
    for (i0, q0), (i1, q1), bow in zip(knots[:-1], knots[1:], bows, strict=True):
        t = (np.arange(i0, i1 + 1) - i0) / (i1 - i0)
        d = q1 - q0
        nrm = np.array([d[1], -d[0]]) / max(np.hypot(*d), 1e-9)  # outward (up/forward/back)
        pts = q0[None] + t[:, None] * d[None] + (4 * t * (1 - t) * bow)[:, None] * nrm[None]
        xs[i0:i1 + 1] = pts[:, 0]
        zs[i0:i1 + 1] = pts[:, 1]
    del cfg
    return xs, zs


def vehicle_vertices(p: VehicleParams, topo: GridTopology, door_rear_x: float | None = None) -> np.ndarray:
    """(V, 3) float64 vertices of the vehicle with parameters ``p`` on topology ``topo``.

    Vehicle frame: x forward, y left, z up, origin at the bottom-face centre of the body's box
    (ground level; wheel bottoms touch z = 0). The body's box is exactly ``length x width x
    height`` (mirrors excluded: see :func:`box_vertex_mask`).

    ``door_rear_x``: x of the doors' trailing edge (and of the roof's split column); None puts it just
    ahead of the rear arch, as on a car. A truck's cab ends far ahead of its rear axle
    (``perceive.vehicle_model.heavy``).
    """
    bad = p.check()
    if bad:
        raise ValueError("invalid vehicle parameters: " + "; ".join(bad))
    side = _side_grid(p, topo, door_rear_x)
    out = np.zeros((topo.n_vertices, 3))
    _place_body(out, p, topo, side)
    _place_wheels(out, p, topo, side.x_front_axle, side.x_rear_axle)
    return out


@dataclass(frozen=True)
class _SideGrid:
    """The left side of the body as (nx + 1, nz + 1) grids, and the top edge's profile."""

    xs: np.ndarray
    ys: np.ndarray
    zs: np.ndarray
    xt: np.ndarray
    """(nx + 1,) x of the side's top edge per column."""
    yt: np.ndarray
    """(nx + 1,) half width of the top edge per column."""
    zt: np.ndarray
    """(nx + 1,) z of the top edge per column."""
    wf: np.ndarray
    """(nx + 1,) weight of the front corner's bend per column (1 at the nose, 0 from the fender on)."""
    wr: np.ndarray
    """(nx + 1,) the same for the rear corner."""
    x_front_axle: float
    x_rear_axle: float


def _lower_columns(p: VehicleParams, topo: GridTopology, door_rear_x: float | None = None):
    """(x per column, which columns span a wheel arch, arch outline height per column, x of the door's
    trailing edge, x of the front axle, x of the rear axle) of the side's lower band."""
    nx = topo.nx
    a1, _, a3, _, _ = topo.a
    L = p.length
    xf, xr = L / 2, -L / 2
    x_fa = xf - p.front_overhang
    x_ra = x_fa - p.wheelbase
    ra = p.arch_radius
    P = p.profile_points()

    # Lower-band column positions: door leading edge just behind the front arch, trailing edge
    # just ahead of the rear arch (real doors clear the arches). The arches span fixed columns
    # placed on the arch circle, so the same vertices outline the arch on every vehicle (a
    # vertex never slides in or out of the wheel opening: the shape stays linear enough for PCA).
    cfg = topo.config
    x_door_front = min(x_fa - ra - 0.1, P[1, 0] + 0.05)
    x_door_rear = x_ra + ra + 0.1 if door_rear_x is None else float(door_rear_x)
    if not x_door_front > x_door_rear >= x_ra + ra + 0.1:
        raise ValueError(f"door trailing edge x {x_door_rear:.2f} m is not between the rear arch and the "
                         f"door's leading edge ({x_ra + ra + 0.1:.2f}..{x_door_front:.2f} m)")
    cf0 = cfg.n_front_overhang
    cr0 = a3 + cfg.n_arch_gap
    na = cfg.n_arch
    xl = _piecewise([0, cf0, cf0 + na, a1, a3, cr0, cr0 + na, nx],
                    [xf - p.nose_round, x_fa + ra, x_fa - ra, x_door_front, x_door_rear, x_ra + ra,
                     x_ra - ra, xr + p.tail_round], nx)
    xi = np.cos(np.pi * np.arange(na + 1) / na)  # arch column position / arch radius, +1 .. -1
    xl[cf0:cf0 + na + 1] = x_fa + ra * xi
    xl[cr0:cr0 + na + 1] = x_ra + ra * xi
    arch_cols = np.zeros(nx + 1, dtype=bool)
    arch_cols[cf0 + 1:cf0 + na] = True
    arch_cols[cr0 + 1:cr0 + na] = True
    # Height of the arch outline per column (axle height outside the arches).
    z_split = np.full(nx + 1, p.wheel_radius)
    z_split[cf0:cf0 + na + 1] += ra * np.sqrt(np.clip(1 - xi ** 2, 0, None))
    z_split[cr0:cr0 + na + 1] += ra * np.sqrt(np.clip(1 - xi ** 2, 0, None))
    return xl, arch_cols, z_split, x_door_rear, x_fa, x_ra


def _side_grid(p: VehicleParams, topo: GridTopology, door_rear_x: float | None = None) -> _SideGrid:
    """The side grid: lower band sill -> beltline, upper band beltline -> top edge, wheel openings
    recessed, the door mirror pulled out."""
    nx, nz, kb = topo.nx, topo.nz, topo.kb
    a1, a2, _, a4, a5 = topo.a
    L, W = p.length, p.width
    xf, xr = L / 2, -L / 2
    P = p.profile_points()
    cfg = topo.config
    xl, arch_cols, z_split, x_door_rear, x_fa, x_ra = _lower_columns(p, topo, door_rear_x)
    roof_len = P[2, 0] - P[3, 0]
    x_split = float(np.clip(x_door_rear - 0.05, P[3, 0] + 0.2 * roof_len, P[2, 0] - 0.2 * roof_len))
    xt, zt = _top_profile(p, topo, x_split)

    # Half widths: plan-view narrowing towards the bumpers.
    taper_len = 0.55
    ramp_f = _smoothstep(1 - (xf - xl) / taper_len)
    ramp_r = _smoothstep(1 - (xl - xr) / taper_len)
    hw = W / 2 - p.corner_inset * np.maximum(ramp_f, ramp_r)
    roof_hw = W / 2 * p.roof_width_ratio
    shoulder_in = 0.05
    yt = _piecewise([0, a1, a2, a4, a5, nx],
                    [W / 2, W / 2 - shoulder_in, roof_hw, roof_hw, W / 2 - shoulder_in, W / 2], nx)
    yt = np.minimum(yt, hw - shoulder_in)

    # Rows: lower band sill -> beltline, upper band beltline -> top edge.
    zb = np.full(nx + 1, p.ground_clearance)
    zbelt = np.minimum(p.beltline_height, zt - SHOULDER_M)
    tau = np.arange(kb + 1) / kb
    ka = cfg.n_below_arch
    u = np.arange(1, nz - kb + 1) / (nz - kb)

    # Front/rear corner columns bend: chin under the bumper, slope up to the hood/deck edge. The
    # bend fades linearly over the fender / quarter columns so columns never cross.
    # Bumper line (a grid row, about 30 % up the lower band): the body's most forward point.
    tb = round(0.3 * kb) / kb
    chin = 0.08
    setback = np.where(tau < tb, chin * (1 - tau / tb) ** 2,
                       0.85 * p.front_slope * np.clip((tau - tb) / (1 - tb), 0, 1) ** 1.3)
    setback_r = np.where(tau < tb, chin * (1 - tau / tb) ** 2,
                         0.85 * p.rear_slope * np.clip((tau - tb) / (1 - tb), 0, 1) ** 1.3)
    cols = np.arange(nx + 1)
    wf = np.clip(1 - cols / a1, 0, 1)
    wr = np.clip(1 - (nx - cols) / (nx - a5), 0, 1)

    xs = np.empty((nx + 1, nz + 1))
    ys = np.empty((nx + 1, nz + 1))
    zs = np.empty((nx + 1, nz + 1))
    xs[:, :kb + 1] = xl[:, None] - wf[:, None] * setback[None] + wr[:, None] * setback_r[None]
    # Rows: sill -> arch outline (ka rows), arch outline -> beltline.
    zs[:, :ka + 1] = zb[:, None] + (z_split - zb)[:, None] * (np.arange(ka + 1) / ka)[None]
    zs[:, ka:kb + 1] = z_split[:, None] + (zbelt - z_split)[:, None] * (np.arange(kb - ka + 1) / (kb - ka))[None]
    tuck = 0.06
    y_low = -tuck * np.clip(1 - tau / 0.35, 0, 1) ** 2 - 0.02 * np.clip((tau - 0.75) / 0.25, 0, 1) ** 2
    ys[:, :kb + 1] = hw[:, None] + y_low[None]
    xbelt, ybelt = xs[:, kb], ys[:, kb]
    xs[:, kb + 1:] = xbelt[:, None] + (xt - xbelt)[:, None] * u[None]
    zs[:, kb + 1:] = zbelt[:, None] + (zt - zbelt)[:, None] * u[None]
    ys[:, kb + 1:] = (ybelt[:, None] + (yt - ybelt)[:, None] * u[None]
                      + 0.012 * (4 * u * (1 - u))[None])  # slight outward bow of the side glass

    # Wheel openings: the side below the arch outline is recessed behind the tyre's inner face.
    y_in = W / 2 - p.wheel_inset - p.tyre_width - 0.02
    ys[np.ix_(arch_cols, np.arange(ka))] = y_in

    # Door mirror: two vertices pulled out just behind the door's leading edge, above the belt.
    mirror_cells = mirror_vertex_cells(topo)
    for (i, k), frac in zip(mirror_cells, (1.0, 0.7), strict=True):
        ys[i, k] += frac * p.mirror_out

    return _SideGrid(xs, ys, zs, xt, yt, zt, wf, wr, x_fa, x_ra)


def _place_body(out: np.ndarray, p: VehicleParams, topo: GridTopology, side: _SideGrid) -> None:
    """Write the body's vertices into ``out``: both sides, top, bottom, front and rear faces."""
    nx, ny, nz = topo.nx, topo.ny, topo.nz
    a1, a2, _, a4, a5 = topo.a
    xs, ys, zs, xt, yt, zt, wf, wr = side.xs, side.ys, side.zs, side.xt, side.yt, side.zt, side.wf, side.wr
    cols = np.arange(nx + 1)
    vid = topo.vid
    # Sides (left y > 0, right mirrored).
    for j, sgn in ((ny, 1.0), (0, -1.0)):
        ids = vid[:, j, :]
        out[ids, 0] = xs
        out[ids, 1] = sgn * ys
        out[ids, 2] = zs
    s = -1 + 2 * np.arange(ny + 1) / ny
    bulge = 1 - s * s
    # Top: between the side top edges, crowned along the profile's outward normal, plan-view
    # bulge at the hood front / trunk rear edges (matching the front / rear faces there).
    tx = np.gradient(xt)
    tz = np.gradient(zt)
    tn = np.hypot(tx, tz)
    nxp, nzp = tz / tn, -tx / tn
    crown_seg = np.array([0.03 if i < a1 else 0.035 if i < a2 else p.roof_crown if i < a4
                          else 0.02 if i < a5 else 0.025 for i in cols])
    crown = crown_seg * np.clip(cols / 2, 0, 1) * np.clip((nx - cols) / 2, 0, 1)
    # Roof centre exactly at H where the profile is flat.
    dx_top = crown * nxp + p.nose_round * wf - p.tail_round * wr
    dz_top = crown * nzp
    ids = vid[:, :, nz]
    out[ids, 0] = xt[:, None] + dx_top[:, None] * bulge[None]
    out[ids, 1] = yt[:, None] * s[None]
    out[ids, 2] = zt[:, None] + dz_top[:, None] * bulge[None]
    # Bottom: flat chassis between the side bottom edges.
    ids = vid[:, :, 0]
    out[ids, 0] = xs[:, 0][:, None] + (p.nose_round * wf - p.tail_round * wr)[:, None] * bulge[None]
    out[ids, 1] = ys[:, 0][:, None] * s[None]
    out[ids, 2] = zs[:, 0][:, None]
    # Front and rear faces: between the corner columns, bulged in plan view.
    for i, dx in ((0, p.nose_round), (nx, -p.tail_round)):
        ids = vid[i, :, :]  # (ny+1, nz+1)
        out[ids, 0] = xs[i][None, :] + dx * bulge[:, None]
        out[ids, 1] = ys[i][None, :] * s[:, None]
        out[ids, 2] = zs[i][None, :]


def _place_wheels(out: np.ndarray, p: VehicleParams, topo: GridTopology, x_fa: float, x_ra: float) -> None:
    """Write the four wheels' vertices into ``out``."""
    W = p.width
    # Wheels: outer face at W/2 - inset, tyre bottom on the ground.
    n = topo.config.wheel_segments
    th = -np.pi / 2 + 2 * np.pi * np.arange(n) / n  # m = 0 is the contact point
    c, sn = np.cos(th), np.sin(th)
    R = p.wheel_radius
    y_out = W / 2 - p.wheel_inset
    y_inn = y_out - p.tyre_width
    for w, part in enumerate(WHEEL_PARTS):
        xa = x_fa if "front" in part else x_ra
        sgn = 1.0 if "left" in part else -1.0
        b = topo.wheel_offset[w]
        local = np.concatenate([
            np.stack([xa + R * c, np.full(n, y_out), R + R * sn], 1),
            np.stack([xa + 0.62 * R * c, np.full(n, y_out - 0.015), R + 0.62 * R * sn], 1),
            [[xa, y_out - 0.035, R]],
            np.stack([xa + R * c, np.full(n, y_inn), R + R * sn], 1),
            [[xa, y_inn + 0.02, R]],
        ])
        local[:, 1] *= sgn
        out[b:b + 3 * n + 2] = local


def mirror_vertex_cells(topo: GridTopology) -> tuple[tuple[int, int], tuple[int, int]]:
    """Side-grid (i, k) cells of the two mirror vertices (tip first), same on both sides."""
    a1 = topo.a[0]
    return ((a1 + 1, topo.kb + 1), (a1 + 2, topo.kb + 1))


def box_vertex_mask(topo: GridTopology) -> np.ndarray:
    """(V,) bool: vertices that define the vehicle's 3D box (all but the door-mirror vertices,
    since published widths and 3D box labels exclude mirrors)."""
    m = np.ones(topo.n_vertices, dtype=bool)
    for i, k in mirror_vertex_cells(topo):
        m[topo.vid[i, 0, k]] = False
        m[topo.vid[i, topo.ny, k]] = False
    return m


def orient_faces(topo: GridTopology, vertices: np.ndarray) -> np.ndarray:
    """Faces with each patch's winding chosen so normals point outward on ``vertices``.

    Per patch (a cube face of the body, a wheel island) the winding is decided by the sign of
    the summed normal against the direction away from the component's centre; the whole patch
    flips together, so a locally concave region cannot flip on its own.
    """
    f = topo.faces.copy()
    tri = vertices[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    cen = tri.mean(1)
    for patch in np.unique(topo.face_patch):
        sel = topo.face_patch == patch
        if patch < 6:
            centre = vertices[: topo.n_body].mean(0)
        else:
            w = (patch - 6) // 3
            b = topo.wheel_offset[w]
            centre = vertices[b:b + 3 * topo.config.wheel_segments + 2].mean(0)
        if np.sum(np.einsum("ij,ij->i", nrm[sel], cen[sel] - centre)) < 0:
            f[sel] = f[sel][:, ::-1]
    return f
