"""Template mesh: closed components, outward normals, parts, UV atlas, mirror map, keypoints."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from core.types import NUM_PARTS, PART_NAMES
from perceive.vehicle_model.atlas import rasterize_faces, triangle_texels
from perceive.vehicle_model.keypoints import mirror_name
from perceive.vehicle_model.library import sample_library
from perceive.vehicle_model.model import build_template, topology
from perceive.vehicle_model.template import DEFAULT, TemplateConfig, VehicleParams, vehicle_vertices


@pytest.fixture(scope="module")
def template():
    return build_template(DEFAULT)


def _components(template, vertices):
    m = template.mesh
    for c in range(int(template.vertex_component.max()) + 1):
        vsel = template.vertex_component == c
        fsel = vsel[m.faces].all(1)
        idx = np.flatnonzero(vsel)
        remap = -np.ones(len(vsel), dtype=np.int64)
        remap[idx] = np.arange(len(idx))
        yield c, trimesh.Trimesh(np.asarray(vertices, np.float64)[idx], remap[m.faces[fsel]], process=False)


def test_counts_match_the_documented_default(template):
    assert template.num_vertices == 2336
    assert template.num_faces == 4652
    assert 1500 <= template.num_vertices <= 4000


def test_every_component_is_watertight_with_outward_normals(template):
    comps = list(_components(template, template.mesh.vertices))
    assert len(comps) == 5  # body + 4 wheels
    # Every face belongs to exactly one component.
    assert sum(len(tm.faces) for _, tm in comps) == template.num_faces
    for c, tm in comps:
        assert tm.is_watertight, f"component {c} is not closed"
        assert tm.is_winding_consistent, f"component {c} has inconsistent winding"
        assert tm.volume > 0, f"component {c} has inward normals"
    assert 5.0 < comps[0][1].volume < 15.0  # a car body, cubic metres


def test_library_shapes_stay_closed_and_outward(template):
    topo = topology(DEFAULT)
    lib = sample_library(per_type=2, seed=3)
    for v in lib:
        verts = vehicle_vertices(v.params, topo)
        for c, tm in _components(template, verts):
            assert tm.volume > 0, f"{v.name} component {c}"
        # No face is degenerate (thinnest measured: 6.7 mm^2, a sliver at a short rear overhang).
        tri = verts[template.mesh.faces]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        assert area.min() > 1e-6, v.name


def test_every_face_in_exactly_one_part_and_all_parts_present(template):
    fp = np.asarray(template.mesh.face_part)
    assert fp.shape == (template.num_faces,)
    assert fp.min() >= 0 and fp.max() < NUM_PARTS
    assert set(fp.tolist()) == set(range(NUM_PARTS))
    # Each part is one connected piece of surface (integral).
    m = template.mesh
    for p in range(NUM_PARTS):
        f = m.faces[fp == p]
        tm = trimesh.Trimesh(m.vertices, f, process=False)
        assert len(trimesh.graph.connected_components(tm.face_adjacency, nodes=np.arange(len(f)))) == 1, \
            PART_NAMES[p]


def test_uv_inside_unit_square_and_charts_do_not_overlap(template):
    m = template.mesh
    assert m.uv.min() >= 0.0 and m.uv.max() <= 1.0
    size = template.atlas_size
    owner = -np.ones((size, size), dtype=np.int32)
    scale = np.array([size, size], dtype=np.float64)
    clash = 0
    for f, tri in enumerate(m.uv[m.uv_faces].astype(np.float64) * scale):
        r, c = triangle_texels(tri, size, size)
        part = int(m.face_part[f])
        prev = owner[r, c]
        clash += int(np.sum((prev >= 0) & (prev != part)))
        owner[r, c] = part
    assert clash == 0, f"{clash} texels covered by two charts"
    # The stored part map is that rasterisation.
    assert np.array_equal(owner.astype(np.int16), template.atlas_part)
    assert set(np.unique(template.atlas_part).tolist()) == set(range(-1, NUM_PARTS))


def test_uv_charts_are_fold_free_and_unmirrored(template):
    m = template.mesh
    uv = m.uv[m.uv_faces].astype(np.float64)
    u, v = uv[..., 0], -uv[..., 1]  # v up
    area = (u[:, 1] - u[:, 0]) * (v[:, 2] - v[:, 0]) - (u[:, 2] - u[:, 0]) * (v[:, 1] - v[:, 0])
    assert np.all(area > 0), f"{np.sum(area <= 0)} UV triangles flipped or degenerate"
    # Charts are cut at part seams: a UV vertex is never shared by two parts.
    owner = -np.ones(len(m.uv), dtype=np.int64)
    for f in range(len(m.faces)):
        for c in m.uv_faces[f]:
            assert owner[c] in (-1, m.face_part[f])
            owner[c] = m.face_part[f]
    # Every face corner's UV belongs to that corner's vertex (one vertex per UV).
    vert_of_uv = -np.ones(len(m.uv), dtype=np.int64)
    vert_of_uv[m.uv_faces.ravel()] = m.faces.ravel()
    assert np.array_equal(vert_of_uv[m.uv_faces], m.faces)


def test_prior_atlas_has_the_materials(template):
    a = template.prior_atlas
    assert a.shape == (template.atlas_size, template.atlas_size, 3) and a.dtype == np.uint8
    inside = template.atlas_part >= 0
    # Glass (dark blue-grey) on the windshield chart, paint on the hood, red tail lights on the rear.
    def mean_rgb(part):
        return a[template.atlas_part == PART_NAMES.index(part)].astype(float).mean(0)
    assert mean_rgb("front_windshield").max() < 70
    assert mean_rgb("hood").min() > 120
    rear = a[template.atlas_part == PART_NAMES.index("rear_face")].astype(int)
    assert np.any((rear[:, 0] > 140) & (rear[:, 1] < 60))
    assert inside.mean() > 0.3


def test_mirror_map_is_an_involution_onto_mirrored_positions(template):
    mv = np.asarray(template.mirror_vertex)
    assert np.array_equal(mv[mv], np.arange(template.num_vertices))
    v = np.asarray(template.mesh.vertices, np.float64)
    assert np.abs(v[mv] - v * [1, -1, 1]).max() < 1e-5
    # Also for a strongly deformed library vehicle.
    lib = sample_library(per_type=1, seed=5)
    w = vehicle_vertices(lib[-1].params, topology(DEFAULT))
    assert np.abs(w[mv] - w * [1, -1, 1]).max() < 1e-5
    mp = np.asarray(template.mirror_part)
    assert np.array_equal(mp[mp], np.arange(NUM_PARTS))
    for i, name in enumerate(PART_NAMES):
        assert PART_NAMES[mp[i]] == mirror_name(name)
    # Faces map to faces of the mirrored part.
    mf = np.asarray(template.mirror_face)
    assert np.array_equal(mf[mf], np.arange(template.num_faces))
    assert np.array_equal(template.mesh.face_part[mf], mp[template.mesh.face_part])
    assert np.array_equal(np.sort(mv[template.mesh.faces], 1), np.sort(template.mesh.faces[mf], 1))


def test_keypoints(template):
    names = template.keypoint_names
    kv = np.asarray(template.keypoint_vertex)
    assert len(names) >= 40 and len(set(names)) == len(names)
    assert kv.shape == (len(names),) and kv.min() >= 0 and kv.max() < template.num_vertices
    for want in ("wheel_front_left_centre", "mirror_tip_left", "headlight_left_outer_top",
                 "taillight_right_inner_bottom", "windshield_top_left", "rear_window_bottom_right"):
        assert want in names
    idx = {n: i for i, n in enumerate(names)}
    mv = np.asarray(template.mirror_vertex)
    for n, i in idx.items():
        assert mv[kv[i]] == kv[idx[mirror_name(n)]], n
    p = np.asarray(template.mesh.vertices)[kv]
    # Left keypoints are on the left (y > 0), wheels' contact points on the ground.
    for n, i in idx.items():
        if "left" in n:
            assert p[i, 1] > 0.2, n
        if n.endswith("_contact"):
            assert abs(p[i, 2]) < 1e-4
    assert p[idx["mirror_tip_left"], 1] > p[idx["door_front_top_left"], 1]
    assert p[idx["headlight_left_outer_top"], 0] > 1.5 and p[idx["taillight_left_outer_top"], 0] < -1.5


def test_box_is_exactly_the_parameters(template):
    p = sample_library(per_type=1, seed=11)[3].params
    v = vehicle_vertices(p, topology(DEFAULT))
    box = v[template.box_vertex_mask]
    np.testing.assert_allclose(box.max(0) - box.min(0), [p.length, p.width, p.height], atol=1e-6)
    np.testing.assert_allclose(box.min(0)[2], 0.0, atol=1e-9)
    # Mirrors stick out beyond the body width.
    assert np.abs(v[:, 1]).max() > p.width / 2 + 0.1


def test_invalid_parameters_are_refused():
    p = sample_library(per_type=1, seed=0)[0].params
    bad = dataclasses.replace(p, hood_length=p.length * 0.9)
    assert bad.check()
    with pytest.raises(ValueError, match="invalid vehicle parameters"):
        vehicle_vertices(bad, topology(DEFAULT))
    assert VehicleParams.from_array(p.as_array()) == p


def test_config_validation():
    with pytest.raises(ValueError):
        TemplateConfig(n_across=13)
    with pytest.raises(ValueError):
        TemplateConfig(n_hood=3)


def test_rasterize_faces_marks_texel_centres():
    tri = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])
    out = rasterize_faces(tri, 4, 4)
    # Texel centres with u + v <= 1 (inclusive edge): 10 of 16.
    assert int((out == 0).sum()) == 10


def test_topology_is_deterministic():
    from perceive.vehicle_model.template import build_topology

    a, b = build_topology(DEFAULT), build_topology(DEFAULT)
    assert np.array_equal(a.faces, b.faces) and np.array_equal(a.vid, b.vid)


@pytest.mark.slow
def test_fine_preset_is_closed_and_its_charts_do_not_overlap():
    from perceive.vehicle_model.template import FINE

    t = build_template(FINE)
    assert (t.num_vertices, t.num_faces) == (8738, 17456)
    for c, tm in _components(t, t.mesh.vertices):
        assert tm.is_watertight and tm.volume > 0, c
    m = t.mesh
    assert m.uv.min() >= 0 and m.uv.max() <= 1
    size = t.atlas_size
    owner = -np.ones((size, size), dtype=np.int32)
    for f, tri in enumerate(m.uv[m.uv_faces].astype(np.float64) * size):
        r, c = triangle_texels(tri, size, size)
        prev = owner[r, c]
        assert not np.any((prev >= 0) & (prev != m.face_part[f]))
        owner[r, c] = m.face_part[f]
    assert len(t.keypoint_names) >= 40


def test_mirror_texel_map_sends_left_charts_to_right_charts(template):
    from perceive.vehicle_model.atlas import mirror_texel_map

    m = template.mesh
    size = template.atlas_size
    mt = mirror_texel_map(m.uv, m.uv_faces, m.faces, template.mirror_face, template.mirror_vertex, size)
    inside = template.atlas_part >= 0
    assert np.all(np.isfinite(mt[inside])) and np.all(np.isnan(mt[~inside]))
    rc = np.clip(np.floor(mt[inside][:, ::-1] * size).astype(int), 0, size - 1)
    target_part = template.atlas_part[rc[:, 0], rc[:, 1]]
    want = template.mirror_part[template.atlas_part[inside]]
    assert np.mean(target_part == want) > 0.99
    # Applying the map twice comes back to (nearly) the same texel.
    rows, cols = np.nonzero(inside)
    back = mt[rc[:, 0], rc[:, 1]]
    ok = np.isfinite(back[:, 0])
    err = np.hypot(back[ok, 0] * size - (cols[ok] + 0.5), back[ok, 1] * size - (rows[ok] + 0.5))
    assert np.median(err) < 0.75 and np.mean(err < 1.5) > 0.98
