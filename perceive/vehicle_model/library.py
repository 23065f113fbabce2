"""Procedural vehicle library: parameter distributions for the seven types, deterministic sampling.

Sources of the ranges
---------------------
*Overall dimensions* (length, width without mirrors, height, wheelbase) per type span the models
listed in :data:`TYPE_EXAMPLES`: figures from the manufacturers' published specification sheets
(brochures / press kits, model years in brackets), rounded to the centimetre. The sampling range
of each dimension is the min..max over a type's examples. They were compiled for this module
from those published figures; re-check a single model's figure against its sheet before
quoting it.

*Wheel radius and tyre width* follow the ISO / ETRTO tyre size designation
(radius = rim diameter * 25.4 mm / 2 + section width * aspect ratio) of the factory fitments
quoted next to each type (e.g. 205/55 R16 -> 0.316 m, 265/70 R17 -> 0.401 m).

*Ground clearance, overhangs, hood length* follow the same spec sheets' ranges (clearance is
quoted unladen). *Body proportions* that spec sheets do not give (windshield and rear-glass
rake, cowl, beltline and deck heights as fractions of the height, roof width ratio, plan-view
rounding) are design estimates made for this project from side-view drawings of the listed
models; they set the silhouette classes (fastback coupe, notchback sedan, hatch, two-box SUV,
one-and-a-half-box MPV, cab + bed pickup, one-box van) rather than any particular model.

Sampling
--------
A latent size ``u ~ U(0, 1)`` drives length, width, height and wheelbase together (bigger cars are
wider and longer; each dimension gets its own jitter and is kept inside its range), the other
parameters are uniform in their ranges, and a parameter set that cannot make a valid body
(:meth:`VehicleParams.check`) is drawn again. Everything comes from one ``numpy`` generator
seeded by the caller, so a seed gives the same library on every machine.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.types import VEHICLE_TYPES
from perceive.vehicle_model.template import VehicleParams

# (model [model year], length, width, height, wheelbase) in metres.
TYPE_EXAMPLES: dict[str, tuple[tuple[str, float, float, float, float], ...]] = {
    "coupe": (
        ("Mazda MX-5 RF [2017]", 3.92, 1.74, 1.25, 2.31),
        ("Toyota GR86 [2022]", 4.27, 1.78, 1.31, 2.58),
        ("Audi TT Coupe 8S [2015]", 4.18, 1.83, 1.35, 2.51),
        ("Porsche 911 Carrera 992 [2019]", 4.52, 1.85, 1.30, 2.45),
        ("BMW 4 Series Coupe G22 [2020]", 4.77, 1.85, 1.38, 2.85),
        ("Ford Mustang S550 [2015]", 4.78, 1.92, 1.38, 2.72),
        ("Mercedes-Benz C-Class Coupe C205 [2016]", 4.69, 1.81, 1.41, 2.84),
    ),
    "hatchback": (
        ("Fiat 500 [2007]", 3.55, 1.63, 1.49, 2.30),
        ("Toyota Yaris XP210 [2020]", 3.94, 1.75, 1.50, 2.56),
        ("Volkswagen Polo AW [2017]", 4.05, 1.75, 1.46, 2.55),
        ("Ford Fiesta Mk7 [2017]", 4.04, 1.74, 1.48, 2.49),
        ("Volkswagen Golf Mk8 [2019]", 4.28, 1.79, 1.46, 2.64),
        ("Mazda3 hatchback BP [2019]", 4.46, 1.80, 1.44, 2.73),
        ("Honda Civic hatchback FL [2022]", 4.55, 1.80, 1.42, 2.74),
    ),
    "notchback": (
        ("Toyota Corolla sedan E210 [2019]", 4.63, 1.78, 1.44, 2.70),
        ("Hyundai Elantra CN7 [2021]", 4.68, 1.83, 1.42, 2.72),
        ("BMW 3 Series G20 [2019]", 4.71, 1.83, 1.44, 2.85),
        ("Toyota Camry XV70 [2018]", 4.88, 1.84, 1.45, 2.83),
        ("Honda Accord 10th gen [2018]", 4.88, 1.86, 1.45, 2.83),
        ("Mercedes-Benz E-Class W213 [2016]", 4.92, 1.85, 1.47, 2.94),
        ("BMW 5 Series G30 [2017]", 4.94, 1.87, 1.48, 2.98),
        ("Mercedes-Benz S-Class W223 [2021]", 5.18, 1.95, 1.50, 3.11),
    ),
    "suv": (
        ("Hyundai Kona OS [2018]", 4.17, 1.80, 1.57, 2.60),
        ("Volkswagen Tiguan AD1 [2016]", 4.49, 1.84, 1.67, 2.68),
        ("Toyota RAV4 XA50 [2019]", 4.60, 1.86, 1.69, 2.69),
        ("Honda CR-V 5th gen [2017]", 4.59, 1.86, 1.68, 2.66),
        ("Porsche Cayenne 9YA [2018]", 4.92, 1.98, 1.70, 2.90),
        ("Jeep Grand Cherokee WL [2022]", 4.91, 1.97, 1.79, 2.96),
        ("Ford Explorer 6th gen [2020]", 5.05, 2.00, 1.78, 3.03),
        ("Toyota Land Cruiser J300 [2021]", 4.99, 1.98, 1.93, 2.85),
    ),
    "mpv": (
        ("Volkswagen Touran 5T [2015]", 4.53, 1.83, 1.66, 2.79),
        ("Ford S-Max [2015]", 4.80, 1.92, 1.66, 2.85),
        ("Toyota Alphard AH30 [2015]", 4.95, 1.85, 1.95, 3.00),
        ("Honda Odyssey RL6 [2018]", 5.21, 1.99, 1.74, 3.00),
        ("Toyota Sienna XL40 [2021]", 5.18, 2.00, 1.78, 3.06),
        ("Chrysler Pacifica RU [2017]", 5.18, 2.02, 1.78, 3.09),
        ("Kia Carnival KA4 [2021]", 5.16, 2.00, 1.78, 3.09),
    ),
    "pickup": (
        ("Toyota Hilux double cab AN120 [2016]", 5.33, 1.86, 1.82, 3.09),
        ("Nissan Navara double cab D23 [2015]", 5.26, 1.85, 1.84, 3.15),
        ("Ford Ranger SuperCrew [2019]", 5.35, 1.86, 1.79, 3.22),
        ("Toyota Tacoma double cab [2016]", 5.39, 1.91, 1.79, 3.24),
        ("Ford F-150 SuperCrew 5.5 ft [2021]", 5.89, 2.03, 1.96, 3.68),
        ("Chevrolet Silverado 1500 crew cab [2019]", 5.89, 2.06, 1.92, 3.75),
        ("Ram 1500 crew cab 5 ft 7 in [2019]", 5.92, 2.08, 1.97, 3.67),
    ),
    "van": (
        ("Volkswagen Transporter T6 SWB [2015]", 4.90, 1.90, 1.99, 3.00),
        ("Mercedes-Benz Vito compact W447 [2014]", 4.90, 1.93, 1.91, 3.20),
        ("Ford Transit Custom L1H1 [2013]", 4.97, 1.99, 1.98, 2.93),
        ("Renault Trafic L1H1 [2014]", 5.00, 1.96, 1.97, 3.10),
        ("Fiat Ducato L1H1 [2014]", 4.96, 2.05, 2.25, 3.00),
        ("Ford Transit L2H2 [2014]", 5.53, 2.06, 2.55, 3.30),
        ("Mercedes-Benz Sprinter 3665 standard roof W907 [2018]", 5.93, 2.02, 2.43, 3.67),
    ),
}

# Factory tyre fitments per type (ISO designation) behind the wheel ranges below.
TYPE_TYRES: dict[str, tuple[str, ...]] = {
    "coupe": ("205/45 R17", "215/40 R18", "255/40 R19", "275/35 R20"),
    "hatchback": ("175/65 R14", "185/65 R15", "205/55 R16", "225/40 R18"),
    "notchback": ("205/55 R16", "225/45 R17", "245/45 R18", "245/45 R19"),
    "suv": ("215/60 R17", "225/65 R17", "235/55 R19", "275/50 R20"),
    "mpv": ("205/60 R16", "215/60 R17", "235/60 R18", "235/55 R19"),
    "pickup": ("255/65 R17", "265/65 R17", "265/70 R17", "275/65 R18"),
    "van": ("205/65 R16C", "215/65 R16C", "235/65 R16C", "235/60 R17C"),
}


def tyre_radius_width(designation: str) -> tuple[float, float]:
    """(outer radius, section width) in metres of an ISO tyre size such as '205/55 R16'."""
    size, rim = designation.replace("C", "").split(" R")
    w_mm, aspect = size.split("/")
    width = float(w_mm) / 1000
    return float(rim) * 0.0254 / 2 + width * float(aspect) / 100, width


@dataclass(frozen=True)
class TypeSpec:
    """Sampling ranges (lo, hi) of one vehicle type; heights marked 'h' are fractions of height."""

    name: str
    ground_clearance: tuple[float, float]
    front_overhang: tuple[float, float]
    hood_length_frac: tuple[float, float]
    """Hood length as a fraction of the overall length."""
    hood_front_h: tuple[float, float]
    cowl_h: tuple[float, float]
    belt_above_cowl_h: tuple[float, float]
    windshield_rake: tuple[float, float]
    rear_window_rake: tuple[float, float]
    deck_h: tuple[float, float]
    deck_length: tuple[float, float]
    """Metres; a fraction of the length when ``deck_is_frac``."""
    rear_top_below_deck_h: tuple[float, float]
    roof_width_ratio: tuple[float, float]
    roof_crown: tuple[float, float]
    front_slope: tuple[float, float]
    rear_slope: tuple[float, float]
    mirror_out: tuple[float, float]
    deck_is_frac: bool = False

    @property
    def examples(self) -> tuple[tuple[str, float, float, float, float], ...]:
        return TYPE_EXAMPLES[self.name]

    def dim_range(self, col: int) -> tuple[float, float]:
        """(min, max) over the type's examples of column 1 length, 2 width, 3 height, 4 wheelbase."""
        vals = [e[col] for e in self.examples]
        return min(vals), max(vals)

    def wheel_range(self) -> tuple[tuple[float, float], tuple[float, float]]:
        rw = [tyre_radius_width(t) for t in TYPE_TYRES[self.name]]
        r = [a for a, _ in rw]
        w = [b for _, b in rw]
        return (min(r), max(r)), (min(w), max(w))


TYPE_SPECS: dict[str, TypeSpec] = {
    "coupe": TypeSpec("coupe", ground_clearance=(0.10, 0.13), front_overhang=(0.82, 1.0),
                      hood_length_frac=(0.29, 0.33), hood_front_h=(0.54, 0.60), cowl_h=(0.66, 0.71),
                      belt_above_cowl_h=(0.0, 0.02), windshield_rake=(22, 27), rear_window_rake=(16, 22),
                      deck_h=(0.70, 0.75), deck_length=(0.06, 0.10), rear_top_below_deck_h=(0.01, 0.04),
                      roof_width_ratio=(0.72, 0.80), roof_crown=(0.025, 0.04), front_slope=(0.10, 0.2),
                      rear_slope=(0.05, 0.12), mirror_out=(0.13, 0.17), deck_is_frac=True),
    "hatchback": TypeSpec("hatchback", ground_clearance=(0.13, 0.16), front_overhang=(0.70, 0.90),
                          hood_length_frac=(0.22, 0.27), hood_front_h=(0.48, 0.54), cowl_h=(0.62, 0.67),
                          belt_above_cowl_h=(0.0, 0.03), windshield_rake=(26, 32),
                          rear_window_rake=(45, 60), deck_h=(0.62, 0.69), deck_length=(0.03, 0.08),
                          rear_top_below_deck_h=(0.14, 0.2), roof_width_ratio=(0.76, 0.84),
                          roof_crown=(0.025, 0.04), front_slope=(0.12, 0.2), rear_slope=(0.03, 0.08),
                          mirror_out=(0.13, 0.17)),
    "notchback": TypeSpec("notchback", ground_clearance=(0.13, 0.16), front_overhang=(0.85, 1.05),
                          hood_length_frac=(0.27, 0.31), hood_front_h=(0.50, 0.55), cowl_h=(0.65, 0.70),
                          belt_above_cowl_h=(0.0, 0.03), windshield_rake=(25, 30),
                          rear_window_rake=(22, 30), deck_h=(0.70, 0.75), deck_length=(0.17, 0.21),
                          rear_top_below_deck_h=(0.01, 0.04), roof_width_ratio=(0.74, 0.82),
                          roof_crown=(0.025, 0.04), front_slope=(0.12, 0.2), rear_slope=(0.06, 0.12),
                          mirror_out=(0.14, 0.18), deck_is_frac=True),
    "suv": TypeSpec("suv", ground_clearance=(0.18, 0.23), front_overhang=(0.85, 1.05),
                    hood_length_frac=(0.25, 0.29), hood_front_h=(0.53, 0.58), cowl_h=(0.60, 0.66),
                    belt_above_cowl_h=(0.0, 0.03), windshield_rake=(28, 35), rear_window_rake=(55, 70),
                    deck_h=(0.60, 0.68), deck_length=(0.03, 0.08), rear_top_below_deck_h=(0.10, 0.16),
                    roof_width_ratio=(0.80, 0.88), roof_crown=(0.02, 0.035), front_slope=(0.12, 0.22),
                    rear_slope=(0.03, 0.08), mirror_out=(0.15, 0.19)),
    "mpv": TypeSpec("mpv", ground_clearance=(0.14, 0.17), front_overhang=(0.88, 1.05),
                    hood_length_frac=(0.18, 0.22), hood_front_h=(0.45, 0.51), cowl_h=(0.55, 0.61),
                    belt_above_cowl_h=(0.0, 0.03), windshield_rake=(28, 33), rear_window_rake=(55, 68),
                    deck_h=(0.56, 0.62), deck_length=(0.02, 0.06), rear_top_below_deck_h=(0.10, 0.16),
                    roof_width_ratio=(0.82, 0.88), roof_crown=(0.02, 0.035), front_slope=(0.12, 0.22),
                    rear_slope=(0.03, 0.07), mirror_out=(0.15, 0.19)),
    "pickup": TypeSpec("pickup", ground_clearance=(0.22, 0.28), front_overhang=(0.85, 1.05),
                       hood_length_frac=(0.28, 0.32), hood_front_h=(0.56, 0.62), cowl_h=(0.62, 0.67),
                       belt_above_cowl_h=(0.0, 0.02), windshield_rake=(30, 36), rear_window_rake=(80, 87),
                       deck_h=(0.62, 0.67), deck_length=(0.27, 0.31), rear_top_below_deck_h=(0.0, 0.02),
                       roof_width_ratio=(0.82, 0.88), roof_crown=(0.02, 0.035), front_slope=(0.08, 0.16),
                       rear_slope=(0.02, 0.05), mirror_out=(0.17, 0.21), deck_is_frac=True),
    "van": TypeSpec("van", ground_clearance=(0.15, 0.19), front_overhang=(0.85, 1.05),
                    hood_length_frac=(0.15, 0.19), hood_front_h=(0.42, 0.48), cowl_h=(0.50, 0.56),
                    belt_above_cowl_h=(0.0, 0.03), windshield_rake=(34, 44), rear_window_rake=(80, 87),
                    deck_h=(0.52, 0.58), deck_length=(0.01, 0.04), rear_top_below_deck_h=(0.10, 0.16),
                    roof_width_ratio=(0.86, 0.92), roof_crown=(0.02, 0.035), front_slope=(0.10, 0.2),
                    rear_slope=(0.02, 0.05), mirror_out=(0.19, 0.24)),
}
assert tuple(TYPE_SPECS) == VEHICLE_TYPES


@dataclass(frozen=True)
class LibraryVehicle:
    """One procedural vehicle of the library."""

    name: str
    """Unique, e.g. 'suv_007'."""
    vehicle_type: str
    """One of VEHICLE_TYPES."""
    params: VehicleParams


def sample_params(vehicle_type: str, rng: np.random.Generator, max_tries: int = 200) -> VehicleParams:
    """Draw one valid parameter set of ``vehicle_type`` (see the module docstring)."""
    spec = TYPE_SPECS[vehicle_type]
    (r_lo, r_hi), (w_lo, w_hi) = spec.wheel_range()

    def uni(r):
        return float(rng.uniform(r[0], r[1]))

    for _ in range(max_tries):
        size = rng.uniform()

        def dim(col, size=size):
            lo, hi = spec.dim_range(col)
            t = float(np.clip(size + 0.2 * rng.standard_normal(), 0.0, 1.0))
            return lo + t * (hi - lo)

        L, W, H, WB = dim(1), dim(2), dim(3), dim(4)
        t_w = float(np.clip(size + 0.25 * rng.standard_normal(), 0, 1))
        wheel_radius = r_lo + t_w * (r_hi - r_lo)
        tyre_width = w_lo + float(np.clip(t_w + 0.2 * rng.standard_normal(), 0, 1)) * (w_hi - w_lo)
        cowl = uni(spec.cowl_h) * H
        deck = uni(spec.deck_h) * H
        deck_len = uni(spec.deck_length) * (L if spec.deck_is_frac else 1.0)
        p = VehicleParams(
            length=L, width=W, height=H, wheelbase=WB, front_overhang=uni(spec.front_overhang),
            wheel_radius=wheel_radius, tyre_width=tyre_width, wheel_inset=float(rng.uniform(0.02, 0.05)),
            ground_clearance=uni(spec.ground_clearance), hood_length=uni(spec.hood_length_frac) * L,
            hood_front_height=uni(spec.hood_front_h) * H, cowl_height=cowl,
            beltline_height=cowl + uni(spec.belt_above_cowl_h) * H,
            windshield_rake=uni(spec.windshield_rake), rear_window_rake=uni(spec.rear_window_rake),
            deck_height=deck, deck_length=deck_len,
            rear_top_height=deck - uni(spec.rear_top_below_deck_h) * H,
            roof_width_ratio=uni(spec.roof_width_ratio), roof_crown=uni(spec.roof_crown),
            front_slope=uni(spec.front_slope), rear_slope=uni(spec.rear_slope),
            nose_round=float(rng.uniform(0.06, 0.12)), tail_round=float(rng.uniform(0.04, 0.09)),
            corner_inset=float(rng.uniform(0.06, 0.12)), mirror_out=uni(spec.mirror_out))
        if not p.check():
            return p
    raise RuntimeError(f"could not draw a valid {vehicle_type} in {max_tries} tries")


def sample_library(per_type: int = 30, seed: int = 0) -> list[LibraryVehicle]:
    """``per_type`` vehicles of each of the seven types, deterministic for a seed.

    Each type draws from its own generator (seeded from ``seed`` and the type), so adding a type
    or changing one type's ranges leaves the other types' vehicles unchanged.
    """
    out = []
    for ti, t in enumerate(VEHICLE_TYPES):
        rng = np.random.default_rng([seed, ti])
        for n in range(per_type):
            out.append(LibraryVehicle(f"{t}_{n:03d}", t, sample_params(t, rng)))
    return out


def holdout_split(library: list[LibraryVehicle], every: int = 10) -> tuple[list[int], list[int]]:
    """(train indices, held-out indices): every ``every``-th vehicle of each type is held out."""
    train, held = [], []
    counts: dict[str, int] = {}
    for idx, v in enumerate(library):
        c = counts.get(v.vehicle_type, 0)
        counts[v.vehicle_type] = c + 1
        (held if c % every == every - 1 else train).append(idx)
    return train, held
