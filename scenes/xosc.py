"""A traffic scene as OpenSCENARIO (.xosc), written with scenariogeneration: each track replays its
trajectory on the scene's OpenDRIVE road (:mod:`scenes.road_network`).

One ``ScenarioObject`` per track (a ``Vehicle`` with its category from the vehicle class: car, van,
truck or bus, its bounding box, mass and asset as ``model3d``); ``Init`` teleports it to its first
pose; an ``Event`` runs a ``FollowTrajectoryAction`` whose ``Polyline`` vertices carry times
(``TimeReference/Timing``, absolute, scale 1, offset 0: vertex time = simulation time). Simulation
time 0 is the scene's first frame: time = (frame index - first frame) / fps.

Positions lie on the road: every pose is a ``RoadPosition`` on road :data:`~scenes.road_network.ROAD_ID`
of the ``RoadNetwork``'s ``LogicFile``: s along its reference line, t to its left (metres), and an
orientation relative to the road (heading minus the reference line's heading, unwrapped along a
track so a polyline never spins through 2 pi; pitch and roll, the road being level). The vehicle
stands on the road surface: the track's own height above the ground (centimetres at most) is not
kept. Angles come from R_world_from_vehicle = Rz(h) Ry(p) Rx(r) (ISO 8855 like our world).
Visibility follows the track's life as in the USD scene: a ``VisibilityAction`` in ``Init`` hides a
track that starts later, timed events show it at its first frame and hide it after its last.

Revision: OpenSCENARIO 1.2 (``XoscConfig.rev_minor``; 1.3 also), checked with the ASAM checkers.
scenariogeneration is imported inside the functions that use it: importing it takes seconds (it
loads its esmini runner), which every command importing the exporters would pay otherwise.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from assets_out.metadata import asset_name, vehicle_class
from assets_out.simready import vehicle_mass_kg
from core.errors import InputError
from core.fsio import check_output_file, write_bytes_atomic
from core.types import Track, TrafficScene
from scenes.road_network import ROAD_ID, RoadLayout, reference_points, road_coordinates, xml_bytes

XOSC_REVISIONS = (2, 3)
"""OpenSCENARIO 1.x minor revisions written (the ASAM checker skips its reference checks below 1.2)."""


@dataclass(frozen=True)
class XoscConfig:
    """Options of the OpenSCENARIO writer."""

    rev_minor: int = 2
    """FileHeader revMinor (revMajor is 1), one of XOSC_REVISIONS; the content is the same for both."""
    author: str = "permo-capture"
    """FileHeader author."""
    max_speed_mps: float = 70.0
    """Vehicle Performance maxSpeed, m/s (a replayed trajectory does not use it)."""
    wheel_diameter_m: float = 0.65
    """Axle wheel diameter, m (the model's wheels are not measured here)."""


def hpr(quaternions_xyzw: np.ndarray) -> np.ndarray:
    """(K, 3) heading, pitch, roll (rad) of world <- vehicle rotations, heading unwrapped over K."""
    zyx = Rotation.from_quat(np.asarray(quaternions_xyzw, dtype=np.float64)).as_euler("ZYX")
    zyx[:, 0] = np.unwrap(zyx[:, 0])
    return zyx


def road_poses(track: Track, road: RoadLayout) -> np.ndarray:
    """(K, 5) s, t (metres) and heading relative to the road, pitch, roll (rad) of a track's states."""
    st = road_coordinates(road, np.asarray(track.translations, dtype=np.float64)[:, :2])
    angles = hpr(track.quaternions_xyzw)
    rel = np.unwrap(angles[:, 0] - reference_points(road, st[:, 0])[:, 2])
    rel -= 2 * np.pi * np.round(rel[0] / (2 * np.pi))  # the first heading in (-pi, pi]
    return np.concatenate([st, rel[:, None], angles[:, 1:]], axis=1)


def _road_position(pose: np.ndarray):
    from scenariogeneration import xosc

    s, t, h, p, r = (round(float(v), 9) for v in pose)
    return xosc.RoadPosition(s, t, ROAD_ID, xosc.Orientation(h, p, r, xosc.ReferenceContext.relative))


def _time_trigger(name: str, value: float, point: str = "start"):
    """A trigger when simulation time passes ``value`` (s); ``point``: 'start' or 'stop' trigger."""
    from scenariogeneration import xosc

    return xosc.ValueTrigger(name, 0, xosc.ConditionEdge.rising,
                             xosc.SimulationTimeCondition(round(float(value), 9), xosc.Rule.greaterThan), point)


def _vehicle(track: Track, model3d: str | None, cfg: XoscConfig):
    from scenariogeneration import xosc

    length, width, height = (round(float(d), 6) for d in track.dimensions_lwh)  # float32 -> clean decimals
    cls = vehicle_class(track)
    # The vehicle origin is the bottom-face centre, so the box centre is half a height above it.
    box = xosc.BoundingBox(width, length, height, 0.0, 0.0, height / 2)
    r = cfg.wheel_diameter_m / 2
    front = xosc.Axle(0.5, cfg.wheel_diameter_m, width * 0.85, length * 0.3, r)
    rear = xosc.Axle(0.0, cfg.wheel_diameter_m, width * 0.85, -length * 0.3, r)
    veh = xosc.Vehicle(track.vehicle_type, getattr(xosc.VehicleCategory, cls), box, front, rear,
                       cfg.max_speed_mps, 10.0, 10.0, mass=round(vehicle_mass_kg(cls, (length, width, height)), 3),
                       model3d=model3d)
    veh.add_property("permo:trackId", str(int(track.track_id)))
    veh.add_property("permo:confidence", repr(round(float(track.confidence), 9)))
    return veh


def _visibility_event(name: str, visible: bool, after_s: float):
    from scenariogeneration import xosc

    # priority "parallel": an overriding event would stop the running trajectory event of the maneuver.
    event = xosc.Event(name, xosc.Priority.parallel)
    event.add_action(f"{name}_action", xosc.VisibilityAction(visible, visible, visible))
    event.add_trigger(_time_trigger(f"{name}_time", after_s))
    return event


def _maneuver_group(scene: TrafficScene, track: Track, road: RoadLayout):
    from scenariogeneration import xosc

    name, fps, t0 = asset_name(track), scene.fps, int(scene.frame_indices[0])
    poses = road_poses(track, road)
    times = [round((int(f) - t0) / fps, 9) for f in track.frame_indices]
    if len(times) == 1:  # a polyline needs two vertices: a one-frame track stands for one frame
        times, poses = [times[0], times[0] + 1.0 / fps], np.repeat(poses, 2, axis=0)
    traj = xosc.Trajectory(f"{name}_trajectory", False)
    traj.add_shape(xosc.Polyline(times, [_road_position(p) for p in poses]))
    follow = xosc.FollowTrajectoryAction(traj, xosc.FollowingMode.position, xosc.ReferenceContext.absolute, 1.0, 0.0)
    event = xosc.Event(f"{name}_event", xosc.Priority.override)
    event.add_action(f"{name}_follow", follow)
    event.add_trigger(_time_trigger(f"{name}_start", 0.0))
    maneuver = xosc.Maneuver(f"{name}_maneuver")
    maneuver.add_event(event)
    # Visibility follows the track's life as in the USD scene; conditions fire half a frame early so a
    # simulator stepping at the video's rate shows the vehicle on its first frame.
    first, last, half = int(track.frame_indices[0]), int(track.frame_indices[-1]), 0.5 / fps
    if first > t0:
        maneuver.add_event(_visibility_event(f"{name}_appear", True, (first - t0) / fps - half))
    if last < int(scene.frame_indices[-1]):
        maneuver.add_event(_visibility_event(f"{name}_disappear", False, (last + 1 - t0) / fps - half))
    group = xosc.ManeuverGroup(f"{name}_group")
    group.add_actor(name)
    group.add_maneuver(maneuver)
    return group, poses[0]


def scenario(scene: TrafficScene, road: RoadLayout, road_file: str, model3d: dict[int, str] | None = None,
             cfg: XoscConfig = XoscConfig()):
    """The scenariogeneration ``Scenario`` of a scene on ``road`` (written as ``road_file``, a path
    relative to the .xosc); ``model3d`` maps track id to an asset path for each vehicle."""
    from scenariogeneration import xosc

    if cfg.rev_minor not in XOSC_REVISIONS:
        raise InputError(f"OpenSCENARIO 1.{cfg.rev_minor} is not written; use 1.{XOSC_REVISIONS[0]} or later")
    model3d = model3d or {}
    t0 = int(scene.frame_indices[0])
    entities, init = xosc.Entities(), xosc.Init()
    act = xosc.Act("replay", _time_trigger("replay_start", 0.0))
    for track in scene.tracks:
        name = asset_name(track)
        entities.add_scenario_object(name, _vehicle(track, model3d.get(track.track_id), cfg))
        group, first_pose = _maneuver_group(scene, track, road)
        act.add_maneuver_group(group)
        init.add_init_action(name, xosc.TeleportAction(_road_position(first_pose)))
        if int(track.frame_indices[0]) > t0:  # not in the video yet: hidden until its first frame
            init.add_init_action(name, xosc.VisibilityAction(False, False, False))
    story = xosc.Story("capture")
    story.add_act(act)
    end_s = (int(scene.frame_indices[-1]) - t0) / scene.fps
    board = xosc.StoryBoard(init, _time_trigger("clip_end", end_s, "stop"))
    board.add_story(story)
    return xosc.Scenario(f"Traffic captured by permo-capture from {scene.source or 'a video'}", cfg.author,
                         xosc.ParameterDeclarations(), entities, board, xosc.RoadNetwork(roadfile=road_file),
                         xosc.Catalog(), osc_minor_version=cfg.rev_minor)


def scenario_bytes(scene: TrafficScene, road: RoadLayout, road_file: str, model3d: dict[int, str] | None = None,
                   cfg: XoscConfig = XoscConfig()) -> bytes:
    return xml_bytes(scenario(scene, road, road_file, model3d, cfg).get_element())


def write_xosc(scene: TrafficScene, out_path: str | os.PathLike, road: RoadLayout, road_file: str,
               model3d: dict[int, str] | None = None, overwrite: bool = False,
               cfg: XoscConfig = XoscConfig()) -> Path:
    """Write the scenario atomically (its road ``road_file`` is written separately, before it)."""
    out = check_output_file(out_path, overwrite=overwrite)
    return write_bytes_atomic(out, scenario_bytes(scene, road, road_file, model3d, cfg))


def schema_path(revision: str = "1.2.0") -> Path:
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


def file_revision(path: str | os.PathLike) -> str:
    """'1.M.0' from an .xosc file's FileHeader (revMajor, revMinor)."""
    header = ET.parse(str(path)).getroot().find("FileHeader")
    if header is None:
        raise InputError(f"{path}: no FileHeader")
    return f"{header.get('revMajor', '1')}.{header.get('revMinor', '0')}.0"


def validate_xosc(path: str | os.PathLike, revision: str | None = None) -> list[str]:
    """Schema errors of an .xosc file against the ASAM XSD of ``revision`` (default: the file's own)
    (empty list: valid). Needs lxml."""
    from lxml import etree

    try:
        doc = etree.parse(str(path))
        schema = etree.XMLSchema(etree.parse(str(schema_path(revision or file_revision(path)))))
    except (etree.XMLSyntaxError, ET.ParseError) as e:
        return [f"not well-formed XML: {e}"]
    if schema.validate(doc):
        return []
    return [f"line {e.line}: {e.message}" for e in schema.error_log]
