"""A traffic scene as OpenSCENARIO 1.x XML (.xosc): each track replays its trajectory.

One ``ScenarioObject`` per track (a ``Vehicle`` with its bounding box and its asset in a
``model3d`` property); ``Init`` teleports it to its first pose; an ``Event`` runs a
``FollowTrajectoryAction`` whose ``Polyline`` vertices carry times (``TimeReference/Timing``,
absolute, scale 1, offset 0: vertex time = simulation time). Simulation time 0 is the scene's first
frame: time = (frame index - first frame) / fps. ``WorldPosition`` uses our world frame directly
(OpenSCENARIO's is ISO 8855: x forward, y left, z up, metres) with heading, pitch, roll from
R = Rz(h) Ry(p) Rx(r); headings are unwrapped along a track so a polyline never spins through 2 pi.
Visibility follows the track's life as in the USD scene: a ``VisibilityAction`` in ``Init`` hides
a track that starts later, timed events show it at its first frame and hide it after its last.

The document is written for revision 1.0 and is also valid under 1.1 - 1.3 (only elements common
to all of them are used), checked against the ASAM XSDs in the tests.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from assets_out.metadata import asset_name
from core.fsio import check_output_file, write_bytes_atomic
from core.types import Track, TrafficScene

# OpenSCENARIO vehicleCategory per vehicle type.
VEHICLE_CATEGORY = {"coupe": "car", "hatchback": "car", "notchback": "car", "suv": "car", "mpv": "car",
                    "pickup": "car", "van": "van"}


@dataclass(frozen=True)
class XoscConfig:
    """Options of the OpenSCENARIO writer."""

    rev_minor: int = 0
    """FileHeader revMinor (revMajor is 1). The content is the same for 0..3."""
    author: str = "permo-capture"
    """FileHeader author."""
    max_speed_mps: float = 70.0
    """Vehicle Performance maxSpeed, m/s (a replayed trajectory does not use it)."""
    wheel_diameter_m: float = 0.65
    """Axle wheel diameter, m (the model's wheels are not measured here)."""


def _fmt(x: float) -> str:
    return repr(float(round(float(x), 9)))


def hpr(quaternions_xyzw: np.ndarray) -> np.ndarray:
    """(K, 3) heading, pitch, roll (rad) of world <- vehicle rotations, heading unwrapped over K."""
    zyx = Rotation.from_quat(np.asarray(quaternions_xyzw, dtype=np.float64)).as_euler("ZYX")
    zyx[:, 0] = np.unwrap(zyx[:, 0])
    return zyx


def _world_position(parent: ET.Element, t: np.ndarray, a: np.ndarray) -> None:
    ET.SubElement(ET.SubElement(parent, "Position"), "WorldPosition", x=_fmt(t[0]), y=_fmt(t[1]), z=_fmt(t[2]),
                  h=_fmt(a[0]), p=_fmt(a[1]), r=_fmt(a[2]))


def _sim_time_trigger(parent: ET.Element, tag: str, name: str, value: float) -> None:
    cond = ET.SubElement(ET.SubElement(ET.SubElement(parent, tag), "ConditionGroup"), "Condition",
                         name=name, delay="0", conditionEdge="rising")
    ET.SubElement(ET.SubElement(cond, "ByValueCondition"), "SimulationTimeCondition",
                  value=_fmt(value), rule="greaterThan")


def _visibility(parent: ET.Element, visible: bool) -> None:
    flag = "true" if visible else "false"
    ET.SubElement(ET.SubElement(parent, "PrivateAction"), "VisibilityAction", graphics=flag, traffic=flag,
                  sensors=flag)


def _visibility_event(maneuver: ET.Element, name: str, visible: bool, after_s: float) -> None:
    # priority "parallel": an "overwrite" event would stop the running trajectory event of the maneuver.
    event = ET.SubElement(maneuver, "Event", name=name, priority="parallel")
    _visibility(ET.SubElement(event, "Action", name=f"{name}_action"), visible)
    _sim_time_trigger(event, "StartTrigger", f"{name}_time", after_s)


def _vehicle(parent: ET.Element, track: Track, model3d: str | None, cfg: XoscConfig) -> None:
    length, width, height = (round(float(d), 6) for d in track.dimensions_lwh)  # float32 -> clean decimals
    veh = ET.SubElement(parent, "Vehicle", name=track.vehicle_type,
                        vehicleCategory=VEHICLE_CATEGORY[track.vehicle_type])
    ET.SubElement(veh, "ParameterDeclarations")
    ET.SubElement(veh, "Performance", maxSpeed=_fmt(cfg.max_speed_mps), maxAcceleration="10.0",
                  maxDeceleration="10.0")
    box = ET.SubElement(veh, "BoundingBox")
    # The vehicle origin is the bottom-face centre, so the box centre is half a height above it.
    ET.SubElement(box, "Center", x="0.0", y="0.0", z=_fmt(height / 2))
    ET.SubElement(box, "Dimensions", width=_fmt(width), length=_fmt(length), height=_fmt(height))
    axles = ET.SubElement(veh, "Axles")
    r = cfg.wheel_diameter_m / 2
    ET.SubElement(axles, "FrontAxle", maxSteering="0.5", wheelDiameter=_fmt(cfg.wheel_diameter_m),
                  trackWidth=_fmt(width * 0.85), positionX=_fmt(length * 0.3), positionZ=_fmt(r))
    ET.SubElement(axles, "RearAxle", maxSteering="0.0", wheelDiameter=_fmt(cfg.wheel_diameter_m),
                  trackWidth=_fmt(width * 0.85), positionX=_fmt(-length * 0.3), positionZ=_fmt(r))
    props = ET.SubElement(veh, "Properties")
    ET.SubElement(props, "Property", name="permo:trackId", value=str(int(track.track_id)))
    ET.SubElement(props, "Property", name="permo:confidence", value=_fmt(track.confidence))
    if model3d:
        ET.SubElement(props, "Property", name="model3d", value=model3d)


def scenario_element(scene: TrafficScene, model3d: dict[int, str] | None = None,
                     cfg: XoscConfig = XoscConfig()) -> ET.Element:
    """The OpenSCENARIO root element; ``model3d`` maps track id to an asset path for each vehicle."""
    model3d = model3d or {}
    t0 = int(scene.frame_indices[0])
    end_s = (int(scene.frame_indices[-1]) - t0) / scene.fps
    root = ET.Element("OpenSCENARIO")
    ET.SubElement(root, "FileHeader", revMajor="1", revMinor=str(cfg.rev_minor),
                  date=datetime.now(UTC).replace(microsecond=0).isoformat().replace("+00:00", ""),
                  description=f"Traffic captured by permo-capture from {scene.source or 'a video'}",
                  author=cfg.author)
    ET.SubElement(root, "ParameterDeclarations")
    ET.SubElement(root, "CatalogLocations")
    ET.SubElement(root, "RoadNetwork")
    entities = ET.SubElement(root, "Entities")
    for track in scene.tracks:
        _vehicle(ET.SubElement(entities, "ScenarioObject", name=asset_name(track)), track,
                 model3d.get(track.track_id), cfg)

    board = ET.SubElement(root, "Storyboard")
    actions = ET.SubElement(ET.SubElement(board, "Init"), "Actions")
    for track in scene.tracks:
        a = hpr(track.quaternions_xyzw[:1])[0]
        priv = ET.SubElement(actions, "Private", entityRef=asset_name(track))
        _world_position(ET.SubElement(ET.SubElement(priv, "PrivateAction"), "TeleportAction"),
                        track.translations[0], a)
        if int(track.frame_indices[0]) > t0:  # not in the video yet: hidden until its first frame
            _visibility(priv, False)
    story = ET.SubElement(board, "Story", name="capture")
    ET.SubElement(story, "ParameterDeclarations")
    act = ET.SubElement(story, "Act", name="replay")
    for track in scene.tracks:
        name = asset_name(track)
        group = ET.SubElement(act, "ManeuverGroup", maximumExecutionCount="1", name=f"{name}_group")
        ET.SubElement(ET.SubElement(group, "Actors", selectTriggeringEntities="false"), "EntityRef", entityRef=name)
        maneuver = ET.SubElement(group, "Maneuver", name=f"{name}_maneuver")
        event = ET.SubElement(maneuver, "Event", name=f"{name}_event", priority="overwrite")
        action = ET.SubElement(event, "Action", name=f"{name}_follow")
        follow = ET.SubElement(ET.SubElement(ET.SubElement(action, "PrivateAction"), "RoutingAction"),
                               "FollowTrajectoryAction")
        traj = ET.SubElement(follow, "Trajectory", name=f"{name}_trajectory", closed="false")
        ET.SubElement(traj, "ParameterDeclarations")
        poly = ET.SubElement(ET.SubElement(traj, "Shape"), "Polyline")
        angles = hpr(track.quaternions_xyzw)
        for f, t, a in zip(track.frame_indices, track.translations, angles):
            _world_position(ET.SubElement(poly, "Vertex", time=_fmt((int(f) - t0) / scene.fps)), t, a)
        ET.SubElement(ET.SubElement(follow, "TimeReference"), "Timing", domainAbsoluteRelative="absolute",
                      scale="1.0", offset="0.0")
        ET.SubElement(follow, "TrajectoryFollowingMode", followingMode="position")
        _sim_time_trigger(event, "StartTrigger", f"{name}_start", 0.0)
        # Visibility follows the track's life as in the USD scene; conditions fire half a frame early
        # because SimulationTimeCondition only offers "greaterThan" in 1.0.
        first, last = int(track.frame_indices[0]), int(track.frame_indices[-1])
        half = 0.5 / scene.fps
        if first > t0:
            _visibility_event(maneuver, f"{name}_appear", True, (first - t0) / scene.fps - half)
        if last < int(scene.frame_indices[-1]):
            _visibility_event(maneuver, f"{name}_disappear", False, (last + 1 - t0) / scene.fps - half)
    _sim_time_trigger(act, "StartTrigger", "replay_start", 0.0)
    _sim_time_trigger(board, "StopTrigger", "clip_end", end_s)
    return root


def scenario_bytes(scene: TrafficScene, model3d: dict[int, str] | None = None, cfg: XoscConfig = XoscConfig()) -> bytes:
    root = scenario_element(scene, model3d, cfg)
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


def write_xosc(scene: TrafficScene, out_path: str | os.PathLike, model3d: dict[int, str] | None = None,
               overwrite: bool = False, cfg: XoscConfig = XoscConfig()) -> Path:
    """Write the scenario atomically."""
    out = check_output_file(out_path, overwrite=overwrite)
    return write_bytes_atomic(out, scenario_bytes(scene, model3d, cfg))


def schema_path(revision: str = "1.0.0") -> Path:
    """The official ASAM OpenSCENARIO XSD of ``revision`` ('1.0.0' .. '1.3.0'), as shipped by the
    PyPI package asam-qc-openscenarioxml (a dev dependency). Raises ImportError if it is absent."""
    import importlib.util

    spec = importlib.util.find_spec("qc_openscenario")  # located, not imported (its imports are heavy)
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("asam-qc-openscenarioxml is not installed (pip install -e .[dev])")
    path = Path(spec.submodule_search_locations[0]) / "schema" / revision / "OpenSCENARIO.xsd"
    if not path.is_file():
        raise ImportError(f"no OpenSCENARIO {revision} schema at {path}")
    return path


def validate_xosc(path: str | os.PathLike, revision: str = "1.0.0") -> list[str]:
    """Schema errors of an .xosc file against the ASAM XSD (empty list: valid). Needs lxml."""
    from lxml import etree

    schema = etree.XMLSchema(etree.parse(str(schema_path(revision))))
    try:
        doc = etree.parse(str(path))
    except etree.XMLSyntaxError as e:
        return [f"not well-formed XML: {e}"]
    if schema.validate(doc):
        return []
    return [f"line {e.line}: {e.message}" for e in schema.error_log]
