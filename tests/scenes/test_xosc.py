"""OpenSCENARIO on its OpenDRIVE road: valid against the ASAM XSDs, clean under the ASAM Quality
Checkers, one entity per track, trajectory vertices read back through the road."""

import xml.etree.ElementTree as ET
from dataclasses import replace

import numpy as np
import pytest
from export_fixtures import box_vehicle_mesh, demo_scene, read_xosc_trajectories
from scipy.spatial.transform import Rotation

from assets_out.simready import vehicle_mass_kg
from scenes.export import export_scene, export_scenes

REVISIONS = ["1.2.0", "1.3.0"]


@pytest.fixture(scope="module")
def xosc(tmp_path_factory, static_scene):
    return export_scene(static_scene, tmp_path_factory.mktemp("xosc") / "scene.xosc")[-1]


@pytest.fixture(scope="module")
def moving_xosc(tmp_path_factory, moving_scene):
    return export_scene(moving_scene, tmp_path_factory.mktemp("xosc_moving") / "scene.xosc")[-1]


def _schema_or_skip(revision="1.2.0"):
    from scenes.xosc import schema_path

    try:
        schema_path(revision)
    except ImportError as e:
        pytest.skip(str(e))


@pytest.mark.parametrize("revision", REVISIONS)
def test_valid_against_the_asam_schema(xosc, revision):
    from scenes.xosc import validate_xosc

    _schema_or_skip(revision)
    assert ET.parse(xosc).getroot().find("FileHeader").get("revMinor") == "2"
    assert validate_xosc(xosc, revision) == []


def test_the_schema_check_catches_a_broken_file(tmp_path, xosc):
    from scenes.xosc import validate_xosc

    _schema_or_skip()
    bad = tmp_path / "bad.xosc"
    bad.write_text(xosc.read_text().replace('domainAbsoluteRelative="absolute"', 'domainAbsoluteRelative="sideways"'))
    assert validate_xosc(bad)


def _quality(path):
    from scenes.validate import asam_quality_check

    try:
        return asam_quality_check(path)
    except ImportError as e:
        pytest.skip(str(e))


@pytest.mark.parametrize("which", ["xosc", "moving_xosc"])
def test_the_asam_checkers_find_nothing_and_skip_nothing(request, which):
    xosc = request.getfixturevalue(which)
    scenario = _quality(xosc)
    assert scenario.errors == () and scenario.issues == ()
    assert scenario.skipped == {}  # 1.2: the reference checks run (on 1.0 they were skipped)
    assert "check_asam_xosc_reference_control_resolvable_entity_references" in scenario.completed
    road = _quality(xosc.with_suffix(".xodr"))
    assert road.errors == () and road.issues == ()
    assert "check_asam_xodr_xml_valid_schema" in road.completed and len(road.completed) >= 20
    # the one check not run on OpenDRIVE 1.8 is a junction rule of 1.7 and older (1.7 skips its successor)
    assert list(road.skipped) == ["check_asam_xodr_junctions_connection_one_connection_element"]
    assert "<=1.7.0" in road.skipped["check_asam_xodr_junctions_connection_one_connection_element"]


def test_the_checkers_catch_a_vehicle_that_names_no_entity(tmp_path, xosc):
    bad = tmp_path / "bad.xosc"
    bad.write_text(xosc.read_text().replace('entityRef="track_2"', 'entityRef="track_99"'))
    (tmp_path / "scene.xodr").write_bytes(xosc.with_suffix(".xodr").read_bytes())
    assert _quality(bad).errors


def test_the_scenario_names_its_road_beside_it(xosc):
    root = ET.parse(xosc).getroot()
    assert root.find("./RoadNetwork/LogicFile").get("filepath") == "scene.xodr"
    assert xosc.with_suffix(".xodr").is_file()


def test_a_given_xodr_is_the_one_referenced(tmp_path, static_scene):
    written = export_scenes(static_scene, [tmp_path / "a" / "s.xosc", tmp_path / "road.xodr"])
    assert tmp_path / "road.xodr" in written and not (tmp_path / "a" / "s.xodr").exists()
    assert written.index(tmp_path / "road.xodr") < written.index(tmp_path / "a" / "s.xosc")
    root = ET.parse(tmp_path / "a" / "s.xosc").getroot()
    assert root.find("./RoadNetwork/LogicFile").get("filepath") == "../road.xodr"
    assert export_scene(static_scene, tmp_path / "alone.xodr") == [tmp_path / "alone.xodr"]
    assert not (tmp_path / "alone_assets").exists()


@pytest.mark.parametrize("which, scene", [("xosc", "static_scene"), ("moving_xosc", "moving_scene")])
def test_one_entity_per_track_whose_road_positions_give_back_its_poses(request, which, scene):
    xosc, scene = request.getfixturevalue(which), request.getfixturevalue(scene)
    root = ET.parse(xosc).getroot()
    objs = root.findall("./Entities/ScenarioObject")
    assert [o.get("name") for o in objs] == [f"track_{t.track_id}" for t in scene.tracks]
    assert objs[0].find("Vehicle").get("model3d") == "scene_assets/track_1.glb"
    trajectories = read_xosc_trajectories(xosc)
    f0 = scene.frame_indices[0]
    for track in scene.tracks:
        follow = root.find(f".//ManeuverGroup[@name='track_{track.track_id}_group']//FollowTrajectoryAction")
        assert follow.find("./TimeReference/Timing").get("domainAbsoluteRelative") == "absolute"
        times, trans, q = trajectories[f"track_{track.track_id}"]
        assert np.allclose(times, (track.frame_indices - f0) / scene.fps)
        assert np.allclose(trans[:, :2], track.translations[:, :2], atol=1e-6)
        assert np.allclose(trans[:, 2], scene.ground_z)  # on the road surface ...
        assert np.max(np.abs(track.translations[:, 2] - scene.ground_z)) <= 0.02 + 1e-9  # ... where it was
        R = Rotation.from_quat(q).as_matrix()
        assert np.allclose(R, Rotation.from_quat(track.quaternions_xyzw).as_matrix(), atol=1e-7)
        h = [float(v.find(".//Orientation").get("h")) for v in follow.findall(".//Vertex")]
        assert np.all(np.abs(np.diff(h)) < np.pi) and abs(h[0]) <= np.pi + 1e-8  # unwrapped, starting in (-pi, pi]
    dims = objs[0].find(".//BoundingBox/Dimensions")
    assert float(dims.get("length")) == pytest.approx(4.2)
    stop = root.find("./Storyboard/StopTrigger//SimulationTimeCondition")
    assert float(stop.get("value")) == pytest.approx(2.9)


def test_the_first_pose_is_the_teleport_target(xosc, static_scene):
    root = ET.parse(xosc).getroot()
    for track in static_scene.tracks:
        name = f"track_{track.track_id}"
        teleport = root.find(f"./Storyboard/Init/Actions/Private[@entityRef='{name}']//TeleportAction//RoadPosition")
        first = root.find(f".//ManeuverGroup[@name='{name}_group']//Vertex//RoadPosition")
        assert teleport.attrib == first.attrib and teleport.get("roadId") == "1"


def test_visibility_follows_each_tracks_life(xosc, static_scene):
    root = ET.parse(xosc).getroot()
    fps, last_scene = static_scene.fps, static_scene.frame_indices[-1]
    for track in static_scene.tracks:
        name = f"track_{track.track_id}"
        first, last = track.frame_indices[0], track.frame_indices[-1]
        init_vis = root.find(f"./Storyboard/Init/Actions/Private[@entityRef='{name}']//VisibilityAction")
        assert (init_vis is not None) == (first > 0)
        if init_vis is not None:
            assert init_vis.get("graphics") == "false"
        for event, frame, flag in ((f"{name}_appear", first, "true"), (f"{name}_disappear", last + 1, "false")):
            ev = root.find(f".//Event[@name='{event}']")
            expected = frame > 0 if flag == "true" else last < last_scene
            assert (ev is not None) == expected, event
            if ev is not None:
                assert ev.get("priority") == "parallel"  # must not stop the trajectory event
                assert ev.find(".//VisibilityAction").get("graphics") == flag
                t = float(ev.find(".//SimulationTimeCondition").get("value"))
                assert frame / fps - 1 / fps < t < frame / fps  # fires within the frame before


@pytest.mark.parametrize("cls, lwh", [("truck", (9.5, 2.5, 3.4)), ("bus", (12.0, 2.55, 3.2))])
def test_trucks_and_buses_have_their_own_category_and_mass(tmp_path, cls, lwh):
    scene = demo_scene()
    big = replace(scene.tracks[0], vehicle_type="van", vehicle_class=cls, dimensions_lwh=np.array(lwh),
                  mesh=box_vehicle_mesh(*lwh))
    path = export_scene(replace(scene, tracks=(big, *scene.tracks[1:])), tmp_path / "scene.xosc")[-1]
    vehicles = ET.parse(path).getroot().findall("./Entities/ScenarioObject/Vehicle")
    assert [v.get("vehicleCategory") for v in vehicles] == [cls, "car", "van"]
    assert float(vehicles[0].get("mass")) == pytest.approx(vehicle_mass_kg(cls, lwh), rel=1e-6)
    assert float(vehicles[0].find("./BoundingBox/Dimensions").get("length")) == pytest.approx(lwh[0])
    assert _quality(path).errors == ()
