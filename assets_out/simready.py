"""What a simulator reads from a vehicle asset besides its mesh: semantic labels and rigid-body physics.

Semantic labels use the UsdSemantics schema (``SemanticsLabelsAPI``, multiple-apply, one instance
per taxonomy; the labels are the token array ``semantics:labels:<taxonomy>``):

* on the vehicle's root prim: taxonomy ``class`` = ``["vehicle", <vehicle class>]`` (car, van, truck,
  bus: :func:`assets_out.metadata.vehicle_class`) and taxonomy ``vehicle_type`` = ``[<body type>]`` (coupe ... van);
* on each part ``GeomSubset`` of the ``Body``: taxonomy ``class`` = ``[<part class>]`` (wheel, door,
  window, body, chassis: :data:`PART_CLASS`) and taxonomy ``part`` = ``[<part name>]``.

The 18-part layout has no separate lamp or mirror parts (lamps are painted on the front and rear
faces' texture), so no subset carries a ``lamp`` label.

Physics uses UsdPhysics: ``RigidBodyAPI`` and ``MassAPI`` on the root prim, ``CollisionAPI`` with a
convex-hull ``MeshCollisionAPI`` approximation on the ``Body``. The mass (kg) is the bounding box's
volume times the vehicle class's bulk density (:data:`BULK_DENSITY_KG_PER_M3`); the inertia is that of
a solid box of the same size and mass, centred :data:`CENTRE_OF_MASS_HEIGHT_FRACTION` of the height
above the pivot (vehicle frame: x forward, z up, origin on the ground at the box's centre).
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, UsdSemantics

from assets_out.metadata import vehicle_class
from core.types import Track

CLASS_TAXONOMY = "class"
"""Taxonomy (SemanticsLabelsAPI instance name) of the coarse class labels."""
TYPE_TAXONOMY = "vehicle_type"
"""Taxonomy of the vehicle's body type."""
PART_TAXONOMY = "part"
"""Taxonomy of a GeomSubset's part name."""

VEHICLE_LABEL = "vehicle"
"""The first class label of every vehicle."""

PART_CLASS: dict[str, str] = {
    "front_face": "body", "hood": "body", "front_windshield": "window", "roof": "body",
    "rear_windshield": "window", "trunk": "body", "rear_face": "body",
    "left_front_fender": "body", "right_front_fender": "body", "left_doors": "door", "right_doors": "door",
    "left_rear_quarter": "body", "right_rear_quarter": "body", "chassis": "chassis",
    "wheel_front_left": "wheel", "wheel_front_right": "wheel", "wheel_rear_left": "wheel",
    "wheel_rear_right": "wheel",
}
"""Semantic class of each of the 18 parts."""

BULK_DENSITY_KG_PER_M3: dict[str, float] = {"car": 125.0, "van": 105.0, "truck": 130.0, "bus": 95.0}
"""Kerb mass per cubic metre of bounding box, by vehicle class. From typical kerb masses and outer
dimensions: a 4.5 x 1.8 x 1.45 m saloon of 1450 kg (124 kg/m3), a 4.7 x 1.9 x 1.7 m SUV of 1950 kg
(128), a 5.3 x 2.0 x 2.3 m panel van of 2200 kg (104), a 10 x 2.5 x 3.5 m rigid box truck of 11 t
(126) and a 12 x 2.55 x 3.2 m city bus of 11.5 t (110, lower still for the long low-floor kind)."""

CENTRE_OF_MASS_HEIGHT_FRACTION = 0.4
"""Centre of mass height over the vehicle's height: vehicles are bottom-heavy (engine, chassis)."""

MASS_RANGE_KG = (500.0, 40000.0)
"""Masses are clamped to this range (a degenerate or absurd fitted size stays plausible)."""


def vehicle_mass_kg(vehicle_cls: str, dimensions_lwh) -> float:
    """Mass (kg) of a vehicle of class ``vehicle_cls`` and size ``dimensions_lwh`` (m)."""
    volume = float(np.prod(np.asarray(dimensions_lwh, dtype=np.float64)))
    return float(np.clip(BULK_DENSITY_KG_PER_M3[vehicle_cls] * volume, *MASS_RANGE_KG))


def box_inertia(mass_kg: float, dimensions_lwh) -> np.ndarray:
    """(3,) principal moments (kg m2) of a solid box of mass ``mass_kg`` and size L, W, H about its
    centre, along the vehicle frame's x, y, z."""
    l, w, h = (float(d) for d in dimensions_lwh)
    return mass_kg / 12.0 * np.array([w * w + h * h, l * l + h * h, l * l + w * w])


def set_labels(prim: Usd.Prim, taxonomy: str, labels: list[str]) -> None:
    """Apply ``SemanticsLabelsAPI:<taxonomy>`` to ``prim`` with these labels."""
    api = UsdSemantics.LabelsAPI.Apply(prim, taxonomy)
    api.CreateLabelsAttr().Set(labels)


def label_vehicle(root: Usd.Prim, subsets: list[UsdGeom.Subset], track: Track) -> None:
    """Semantic labels of a vehicle: class and type on ``root``, part class and name per subset."""
    set_labels(root, CLASS_TAXONOMY, [VEHICLE_LABEL, vehicle_class(track)])
    set_labels(root, TYPE_TAXONOMY, [track.vehicle_type])
    for subset in subsets:
        name = subset.GetPrim().GetName()
        set_labels(subset.GetPrim(), CLASS_TAXONOMY, [PART_CLASS[name]])
        set_labels(subset.GetPrim(), PART_TAXONOMY, [name])


def add_vehicle_physics(root: Usd.Prim, body: UsdGeom.Mesh, track: Track) -> float:
    """Rigid body with mass and inertia on ``root``, convex-hull collider on ``body``; returns the mass."""
    UsdPhysics.RigidBodyAPI.Apply(root)
    lwh = np.asarray(track.dimensions_lwh, dtype=np.float64)
    mass = vehicle_mass_kg(vehicle_class(track), lwh)
    mass_api = UsdPhysics.MassAPI.Apply(root)
    mass_api.CreateMassAttr(mass)
    mass_api.CreateCenterOfMassAttr(Gf.Vec3f(0.0, 0.0, float(CENTRE_OF_MASS_HEIGHT_FRACTION * lwh[2])))
    mass_api.CreateDiagonalInertiaAttr(Gf.Vec3f(*box_inertia(mass, lwh).tolist()))
    mass_api.CreatePrincipalAxesAttr(Gf.Quatf(1.0, 0.0, 0.0, 0.0))
    UsdPhysics.CollisionAPI.Apply(body.GetPrim())
    UsdPhysics.MeshCollisionAPI.Apply(body.GetPrim()).CreateApproximationAttr(UsdPhysics.Tokens.convexHull)
    return mass


def make_kinematic(prim: Usd.Prim) -> None:
    """Author ``physics:kinematicEnabled = true`` on a referenced vehicle: a replayed trajectory drives
    the body (its time-sampled xformOps), the solver does not."""
    prim.CreateAttribute("physics:kinematicEnabled", Sdf.ValueTypeNames.Bool).Set(True)


def define_physics_scene(stage: Usd.Stage, path: Sdf.Path, ground: Usd.Prim | None) -> None:
    """A ``PhysicsScene`` with gravity along -Z (9.81 m/s2) and, if given, the ground as a collider."""
    scene = UsdPhysics.Scene.Define(stage, path)
    scene.CreateGravityDirectionAttr(Gf.Vec3f(0.0, 0.0, -1.0))
    scene.CreateGravityMagnitudeAttr(9.81)
    if ground is not None:
        UsdPhysics.CollisionAPI.Apply(ground)

