"""Heavy vehicles (box truck, tanker, bus) on the car template's grid: templates, library, shape bases.

A heavy vehicle is built on the same topology as the cars (``perceive.vehicle_model.template``:
the same vertices, faces, 18 parts, materials and UV atlas), so the dense head's part and UV maps
are correspondences on a truck as they are on a car, and texturing, USD parts and the renderer
need nothing new. Only the geometry differs:

* the body envelope is a :class:`~perceive.vehicle_model.template.VehicleParams` of heavy
  proportions (short nose, near-vertical windscreen and rear, large wheels) placed by
  :func:`~perceive.vehicle_model.template.vehicle_vertices`, with the doors' trailing edge at the
  back wall of the cab (``door_rear_x``), so ``left_doors`` / ``right_doors`` are the cab doors and
  the rear quarters are the cargo box's (or tank's) sides;
* :func:`cab_step`: ahead of the cab's back wall the greenhouse band (above the beltline) is
  lowered to the cab's height: the cargo box or tank stands taller than the cab behind it;
* :func:`tank_waist`: on a tanker, below the tank's bottom and behind the cab, the body narrows to
  the inner face of the tyres (the chassis frame under the tank); its envelope's roof is crowned
  and narrowed (``roof_crown``, ``roof_width_ratio``) into the tank's round top.

Parts, as the USD exporter labels them (``assets_out.simready.PART_CLASS``): cab = ``front_face``
(grille, lamps, plate painted on the prior atlas), ``hood``, ``front_windshield`` (windscreen),
``left/right_front_fender`` and ``left/right_doors``; cargo box or tank = ``roof`` behind the
cab, ``left/right_rear_quarter``, ``rear_windshield`` + ``trunk`` + ``rear_face`` (the rear wall and
its doors); ``chassis``; the four wheels (front axle and one rear axle: the grid has four wheels,
so a tandem rear axle is one axle at the tandem's centre). A bus is one body: the doors span the
wheelbase, the side glass is the greenhouse band.

Dimensions span the figures of the models in :data:`KIND_EXAMPLES`, compiled for this module from
manufacturers' and body builders' published specifications and rounded to the centimetre (a box or
tank body varies with the builder: re-check one model's figure against its sheet before quoting it);
tyre radii follow the ISO designations in :data:`KIND_TYRES`. The shape
space of each kind is a PCA over a small seeded library of that kind (:func:`heavy_model`): a
handful of components, each kind's own, never the cars' basis (its type prior would pull a truck to
a car's size).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np

from core.types import VEHICLE_TEMPLATES, VEHICLE_TYPES
from core.vehicle_class import TEMPLATE_CLASS
from perceive.vehicle_model.basis import build_basis
from perceive.vehicle_model.library import tyre_radius_width
from perceive.vehicle_model.model import VehicleModel, build_template, topology
from perceive.vehicle_model.template import DEFAULT, GridTopology, VehicleParams, vehicle_vertices

HEAVY_KINDS: tuple[str, ...] = ("box_truck", "tanker", "bus")
"""The heavy templates, by name."""

assert set(HEAVY_KINDS) == set(TEMPLATE_CLASS) and set(HEAVY_KINDS) < set(VEHICLE_TEMPLATES)

DIMS_STD_FLOOR = 0.08
"""Smallest size spread (fraction of the mean) of a heavy kind's size prior: a few models span less
than the kind does on the road (body builders put 5 to 9 m boxes on the same chassis)."""

# (model, length, width, height, wheelbase) in metres.
KIND_EXAMPLES: dict[str, tuple[tuple[str, float, float, float, float], ...]] = {
    "box_truck": (
        ("Isuzu NPR-HD 16 ft box [2021]", 7.10, 2.44, 3.35, 3.95),
        ("Mercedes-Benz Atego 818 box body [2019]", 7.60, 2.55, 3.40, 4.26),
        ("MAN TGL 8.190 box body [2020]", 7.90, 2.55, 3.45, 4.50),
        ("Hino 195 box [2020]", 7.45, 2.49, 3.25, 4.19),
        ("Iveco Eurocargo 75E box body [2020]", 6.90, 2.50, 3.20, 3.69),
    ),
    "tanker": (
        ("Scania P 320 6x2 fuel tanker [2019]", 10.20, 2.55, 3.45, 4.90),
        ("MAN TGS 26.360 6x2 fuel tanker [2018]", 10.80, 2.55, 3.55, 5.25),
        ("Volvo FE 6x2 fuel tanker [2019]", 10.50, 2.55, 3.40, 5.10),
        ("Mercedes-Benz Actros 2536 tanker [2020]", 11.40, 2.55, 3.60, 5.60),
    ),
    "bus": (
        ("Mercedes-Benz Citaro O530 [2019]", 12.14, 2.55, 3.12, 5.85),
        ("MAN Lion's City 12 [2019]", 12.20, 2.55, 3.29, 6.00),
        ("Volvo 7900 Electric [2018]", 12.00, 2.55, 3.28, 5.90),
        ("Solaris Urbino 12 [2019]", 12.00, 2.55, 3.25, 5.90),
        ("New Flyer Xcelsior XD40 [2019]", 12.50, 2.59, 3.40, 7.00),
    ),
}

KIND_TYRES: dict[str, tuple[str, ...]] = {
    "box_truck": ("215/75 R17.5", "225/75 R17.5", "235/75 R17.5", "245/70 R19.5"),
    "tanker": ("295/80 R22.5", "315/70 R22.5", "315/80 R22.5"),
    "bus": ("275/70 R22.5", "295/80 R22.5"),
}


@dataclass(frozen=True)
class HeavyParams:
    """One heavy vehicle: its body envelope and the cab and load that shape it."""

    kind: str
    """One of :data:`HEAVY_KINDS`."""
    body: VehicleParams
    """The body envelope on the template grid (length, width, height are the vehicle's box)."""
    cab_length: float
    """Front bumper to the cab's back wall, metres (the whole length for a bus)."""
    cab_height: float
    """Cab roof above the ground, metres (at most ``body.height``)."""
    load_bottom: float | None = None
    """Tanker: the tank's bottom above the ground, metres; None for a box or a bus body."""

    @property
    def cab_rear_x(self) -> float:
        """x of the cab's back wall (vehicle frame, metres)."""
        return self.body.length / 2 - self.cab_length

    def check(self) -> list[str]:
        """Reasons these parameters cannot make a valid body; empty when valid."""
        bad = list(self.body.check())
        if self.kind not in HEAVY_KINDS:
            bad.append(f"unknown heavy kind {self.kind!r}")
        if not self.body.beltline_height + 0.2 < self.cab_height <= self.body.height + 1e-9:
            bad.append("cab height not between the beltline and the roof")
        if self.load_bottom is not None and not (2 * self.body.wheel_radius < self.load_bottom
                                                 < self.body.beltline_height - 0.3):
            bad.append("tank bottom not between the wheel tops and the tank's waist")
        return bad


# Sampling ranges: fractions of the height are marked _h; the rest are metres or degrees.
_KIND_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "box_truck": {"front_overhang": (1.05, 1.2), "ground_clearance": (0.25, 0.3), "hood_length": (0.25, 0.35),
                  "hood_front_h": (0.36, 0.4), "cowl_h": (0.42, 0.45), "belt_h": (0.47, 0.5),
                  "windshield_rake": (76, 82), "cab_length": (2.4, 2.6), "cab_h": (0.8, 0.86),
                  "roof_width_ratio": (0.97, 0.99), "roof_crown": (0.02, 0.04), "rear_top_h": (0.25, 0.3)},
    "tanker": {"front_overhang": (1.4, 1.5), "ground_clearance": (0.3, 0.35), "hood_length": (0.3, 0.4),
               "hood_front_h": (0.36, 0.4), "cowl_h": (0.42, 0.45), "belt_h": (0.6, 0.64),
               "windshield_rake": (76, 82), "cab_length": (2.65, 2.8), "cab_h": (0.86, 0.9),
               "roof_width_ratio": (0.7, 0.76), "roof_crown": (0.3, 0.4), "rear_top_h": (0.3, 0.35),
               "load_bottom_h": (0.33, 0.37)},
    "bus": {"front_overhang": (2.55, 2.75), "ground_clearance": (0.25, 0.3), "hood_length": (0.12, 0.2),
            "hood_front_h": (0.3, 0.33), "cowl_h": (0.33, 0.36), "belt_h": (0.37, 0.4),
            "windshield_rake": (80, 86), "cab_length": (0.0, 0.0), "cab_h": (1.0, 1.0),
            "roof_width_ratio": (0.95, 0.98), "roof_crown": (0.03, 0.05), "rear_top_h": (0.3, 0.34)},
}


def _draw(kind: str, rng: np.random.Generator) -> HeavyParams:
    """One parameter set of ``kind`` (may be invalid: :func:`sample_heavy` draws again)."""
    r = _KIND_RANGES[kind]
    ex = np.array([e[1:] for e in KIND_EXAMPLES[kind]], np.float64)
    size = rng.uniform()
    lo, hi = ex.min(0), ex.max(0)
    L, W, H, WB = (lo + np.clip(size + 0.2 * rng.standard_normal(4), 0, 1) * (hi - lo)).tolist()
    tyres = [tyre_radius_width(t) for t in KIND_TYRES[kind]]
    R, tw = tyres[int(rng.integers(len(tyres)))]

    def uni(name: str) -> float:
        return float(rng.uniform(*r[name]))

    belt = uni("belt_h") * H
    body = VehicleParams(
        length=L, width=W, height=H, wheelbase=WB, front_overhang=uni("front_overhang"), wheel_radius=R,
        tyre_width=tw, wheel_inset=float(rng.uniform(0.02, 0.04)), ground_clearance=uni("ground_clearance"),
        hood_length=uni("hood_length"), hood_front_height=uni("hood_front_h") * H, cowl_height=uni("cowl_h") * H,
        beltline_height=belt, windshield_rake=uni("windshield_rake"), rear_window_rake=float(rng.uniform(86, 88)),
        deck_height=0.55 * H, deck_length=0.02, rear_top_height=uni("rear_top_h") * H,
        roof_width_ratio=uni("roof_width_ratio"), roof_crown=uni("roof_crown"),
        front_slope=float(rng.uniform(0.03, 0.06)), rear_slope=0.01, nose_round=float(rng.uniform(0.03, 0.06)),
        tail_round=0.01, corner_inset=float(rng.uniform(0.04, 0.08)), mirror_out=float(rng.uniform(0.25, 0.3)))
    cab_length = uni("cab_length") or L
    bottom = uni("load_bottom_h") * H if "load_bottom_h" in r else None
    return HeavyParams(kind=kind, body=body, cab_length=cab_length, cab_height=min(uni("cab_h") * H, H),
                       load_bottom=bottom)


def sample_heavy(kind: str, rng: np.random.Generator, max_tries: int = 200) -> HeavyParams:
    """Draw one valid :class:`HeavyParams` of ``kind``: dimensions jointly inside the range of the
    kind's examples (a latent size, as for the cars), proportions uniform in their ranges."""
    if kind not in HEAVY_KINDS:
        raise ValueError(f"unknown heavy kind {kind!r}; expected one of {HEAVY_KINDS}")
    for _ in range(max_tries):
        p = _draw(kind, rng)
        if not p.check():
            try:
                heavy_vertices(p, topology(DEFAULT))
            except ValueError:
                continue
            return p
    raise RuntimeError(f"could not draw a valid {kind} in {max_tries} tries")


def reference_heavy(kind: str) -> HeavyParams:
    """The reference vehicle of a kind (seeded draw): the template a kind's fit starts from."""
    return sample_heavy(kind, np.random.default_rng([7, HEAVY_KINDS.index(kind)]))


def cab_step(vertices: np.ndarray, n_body: int, p: HeavyParams, ramp_m: float = 0.3) -> None:
    """Lower the body above the beltline ahead of the cab's back wall to the cab's height, in place.
    The step rises over ``ramp_m`` behind the wall (and over the roof's columns there: a fairing)."""
    b = p.body
    if p.cab_height >= b.height - 1e-9:
        return
    v = vertices[:n_body]
    ahead = np.clip((v[:, 0] - (p.cab_rear_x - ramp_m)) / ramp_m, 0.0, 1.0)
    w = ahead * ahead * (3 - 2 * ahead)
    above = np.maximum(v[:, 2] - b.beltline_height, 0.0)
    shrink = 1.0 - (p.cab_height - b.beltline_height) / (b.height - b.beltline_height)
    v[:, 2] -= w * above * shrink


def tank_waist(vertices: np.ndarray, n_body: int, p: HeavyParams, ramp_m: float = 0.3) -> None:
    """Narrow the body below the tank's bottom (behind the cab) to the tyres' inner faces, in place:
    what is under a tank is the chassis frame, not bodywork."""
    if p.load_bottom is None:
        return
    b = p.body
    v = vertices[:n_body]
    y_in = b.width / 2 - b.wheel_inset - b.tyre_width - 0.02
    behind = np.clip(((p.cab_rear_x - ramp_m) - v[:, 0]) / ramp_m, 0.0, 1.0)
    below = np.clip((p.load_bottom - v[:, 2]) / 0.15, 0.0, 1.0)
    w = behind * below
    v[:, 1] *= 1.0 - w * (1.0 - y_in / (b.width / 2))


def heavy_vertices(p: HeavyParams, topo: GridTopology) -> np.ndarray:
    """(V, 3) float64 vertices of a heavy vehicle on the car template's topology (vehicle frame)."""
    bad = p.check()
    if bad:
        raise ValueError("invalid heavy vehicle parameters: " + "; ".join(bad))
    door_rear = None if p.cab_length >= p.body.length - 1e-9 else p.cab_rear_x
    out = vehicle_vertices(p.body, topo, door_rear_x=door_rear)
    cab_step(out, topo.n_body, p)
    tank_waist(out, topo.n_body, p)
    return out


def heavy_library(kind: str, count: int = 16, seed: int = 0) -> list[HeavyParams]:
    """``count`` vehicles of ``kind``, deterministic for a seed."""
    rng = np.random.default_rng([seed, 100 + HEAVY_KINDS.index(kind)])
    return [sample_heavy(kind, rng) for _ in range(count)]


@functools.lru_cache(maxsize=len(HEAVY_KINDS))
def heavy_model(kind: str, count: int = 16, seed: int = 0, variance: float = 0.98):
    """The deformable model of one heavy kind: the car template's topology, parts and atlas with the
    mean of a seeded library of ``kind`` as its mean shape and a PCA over that library as its shape
    space. Every body type (``VEHICLE_TYPES``) gets the kind's statistics: the dense head's car types
    say nothing about a truck's size. Built from code in about a second; cached."""
    template = build_template(DEFAULT)
    topo = topology(DEFAULT)
    lib = heavy_library(kind, count, seed)
    verts = np.stack([heavy_vertices(p, topo) for p in lib])
    info = {"builder": "perceive.vehicle_model.heavy.heavy_model", "kind": kind, "seed": seed, "count": count,
            "template": template.fingerprint()}
    basis = build_basis(verts, ["van"] * len(lib), variance=variance, version=f"heavy_{kind}_v1", info=info,
                        box_vertex_mask=template.box_vertex_mask)
    n_types, r = len(VEHICLE_TYPES), basis.num_components
    ti = VEHICLE_TYPES.index("van")
    dims_mean = basis.type_dims_mean[ti:ti + 1]
    dims_std = np.maximum(basis.type_dims_std[ti:ti + 1], DIMS_STD_FLOOR * dims_mean)
    basis = dataclasses.replace(
        basis, type_mean_coeffs=np.zeros((n_types, r)), type_std_coeffs=np.ones((n_types, r)),
        type_dims_mean=np.repeat(dims_mean, n_types, 0), type_dims_std=np.repeat(dims_std, n_types, 0))
    mean_mesh = dataclasses.replace(template.mesh, vertices=basis.mean_vertices)
    return VehicleModel(dataclasses.replace(template, mesh=mean_mesh), basis)
