"""glTF scene: node layout, LINEAR translation/rotation channels at the USD times, visibility by scale."""

import numpy as np
import pytest
import trimesh

from assets_out.axes import quat_yup_to_zup, yup_to_zup
from assets_out.gltf_builder import read_accessor, read_glb
from core.geometry import make_T, matrix_from_quat
from scenes.export import export_scene
from scenes.validate import glb_errors


@pytest.fixture(scope="module")
def glb(tmp_path_factory, moving_scene):
    path = export_scene(moving_scene, tmp_path_factory.mktemp("glb") / "scene.glb")[-1]
    doc, binary = read_glb(path.read_bytes())
    return path, doc, binary


def _channels(doc, binary, node):
    anim = doc["animations"][0]
    out = {}
    for ch in anim["channels"]:
        if ch["target"]["node"] == node:
            s = anim["samplers"][ch["sampler"]]
            out[ch["target"]["path"]] = (read_accessor(doc, binary, s["input"]),
                                         read_accessor(doc, binary, s["output"]), s["interpolation"])
    return out


def test_node_layout_and_structure(glb, moving_scene):
    path, doc, _ = glb
    assert glb_errors(path) == []
    names = [n["name"] for n in doc["nodes"]]
    assert names == ["World", "Ground", "Camera", "Vehicles", "track_1", "track_2", "track_3"]
    vehicles = doc["nodes"][names.index("Vehicles")]
    assert [doc["nodes"][c]["name"] for c in vehicles["children"]] == ["track_1", "track_2", "track_3"]
    node = doc["nodes"][names.index("track_2")]
    assert node["extras"]["permo"]["track_id"] == 2
    assert len(doc["meshes"][node["mesh"]]["primitives"]) == 18
    assert doc["asset"]["extras"]["permo"]["fps"] == moving_scene.fps


def test_vehicle_animation_samples_round_trip(glb, moving_scene):
    _, doc, binary = glb
    names = [n["name"] for n in doc["nodes"]]
    for track in moving_scene.tracks:
        ch = _channels(doc, binary, names.index(f"track_{track.track_id}"))
        for path in ("translation", "rotation"):
            times, _, interp = ch[path]
            assert interp == "LINEAR"
            assert np.allclose(times, track.frame_indices / moving_scene.fps, atol=1e-6)  # = USD time code / tcps
        # float32 storage: 1e-5 m on positions up to 30 m away, 1e-6 on unit quaternions
        assert np.allclose(yup_to_zup(ch["translation"][1]), track.translations, atol=1e-5)
        q = quat_yup_to_zup(ch["rotation"][1])
        dots = np.abs(np.sum(q * track.quaternions_xyzw, axis=1))
        assert np.allclose(dots, 1.0, atol=1e-6)
        assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)  # one hemisphere: shortest-arc slerp


def test_visibility_as_a_step_scale_channel(glb, moving_scene):
    _, doc, binary = glb
    names = [n["name"] for n in doc["nodes"]]
    whole, partial = moving_scene.tracks[0], moving_scene.tracks[1]
    assert "scale" not in _channels(doc, binary, names.index("track_1"))  # present for the whole clip
    times, values, interp = _channels(doc, binary, names.index("track_2"))["scale"]
    assert interp == "STEP"
    first, last = partial.frame_indices[0], partial.frame_indices[-1]
    assert np.allclose(times, np.array([0, first, last + 1]) / moving_scene.fps)
    assert np.allclose(values, [[0, 0, 0], [1, 1, 1], [0, 0, 0]])
    assert len(whole.frame_indices) == len(moving_scene.frame_indices)


def test_moving_camera_is_animated_and_looks_forward(glb, moving_scene):
    _, doc, binary = glb
    names = [n["name"] for n in doc["nodes"]]
    ch = _channels(doc, binary, names.index("Camera"))
    t = yup_to_zup(ch["translation"][1])
    assert np.allclose(t, moving_scene.T_world_from_cam[:, :3, 3], atol=1e-5)
    # glTF cameras look along their local -z with +y up; in the Y-up world the forward direction
    # (world +x) is still +x and up (world +z) is +y
    for q in ch["rotation"][1]:
        R = matrix_from_quat(q)
        assert np.allclose(R @ [0, 0, -1], [1, 0, 0], atol=1e-6)
        assert np.allclose(R @ [0, 1, 0], [0, 1, 0], atol=1e-6)
    cam = doc["cameras"][0]["perspective"]
    assert cam["yfov"] == pytest.approx(2 * np.arctan(180 / 400))


def test_trimesh_reads_the_scene_with_the_first_poses(glb, moving_scene):
    path, _, _ = glb
    scene = trimesh.load(path)
    assert len(scene.geometry) == 3 * 18 + 1
    track = moving_scene.tracks[1]
    T_yup, _ = scene.graph.get("track_2")
    C = np.eye(4)
    C[:3, :3] = yup_to_zup(np.eye(3)).T  # Y-up -> Z-up as a matrix
    T = C @ T_yup @ C.T
    assert np.allclose(T, make_T(matrix_from_quat(track.quaternions_xyzw[0]), track.translations[0]), atol=1e-5)
