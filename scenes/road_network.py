"""The road of a captured scene as OpenDRIVE (.xodr): one road along the camera's path, with lanes
for every vehicle.

The reference line follows the recording camera over the ground (the ego vehicle's path, world x, y):
a chain of arcs of constant curvature, one per :attr:`RoadConfig.segment_length_m` of path, fitted to
the camera positions by least squares (start point, start heading and curvatures), with straight
lead-in and lead-out lines so that every tracked vehicle lies along it. A static camera gives a
straight road along its viewing direction. The chain is written with scenariogeneration's
``Line``/``Arc`` geometries and evaluated here in closed form (:func:`reference_points`), so a point's
road coordinates (:func:`road_coordinates`) are those of the written file.

Lanes: right-hand traffic; the camera drives in lane -1 (a ``laneOffset`` moves the centre lane left
of the reference line: to the camera lane's left line where the lines were measured, half a lane
otherwise). Lane width: the one measured from the video's lane lines (``TrafficScene.lanes``,
:mod:`perceive.lanes`) where that estimate's confidence reaches :attr:`RoadConfig.min_lane_confidence`;
otherwise :attr:`RoadConfig.lane_width_m`, a documented default of 3.5 m (the EU and US motorway lane
is 3.5 - 3.75 m). Lane count per side: the lanes seen beside the camera's (the camera's own counted on
the right) and as many more as it takes for every vehicle state to lie inside a lane (at least
:attr:`RoadConfig.min_lanes_per_side`). Lanes seen left of the camera's are written as OpenDRIVE's left
lanes whatever their direction (the lines do not say it). The road's elevation is the scene's ground
height. Revision: OpenDRIVE 1.8 (:data:`XODR_REV_MINOR`).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from core.fsio import check_output_file, write_bytes_atomic
from core.road import STRAIGHT_CURVATURE, arc_chain_coordinates, arc_chain_points, arc_chain_world
from core.types import LaneEstimate, TrafficScene

XODR_REV_MINOR = 8
"""OpenDRIVE 1.8, the newest revision. The ASAM checker bundle runs every check on it but one, a
junction rule for 1.7 and older (1.7 would skip instead a junction rule defined from 1.8 on)."""
ROAD_ID = 1
"""The road's id (referenced by RoadPosition and LanePosition)."""


@dataclass(frozen=True)
class RoadConfig:
    """Options of the road built from a scene."""

    lane_width_m: float = 3.5
    """Lane width, metres, where the video's lane lines were not measured (or not confidently)."""
    min_lane_confidence: float = 0.3
    """Least ``LaneEstimate.confidence`` for the measured lanes to be used."""
    segment_length_m: float = 20.0
    """Path length per arc of the reference line, metres."""
    margin_m: float = 15.0
    """Road length beyond the first and last vehicle or camera position along the road, metres."""
    min_lanes_per_side: int = 1
    """Fewest lanes on each side of the centre lane."""
    max_lanes_per_side: int = 8
    """Most lanes on each side (a vehicle farther out lies off the road)."""
    min_path_length_m: float = 2.0
    """A camera path shorter than this counts as a static camera (straight road)."""

    def __post_init__(self) -> None:
        for name in ("lane_width_m", "segment_length_m", "margin_m", "min_path_length_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0) or (value == 0 and name != "margin_m"):
                raise ValueError(f"RoadConfig.{name} must be a positive number of metres, got {value!r}")
        if not 0.0 <= self.min_lane_confidence <= 1.0:
            raise ValueError("RoadConfig.min_lane_confidence must be in [0, 1]")
        if not 1 <= self.min_lanes_per_side <= self.max_lanes_per_side:
            raise ValueError("RoadConfig needs 1 <= min_lanes_per_side <= max_lanes_per_side")


@dataclass(frozen=True)
class RoadLayout:
    """A road's plan view and lanes in the world frame (x, y metres, heading rad from +x)."""

    start_xy: tuple[float, float]
    """Start of the reference line, metres."""
    start_heading: float
    """Heading of the reference line at its start, rad."""
    segments: tuple[tuple[float, float], ...]
    """(length m, curvature 1/m) of each piece of the reference line, in order; curvature 0: a line."""
    lane_width_m: float
    """Width of every lane, metres."""
    lanes_left: int
    """Lanes left of the centre lane (positive t, oncoming traffic)."""
    lanes_right: int
    """Lanes right of the centre lane (negative t, the camera's direction)."""
    lane_offset_m: float
    """Centre lane's offset left of the reference line, metres."""
    elevation_m: float
    """Road surface height (world z), metres."""
    lane_source: str = "default"
    """'measured': width, centre lane and the lanes seen from the video's lane lines; 'default': the
    configured width, the camera in its lane's centre."""

    @property
    def length(self) -> float:
        """Length of the reference line, metres."""
        return float(sum(length for length, _ in self.segments))

    def lane_band(self) -> tuple[float, float]:
        """(t_min, t_max): lateral extent of the road's lanes, metres."""
        w = self.lane_width_m
        return self.lane_offset_m - w * self.lanes_right, self.lane_offset_m + w * self.lanes_left


def reference_points(layout: RoadLayout, s: np.ndarray) -> np.ndarray:
    """(K, 3) world x, y and heading of the reference line at arc lengths ``s`` (metres)."""
    return arc_chain_points(layout.start_xy, layout.start_heading, layout.segments, s)


def road_coordinates(layout: RoadLayout, xy: np.ndarray) -> np.ndarray:
    """(K, 2) road coordinates (s along the reference line, t to its left; metres) of world points
    ``xy`` (K, 2). Points beyond the ends get s < 0 or s > length."""
    return arc_chain_coordinates(layout.start_xy, layout.start_heading, layout.segments, xy)


def world_points(layout: RoadLayout, st: np.ndarray) -> np.ndarray:
    """(K, 3) world x, y and the reference line's heading at road coordinates ``st`` (K, 2)."""
    return arc_chain_world(layout.start_xy, layout.start_heading, layout.segments, st)


def camera_path(scene: TrafficScene) -> tuple[np.ndarray, float]:
    """(N, 2) camera positions over the ground (world x, y) and the viewing direction's heading (rad)
    at the first frame (the camera's optical axis, OpenCV z, projected on the ground)."""
    T = np.asarray(scene.T_world_from_cam, dtype=np.float64)
    forward = T[0, :3, 2]
    return T[:, :2, 3].copy(), float(np.arctan2(forward[1], forward[0]))


def _path_arclength(path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Path points with repeats removed and their cumulative distance along the path."""
    keep = np.r_[True, np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-6]
    p = path[keep]
    return p, np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]


def _knot_headings_and_curvatures(p: np.ndarray, s: np.ndarray, seg_len: float, n_seg: int) -> np.ndarray:
    """The start heading and each piece's curvature from the path's chord headings (unwrapped) at the
    pieces' ends: the fit's starting point, close enough for a few iterations on a long drive."""
    chord = np.diff(p, axis=0)
    heading = np.unwrap(np.arctan2(chord[:, 1], chord[:, 0]))
    mid = (s[:-1] + s[1:]) / 2
    knots = np.interp(np.arange(n_seg + 1) * seg_len, mid, heading)
    return np.r_[knots[0], np.diff(knots) / seg_len]


def fit_reference_line(path: np.ndarray, cfg: RoadConfig) -> tuple[np.ndarray, float, tuple[tuple[float, float], ...]]:
    """Start point, start heading and arc segments of the chain nearest to ``path`` (N, 2), each point
    matched to the chain at its own distance along the path (least squares over x0, y0, h0, curvatures)."""
    p, s = _path_arclength(path)
    n_seg = max(1, int(np.round(s[-1] / cfg.segment_length_m)))
    seg_len = s[-1] / n_seg
    x_init = np.r_[p[0], _knot_headings_and_curvatures(p, s, seg_len, n_seg)]

    def residuals(x):
        segs = tuple((seg_len, k) for k in x[3:])
        return (arc_chain_points(x[:2], x[2], segs, s)[:, :2] - p).ravel()

    fit = least_squares(residuals, x_init, x_scale=np.r_[1.0, 1.0, 0.1, np.full(n_seg, 0.01)])
    return fit.x[:2], float(fit.x[2]), tuple((float(seg_len), float(k)) for k in fit.x[3:])


def merge_lines(segments) -> tuple[tuple[float, float], ...]:
    """Segments with near-zero curvatures made straight and neighbouring straight ones joined (one
    line, not several in a row: what the ASAM checker's redundancy rule asks)."""
    out: list[tuple[float, float]] = []
    for length, k in segments:
        k = 0.0 if abs(k) < STRAIGHT_CURVATURE else float(k)
        if out and k == 0.0 and out[-1][1] == 0.0:
            out[-1] = (out[-1][0] + float(length), 0.0)
        else:
            out.append((float(length), k))
    return tuple(out)


def _vehicle_xy(scene: TrafficScene) -> np.ndarray:
    rows = [np.asarray(t.translations, dtype=np.float64)[:, :2] for t in scene.tracks if len(t.frame_indices)]
    return np.concatenate(rows) if rows else np.zeros((0, 2))


def _lanes_for(offsets: np.ndarray, width: float, cfg: RoadConfig) -> int:
    """Lanes of width ``width`` that hold lateral offsets ``offsets`` (>= 0, metres)."""
    need = int(np.ceil(offsets.max() / width - 1e-9)) if len(offsets) else 0
    return int(np.clip(need, cfg.min_lanes_per_side, cfg.max_lanes_per_side))


def measured_lanes(scene: TrafficScene, cfg: RoadConfig = RoadConfig()) -> LaneEstimate | None:
    """The scene's lane estimate where it is confident enough to shape the road, else None."""
    est = scene.lanes
    return est if est is not None and est.confidence >= cfg.min_lane_confidence else None


def lane_choice(scene: TrafficScene, cfg: RoadConfig = RoadConfig()) -> dict:
    """The road's lane width and where it came from, for the run's report and log: {'source':
    'measured' | 'default', 'width_m', 'why', and the estimate's figures where there is one}."""
    est, used = scene.lanes, measured_lanes(scene, cfg)
    out = {"source": "measured" if used else "default", "width_m": used.width_m if used else cfg.lane_width_m}
    if est is None:
        out["why"] = "no lane lines found in the video"
    else:
        out.update(measured_width_m=est.width_m, confidence=est.confidence, lanes_seen_left=est.lanes_left,
                   lanes_seen_right=est.lanes_right, lines_m=[float(t) for t in est.line_offsets_m],
                   frames=est.frames, frames_with_lines=est.frames_with_lines)
        out["why"] = ("lane lines measured" if used else
                      f"lane lines too uncertain (confidence {est.confidence:.2f} < {cfg.min_lane_confidence})")
    return out


def _centre_lane_offset(est: LaneEstimate | None, width: float) -> float:
    """Offset of the centre lane (the camera lane's left line) left of the camera's path, metres."""
    if est is not None and 0.0 < est.camera_lane_m[1] < width:
        return float(est.camera_lane_m[1])
    return width / 2


def road_layout(scene: TrafficScene, cfg: RoadConfig = RoadConfig()) -> RoadLayout:
    """The road of a scene: reference line along the camera's path, extended past every vehicle, and
    lanes holding every vehicle state, of the measured width where the lines were found (see the
    module docstring)."""
    est = measured_lanes(scene, cfg)
    width = est.width_m if est is not None else cfg.lane_width_m
    offset = _centre_lane_offset(est, width)
    path, view_heading = camera_path(scene)
    _, s_path = _path_arclength(path)
    if s_path[-1] < cfg.min_path_length_m:
        start, heading, segs = path[0], view_heading, ()
    else:
        start, heading, segs = fit_reference_line(path, cfg)
    core = RoadLayout(start_xy=tuple(start), start_heading=heading, segments=segs or ((0.0, 0.0),),
                      lane_width_m=width, lanes_left=1, lanes_right=1, lane_offset_m=offset,
                      elevation_m=float(scene.ground_z))
    along = road_coordinates(core, np.concatenate([path, _vehicle_xy(scene)]))[:, 0] if segs else None
    if along is None:  # a static camera: distances along its viewing direction
        pts = np.concatenate([path, _vehicle_xy(scene)]) - path[0]
        along = pts @ np.array([np.cos(heading), np.sin(heading)])
    lead_in = max(0.0, -float(along.min())) + cfg.margin_m
    lead_out = max(0.0, float(along.max()) - core.length) + cfg.margin_m
    lead_in, lead_out = np.ceil(lead_in * 1000) / 1000, np.ceil(lead_out * 1000) / 1000  # whole millimetres
    start = np.asarray(core.start_xy) - lead_in * np.array([np.cos(heading), np.sin(heading)])
    road = RoadLayout(start_xy=(float(start[0]), float(start[1])), start_heading=float(heading),
                      segments=merge_lines(((lead_in, 0.0), *segs, (lead_out, 0.0))), lane_width_m=width,
                      lanes_left=1, lanes_right=1, lane_offset_m=offset, elevation_m=float(scene.ground_z),
                      lane_source="measured" if est is not None else "default")
    t = road_coordinates(road, _vehicle_xy(scene))[:, 1] - road.lane_offset_m
    seen_left, seen_right = (est.lanes_left, 1 + est.lanes_right) if est is not None else (0, 0)
    left = min(max(_lanes_for(np.maximum(t, 0.0), width, cfg), seen_left), cfg.max_lanes_per_side)
    right = min(max(_lanes_for(np.maximum(-t, 0.0), width, cfg), seen_right), cfg.max_lanes_per_side)
    return RoadLayout(**{**road.__dict__, "lanes_left": left, "lanes_right": right})


def opendrive(layout: RoadLayout, name: str = "permo capture"):
    """The scenariogeneration ``OpenDrive`` object of a layout (one road, one lane section); imported
    here because importing scenariogeneration takes seconds (see :mod:`scenes.xosc`)."""
    from scenariogeneration import xodr

    plan = xodr.PlanView(x_start=layout.start_xy[0], y_start=layout.start_xy[1], h_start=layout.start_heading)
    for length, k in layout.segments:
        plan.add_geometry(xodr.Line(length) if abs(k) < STRAIGHT_CURVATURE else xodr.Arc(k, length=length))
    section = xodr.LaneSection(0, xodr.standard_lane(rm=xodr.std_roadmark_solid()))
    for side, count in ((section.add_left_lane, layout.lanes_left), (section.add_right_lane, layout.lanes_right)):
        for i in range(count):
            # lanes of one direction are parted by broken lines, the road's edge is a solid one
            mark = xodr.std_roadmark_solid() if i == count - 1 else xodr.std_roadmark_broken()
            side(xodr.standard_lane(layout.lane_width_m, rm=mark))
    lanes = xodr.Lanes()
    lanes.add_lanesection(section)
    lanes.add_laneoffset(xodr.LaneOffset(s=0.0, a=layout.lane_offset_m))
    road = xodr.Road(ROAD_ID, plan, lanes, name="capture road")
    road.add_elevation(0.0, layout.elevation_m, 0.0, 0.0, 0.0)
    odr = xodr.OpenDrive(name, revMinor=str(XODR_REV_MINOR))
    odr.add_road(road)
    odr.adjust_roads_and_lanes()
    return odr


def xml_bytes(element: ET.Element) -> bytes:
    """An XML document of ``element``, indented, UTF-8 with a declaration."""
    ET.indent(element, space="  ")
    return ET.tostring(element, encoding="utf-8", xml_declaration=True) + b"\n"


def write_xodr(layout: RoadLayout, out_path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write the road as OpenDRIVE atomically."""
    out = check_output_file(out_path, overwrite=overwrite)
    return write_bytes_atomic(out, xml_bytes(opendrive(layout).get_element()))
