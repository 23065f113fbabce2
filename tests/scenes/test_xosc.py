"""OpenSCENARIO: valid against the ASAM XSDs, one entity per track, trajectory vertices read back."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from scenes.export import export_scene

REVISIONS = ["1.0.0", "1.1.0", "1.1.1", "1.2.0", "1.3.0"]


@pytest.fixture(scope="module")
def xosc(tmp_path_factory, static_scene):
    return export_scene(static_scene, tmp_path_factory.mktemp("xosc") / "scene.xosc")[-1]


@pytest.mark.parametrize("revision", REVISIONS)
def test_valid_against_the_asam_schema(xosc, revision):
    xosc_mod = pytest.importorskip("scenes.xosc")
    try:
        xosc_mod.schema_path(revision)
    except ImportError as e:
        pytest.skip(str(e))
    assert xosc_mod.validate_xosc(xosc, revision) == []


def test_the_schema_check_catches_a_broken_file(tmp_path, xosc):
    from scenes.xosc import schema_path, validate_xosc

    try:
        schema_path()
    except ImportError as e:
        pytest.skip(str(e))
    bad = tmp_path / "bad.xosc"
    bad.write_text(xosc.read_text().replace('domainAbsoluteRelative="absolute"', 'domainAbsoluteRelative="sideways"'))
    assert validate_xosc(bad)


def test_one_entity_per_track_with_timed_polyline(xosc, static_scene):
    root = ET.parse(xosc).getroot()
    objs = root.findall("./Entities/ScenarioObject")
    assert [o.get("name") for o in objs] == [f"track_{t.track_id}" for t in static_scene.tracks]
    assert objs[0].find(".//Property[@name='model3d']").get("value") == "scene_assets/track_1.glb"
    f0 = static_scene.frame_indices[0]
    for track in static_scene.tracks:
        follow = root.find(f".//ManeuverGroup[@name='track_{track.track_id}_group']//FollowTrajectoryAction")
        assert follow.find("./TimeReference/Timing").get("domainAbsoluteRelative") == "absolute"
        verts = follow.findall("./Trajectory/Shape/Polyline/Vertex")
        times = np.array([float(v.get("time")) for v in verts])
        assert np.allclose(times, (track.frame_indices - f0) / static_scene.fps)
        pos = np.array([[float(v.find("./Position/WorldPosition").get(k)) for k in "xyzhpr"] for v in verts])
        assert np.allclose(pos[:, :3], track.translations, atol=1e-8)
        R = Rotation.from_euler("ZYX", pos[:, 3:]).as_matrix()  # h, p, r with R = Rz(h) Ry(p) Rx(r)
        assert np.allclose(R, Rotation.from_quat(track.quaternions_xyzw).as_matrix(), atol=1e-8)
        assert np.all(np.abs(np.diff(pos[:, 3])) < np.pi)  # unwrapped heading
    dims = objs[0].find(".//BoundingBox/Dimensions")
    assert float(dims.get("length")) == pytest.approx(4.2)
    stop = root.find("./Storyboard/StopTrigger//SimulationTimeCondition")
    assert float(stop.get("value")) == pytest.approx(2.9)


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
