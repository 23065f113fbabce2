"""The OpenDRIVE road of a scene: its reference line follows the camera's path, its lanes hold every
vehicle, and the written file is what the layout says (and passes the ASAM checker)."""

from dataclasses import replace

import numpy as np
import pytest
from export_fixtures import R_WORLD_FROM_CAM_FORWARD_X, arc_track, demo_scene, read_xodr_road

from core.geometry import make_T, rot_z
from core.road import arc_chain_world
from scenes.road_network import RoadConfig, road_coordinates, road_layout, write_xodr


def curved_scene(radius=60.0, speed=10.0, n=60, fps=10.0):
    """A camera driving a left bend of ``radius`` m (starting along +x), a car ahead in its lane and
    one oncoming in the next lane to the left."""
    t = np.arange(n) / fps
    a = speed * t / radius
    poses = [make_T(rot_z(ai) @ R_WORLD_FROM_CAM_FORWARD_X, [radius * np.sin(ai), radius * (1 - np.cos(ai)), 1.5])
             for ai in a]
    frames = np.arange(n, dtype=np.int64)
    ahead = arc_track(1, frames, fps, centre=(0.0, radius), radius=radius, omega=speed / radius, phase=-np.pi / 2 + 0.3)
    oncoming = arc_track(2, frames, fps, centre=(0.0, radius), radius=radius - 3.5, omega=-speed / radius,
                         phase=-np.pi / 2 + 0.9)
    return replace(demo_scene(n, fps), T_world_from_cam=np.stack(poses), frame_indices=frames, tracks=(ahead, oncoming))


def test_the_reference_line_follows_a_curved_camera_path():
    scene = curved_scene()
    road = road_layout(scene)
    path = scene.T_world_from_cam[:, :2, 3]
    st = road_coordinates(road, path)
    assert np.max(np.abs(st[:, 1])) < 0.02  # the camera drives along the reference line ...
    assert np.all(np.diff(st[:, 0]) > 0) and 0 < st[0, 0] < st[-1, 0] < road.length  # ... forwards, inside it
    curvatures = [k for _, k in road.segments if k != 0.0]
    assert curvatures and np.allclose(curvatures, 1 / 60.0, rtol=0.05)
    assert road.segments[0][1] == 0.0 and road.segments[-1][1] == 0.0  # straight lead-in and lead-out


def test_lanes_hold_every_vehicle_with_the_camera_in_lane_minus_one():
    scene = curved_scene()
    road = road_layout(scene)
    lo, hi = road.lane_band()
    for track in scene.tracks:
        st = road_coordinates(road, track.translations[:, :2])
        assert np.all((lo < st[:, 1]) & (st[:, 1] < hi)) and np.all((0 < st[:, 0]) & (st[:, 0] < road.length))
    assert road.lane_offset_m == pytest.approx(1.75)  # the camera at the centre of lane -1
    assert (road.lanes_right, road.lanes_left) == (1, 1)
    outer = arc_track(3, scene.frame_indices, 10.0, centre=(0.0, 60.0), radius=67.0, omega=10 / 67, phase=-1.4)
    wide = replace(scene, tracks=(*scene.tracks, outer))
    assert road_layout(wide).lanes_right == 3  # 7 m right of the camera (lane -1 spans 1.75 m either side): lane -3
    assert road_layout(wide, RoadConfig(lane_width_m=5.0)).lanes_right == 2


def test_a_static_camera_gives_a_straight_road_along_its_view(static_scene):
    road = road_layout(static_scene)
    assert len(road.segments) == 1 and road.segments[0][1] == 0.0 and road.start_heading == pytest.approx(0.0)
    points = [static_scene.T_world_from_cam[:, :2, 3], *(t.translations[:, :2] for t in static_scene.tracks)]
    along = road_coordinates(road, np.concatenate(points))[:, 0]  # the camera and every vehicle, 15 m inside
    assert along.min() == pytest.approx(15.0, abs=1e-3) and road.length - along.max() == pytest.approx(15.0, abs=2e-3)


def test_the_written_file_is_the_layout(tmp_path):
    scene = curved_scene()
    road = road_layout(scene)
    path = write_xodr(road, tmp_path / "road.xodr")
    start, heading, segments, elevation = read_xodr_road(path)
    assert np.allclose(segments, road.segments) and elevation == scene.ground_z
    st = np.array([[0.0, 0.0], [30.0, 2.0], [road.length, -3.0]])
    assert np.allclose(arc_chain_world(start, heading, segments, st), arc_chain_world(
        road.start_xy, road.start_heading, road.segments, st), atol=1e-9)
    # every geometry starts where the closed form puts it (scenariogeneration chains them itself)
    import xml.etree.ElementTree as ET

    geoms = ET.parse(path).getroot().findall("./road/planView/geometry")
    written = np.array([[float(g.get(k)) for k in ("x", "y", "hdg")] for g in geoms])
    at = arc_chain_world(start, heading, segments, np.array([[float(g.get("s")), 0.0] for g in geoms]))
    assert len(geoms) == len(road.segments) > 2 and np.allclose(written, at, atol=1e-6)
    from scenes.validate import asam_quality_check

    try:
        report = asam_quality_check(path)
    except ImportError as e:
        pytest.skip(str(e))
    assert report.issues == () and len(report.skipped) == 1


@pytest.mark.parametrize("bad", [{"lane_width_m": 0.0}, {"segment_length_m": float("nan")}, {"margin_m": -1.0},
                                 {"min_lanes_per_side": 0}, {"min_lanes_per_side": 3, "max_lanes_per_side": 2}])
def test_bad_road_options_are_refused(bad):
    with pytest.raises(ValueError, match="RoadConfig"):
        RoadConfig(**bad)


def measured(width=3.2, left=2, right=1, t_left=1.4, confidence=0.8):
    """A lane estimate: the camera's lane from t_left - width to t_left, ``left`` and ``right`` lanes
    seen beside it."""
    from core.types import LaneEstimate

    lines = t_left + width * np.arange(-1 - right, left + 1)
    return LaneEstimate(width_m=width, line_offsets_m=lines, line_support=np.full(len(lines), 0.3), lanes_left=left,
                        lanes_right=right, camera_lane_m=(t_left - width, t_left), frames=20, frames_with_lines=18,
                        confidence=confidence)


def test_a_measured_lane_width_shapes_the_written_road(tmp_path):
    import xml.etree.ElementTree as ET

    from scenes.road_network import lane_choice

    scene = replace(curved_scene(), lanes=measured())
    road = road_layout(scene)
    assert road.lane_source == "measured" and road.lane_width_m == 3.2 and road.lane_offset_m == pytest.approx(1.4)
    assert (road.lanes_left, road.lanes_right) == (2, 2)  # the lanes seen (the camera's own on the right)
    assert lane_choice(scene)["source"] == "measured"
    path = write_xodr(road, tmp_path / "road.xodr")
    root = ET.parse(path).getroot()
    widths = {float(w.get("a")) for w in root.iter("width")}
    assert widths == {3.2}
    assert float(root.find("./road/lanes/laneOffset").get("a")) == pytest.approx(1.4)
    from scenes.validate import asam_quality_check

    try:
        report = asam_quality_check(path)
    except ImportError as e:
        pytest.skip(str(e))
    assert report.issues == () and len(report.skipped) == 1


def test_no_or_uncertain_lane_lines_keep_the_default_width():
    from scenes.road_network import lane_choice

    for scene in (curved_scene(), replace(curved_scene(), lanes=measured(confidence=0.1))):
        road = road_layout(scene)
        assert road.lane_source == "default" and road.lane_width_m == 3.5 and road.lane_offset_m == 1.75
        assert lane_choice(scene)["source"] == "default" and lane_choice(scene)["width_m"] == 3.5
    assert "no lane lines" in lane_choice(curved_scene())["why"]
