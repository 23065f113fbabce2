"""CAD loaders: ApolloCar3D JSON (1-based faces, x right / y down / z forward) and trimesh formats."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from core.errors import InputError
from training.cad_io import (
    R_VEHICLE_FROM_APOLLO,
    axis_rotation,
    find_cad_files,
    front_is_lower,
    load_apollo_json,
    load_cad,
    load_mesh_file,
)


def _box(lo, hi):
    b = trimesh.creation.box(bounds=np.array([lo, hi], dtype=float))
    return np.asarray(b.vertices), np.asarray(b.faces)


def _write_apollo(path, vertices, faces_1based, car_type="3x"):
    path.write_text(json.dumps({"car_type": car_type, "vertices": np.asarray(vertices).tolist(),
                                "faces": np.asarray(faces_1based).tolist()}))
    return path


def test_apollo_json_faces_are_one_based_and_axes_become_the_vehicle_frame(tmp_path):
    # An ApolloCar3D-style box: x right in [-0.9, 0.9], y down in [-1.5, 0] (ground at y = 0),
    # z forward in [-2, 2.2] (front at z = 2.2).
    v, f = _box([-0.9, -1.5, -2.0], [0.9, 0.0, 2.2])
    p = _write_apollo(tmp_path / "car.json", v, f + 1)
    cad = load_apollo_json(p)
    assert cad.name == "car" and cad.car_type == "3x"
    np.testing.assert_array_equal(np.sort(cad.faces, axis=None), np.sort(f, axis=None))
    L, W, H = cad.dimensions_lwh
    assert (L, W, H) == pytest.approx((4.2, 1.8, 1.5))
    # origin at the bottom-face centre of the box
    np.testing.assert_allclose(cad.vertices.min(0), [-2.1, -0.9, 0.0], atol=1e-12)
    np.testing.assert_allclose(cad.vertices.max(0), [2.1, 0.9, 1.5], atol=1e-12)
    # the Apollo vertex at the front (z max), right (x max), roof (y min) ...
    i = int(np.argmax(v[:, 2] * 100 + v[:, 0] * 10 - v[:, 1]))
    # ... is at the vehicle's front (x max), right (y min), top (z max)
    np.testing.assert_allclose(cad.vertices[i], [2.1, -0.9, 1.5], atol=1e-12)
    assert np.linalg.det(R_VEHICLE_FROM_APOLLO) == pytest.approx(1.0)


def test_apollo_json_errors(tmp_path):
    v, f = _box([-0.9, -1.5, -2.0], [0.9, 0.0, 2.2])
    with pytest.raises(InputError, match="1-based"):
        load_apollo_json(_write_apollo(tmp_path / "zero.json", v, f))  # 0-based faces
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InputError, match="not a readable JSON"):
        load_apollo_json(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text(json.dumps({"hello": 1}))
    with pytest.raises(InputError, match="vertices"):
        load_apollo_json(tmp_path / "other.json")
    with pytest.raises(InputError, match="no such file"):
        load_apollo_json(tmp_path / "missing.json")
    # wider than long after conversion: the axes are not ApolloCar3D's
    v2, f2 = _box([-2.0, -1.5, -0.9], [2.0, 0.0, 0.9])
    with pytest.raises(InputError, match="length must be the largest"):
        load_apollo_json(_write_apollo(tmp_path / "wide.json", v2, f2 + 1))


def test_apollo_json_drops_degenerate_faces_and_reorients_inside_out_meshes(tmp_path):
    v, f = _box([-0.9, -1.5, -2.0], [0.9, 0.0, 2.2])
    bad = np.vstack([f, [[0, 0, 1]]])
    cad = load_apollo_json(_write_apollo(tmp_path / "a.json", v, bad + 1))
    assert len(cad.faces) == len(f)
    flipped = load_apollo_json(_write_apollo(tmp_path / "b.json", v, f[:, ::-1] + 1))
    m = trimesh.Trimesh(flipped.vertices, flipped.faces, process=False)
    assert m.volume > 0


def test_axis_rotation_is_proper_and_gltf_default():
    R = axis_rotation("+y", "+z")  # glTF: Y up, front faces +Z
    np.testing.assert_array_equal(R @ [0, 0, 1], [1, 0, 0])  # forward -> x
    np.testing.assert_array_equal(R @ [0, 1, 0], [0, 0, 1])  # up -> z
    np.testing.assert_array_equal(R @ [1, 0, 0], [0, 1, 0])  # glTF +X is the car's left
    for up in ("+x", "-x", "+y", "-y", "+z", "-z"):
        for fwd in ("+x", "-x", "+y", "-y", "+z", "-z"):
            if up[1] != fwd[1]:
                assert np.linalg.det(axis_rotation(up, fwd)) == pytest.approx(1.0)
    with pytest.raises(InputError):
        axis_rotation("+y", "-y")
    with pytest.raises(InputError):
        axis_rotation("up", "+x")


def _car_like(length=4.4, width=1.8, height=1.45):
    """Two boxes in the vehicle frame: a lower body and a cabin set back from the front."""
    v1, f1 = _box([-length / 2, -width / 2, 0.15], [length / 2, width / 2, 0.8])
    v2, f2 = _box([-length / 2 + 0.3, -width / 2 + 0.1, 0.8], [0.6, width / 2 - 0.1, height])
    return np.vstack([v1, v2]), np.vstack([f1, f2 + len(v1)])


def test_obj_and_glb_with_axis_options(tmp_path):
    v, f = _car_like()
    # Z up, -Y forward (a common OBJ export): source = R^T vehicle
    R = axis_rotation("+z", "-y")
    src = v @ R  # rows: R^T applied
    trimesh.Trimesh(src, f, process=False).export(tmp_path / "car.obj")
    cad = load_mesh_file(tmp_path / "car.obj", up="+z", forward="-y")
    assert tuple(cad.dimensions_lwh) == pytest.approx((4.4, 1.8, 1.3), abs=1e-6)
    assert front_is_lower(cad.vertices)
    # the default (glTF) axes read this file wrongly and the proportions check says so
    with pytest.raises(InputError, match="--up/--forward"):
        load_mesh_file(tmp_path / "car.obj")
    # a GLB scene of two geometries in glTF axes, one with a node transform: merged
    Rg = axis_rotation("+y", "+z")
    g1 = v[:8] @ Rg
    g2 = v[8:] @ Rg
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.Trimesh(g1, f[:12], process=False), node_name="body")
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.5, 0.0]  # cabin geometry stored 0.5 m lower, lifted by its node
    scene.add_geometry(trimesh.Trimesh(g2 - [0.0, 0.5, 0.0], f[12:] - 8, process=False), node_name="cabin",
                       transform=T)
    scene.export(tmp_path / "car.glb")
    glb = load_cad(tmp_path / "car.glb")
    assert len(glb.faces) == 24
    assert tuple(glb.dimensions_lwh) == pytest.approx((4.4, 1.8, 1.3), abs=1e-5)
    ply = tmp_path / "car.ply"
    trimesh.Trimesh(g1, f[:12], process=False).export(ply)
    assert load_cad(ply).faces.shape == (12, 3)


def test_find_cad_files_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        find_cad_files(tmp_path / "nope")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(InputError, match="holds no meshes"):
        find_cad_files(tmp_path)
    with pytest.raises(InputError, match="not a folder"):
        find_cad_files(tmp_path / "notes.txt")
    with pytest.raises(InputError, match="unsupported"):
        load_cad(tmp_path / "notes.txt")


@pytest.mark.external
def test_apollocar3d_axes_on_all_meshes(testdata):
    """The axes claimed in cad_io's docstring, checked on every shipped ApolloCar3D mesh."""
    files = find_cad_files(testdata / "apollocar3d_models")
    assert len(files) >= 50
    for f in files:
        cad = load_cad(f)
        L, W, H = cad.dimensions_lwh
        assert L > W > H > 1.0, f.name
        assert front_is_lower(cad.vertices), f.name  # hood at +x: forward is Apollo +z
        low = cad.vertices[cad.vertices[:, 2] < 0.03]  # tyre contacts: both axles, both sides
        assert (low[:, 0] > 0.5).any() and (low[:, 0] < -0.5).any(), f.name
        assert (low[:, 1] > 0.3).any() and (low[:, 1] < -0.3).any(), f.name
        m = trimesh.Trimesh(cad.vertices, cad.faces, process=False)
        a, b, c = (m.vertices[m.faces[:, i]] for i in range(3))
        assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0, f.name  # outward winding
    a6 = load_cad(testdata / "apollocar3d_models" / "aodi-a6.json")
    assert tuple(a6.dimensions_lwh) == pytest.approx((5.23, 2.10, 1.51), abs=0.01)
    assert a6.car_type == "3x"
