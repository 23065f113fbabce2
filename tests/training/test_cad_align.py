"""Template-to-CAD alignment: geometry helpers, a synthetic case with a known answer, ApolloCar3D."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from core.types import PART_NAMES
from perceive.vehicle_model.model import build_template
from training.cad_align import (
    AlignOptions,
    SurfaceQuery,
    align_template_to_cad,
    closest_point_on_triangles,
    count_flipped_faces,
    exterior_mask,
    fit_similarity,
    sample_surface,
    surface_distance,
    tyre_contacts,
    underbody_faces,
)
from training.cad_io import CadMesh, load_cad, to_bottom_centre


@pytest.fixture(scope="module")
def template():
    return build_template()


def test_closest_point_on_triangles_matches_dense_sampling():
    rng = np.random.default_rng(3)
    tri = rng.normal(size=(40, 3, 3))
    p = rng.normal(size=(40, 3)) * 2
    q, bary = closest_point_on_triangles(p, tri[:, 0], tri[:, 1], tri[:, 2])
    assert np.all(bary >= -1e-9) and np.allclose(bary.sum(1), 1)
    d = np.linalg.norm(q - p, axis=1)
    # dense barycentric grid: never closer than the exact answer, and close to it
    n = 120
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = i + j <= n
    b = np.stack([1 - (i[keep] + j[keep]) / n, i[keep] / n, j[keep] / n], 1)
    pts = np.einsum("gk,tkc->tgc", b, tri)
    dd = np.linalg.norm(pts - p[:, None], axis=2).min(1)
    assert np.all(d <= dd + 1e-9)
    assert np.all(dd - d < 0.05)
    # hand cases: above the interior, beyond a vertex, beyond an edge
    a, b_, c = np.array([0.0, 0, 0]), np.array([1.0, 0, 0]), np.array([0.0, 1, 0])
    pts = np.array([[0.2, 0.2, 1.0], [-1.0, -1.0, 0.0], [0.5, -2.0, 0.0]])
    q, _ = closest_point_on_triangles(pts, a[None], b_[None], c[None])
    np.testing.assert_allclose(q, [[0.2, 0.2, 0], [0, 0, 0], [0.5, 0, 0]], atol=1e-12)


def test_surface_query_and_distance_of_offset_spheres():
    s = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    q = SurfaceQuery(s.vertices, s.faces)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    _, dist, _, _ = q.closest(d * 1.3)
    assert np.allclose(dist, 0.3, atol=0.01)
    big = trimesh.creation.icosphere(subdivisions=3, radius=1.02)
    st = surface_distance(big.vertices, big.faces, s.vertices, s.faces, samples=4000)
    assert 0.015 < st.cad_to_mesh_mean < 0.025 and 0.015 < st.mesh_to_cad_mean < 0.025


def test_fit_similarity_recovers_a_known_transform():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(200, 3))
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()
    dst = 1.3 * src @ R.T + [0.5, -1.0, 2.0]
    s, R2, t = fit_similarity(src, dst)
    assert s == pytest.approx(1.3) and np.allclose(R2, R) and np.allclose(t, [0.5, -1.0, 2.0])


def test_exterior_mask_separates_an_interior_box():
    outer = trimesh.creation.box(extents=(4.0, 1.8, 1.4))
    inner = trimesh.creation.box(extents=(1.0, 0.6, 0.5))
    v = np.vstack([outer.vertices, inner.vertices])
    f = np.vstack([outer.faces, inner.faces + len(outer.vertices)])
    rng = np.random.default_rng(0)
    po, _, _ = sample_surface(np.asarray(outer.vertices), np.asarray(outer.faces), 2000, rng)
    pi, _, _ = sample_surface(np.asarray(inner.vertices), np.asarray(inner.faces), 2000, rng)
    assert exterior_mask(po, v, f).mean() > 0.99
    assert exterior_mask(pi, v, f).mean() < 0.01


def _warped_cad(template, yaw_deg=0.0, shift=(0.0, 0.0, 0.0)) -> tuple[CadMesh, dict]:
    """The template under a known smooth warp, different wheels and a finer, different topology."""
    mesh = template.mesh
    V = np.asarray(mesh.vertices, np.float64).copy()
    F = np.asarray(mesh.faces, np.int64)
    comp = np.asarray(template.vertex_component)
    body = comp == 0
    L = np.ptp(V[:, 0])
    x, y, z = V[body].T
    # body: anisotropic scale, a roof that rises towards the rear, wider shoulders, a longer nose
    V[body, 0] = 1.06 * x + 0.04 * np.maximum(x, 0) ** 2 / L
    V[body, 1] = y * (0.96 + 0.04 * (z / 1.6))
    V[body, 2] = z * (1.0 + 0.07 * np.clip(-x / L + 0.2, 0, None) * (z > 0.9))
    wheels = {}
    for w in range(1, 5):
        sel = comp == w
        c = V[sel].mean(0)
        r = 0.5 * np.ptp(V[sel][:, 2])
        scale = 1.08
        new_c = np.array([1.06 * c[0] + np.sign(c[0]) * 0.04, c[1] * 0.97, r * scale])
        V[sel] = (V[sel] - c) * scale + new_c
        wheels[w] = (new_c, scale)
    cad_v, cad_f = trimesh.remesh.subdivide(V, F)
    a = np.radians(yaw_deg)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    cad_v = cad_v @ Rz.T + np.asarray(shift)
    off = to_bottom_centre(cad_v) - cad_v
    return CadMesh("warped", cad_v + off[0], cad_f), {"vertices": V, "wheels": wheels, "offset": off[0]}


@pytest.mark.slow
def test_synthetic_warp_is_recovered(template):
    cad, truth = _warped_cad(template)
    res = align_template_to_cad(template.mesh, cad, mirror=template.mirror_vertex)
    faces = template.mesh.faces
    st = surface_distance(res.vertices, faces, cad.vertices, cad.faces, samples=8000)
    assert st.cad_to_mesh_mean < 0.004 and st.mesh_to_cad_mean < 0.004, st
    assert st.cad_to_mesh_p95 < 0.012 and st.mesh_to_cad_p95 < 0.012, st
    assert res.flipped_faces == 0
    comp = np.asarray(template.vertex_component)
    for w, (c, scale) in truth["wheels"].items():
        sel = comp == w
        got_c = res.vertices[sel].mean(0)
        assert np.linalg.norm(got_c - (c + truth["offset"])) < 0.015
        name = PART_NAMES[int(np.asarray(template.mesh.face_part)[np.isin(faces[:, 0], np.nonzero(sel)[0])][0])]
        assert res.wheel_scales[name] == pytest.approx(scale, abs=0.03)
        # still round: the wheel's x and z extents agree
        ext = np.ptp(res.vertices[sel], axis=0)
        assert ext[0] == pytest.approx(ext[2], rel=0.02)
    # symmetric result through the mirror map
    mv = res.vertices[np.asarray(template.mirror_vertex)] * [1, -1, 1]
    assert np.abs(mv - res.vertices).max() < 1e-9


@pytest.mark.slow
def test_synthetic_warp_with_yaw_and_shift_without_symmetry(template):
    cad, _ = _warped_cad(template, yaw_deg=2.0, shift=(0.1, -0.05, 0.0))
    res = align_template_to_cad(template.mesh, cad, mirror=template.mirror_vertex,
                                options=AlignOptions(symmetric=False))
    st = surface_distance(res.vertices, template.mesh.faces, cad.vertices, cad.faces, samples=8000)
    assert st.symmetric_mean < 0.006, st
    assert count_flipped_faces(template.mesh.vertices, res.vertices, template.mesh.faces) == 0


def test_tyre_contacts_find_the_four_wheels(template):
    cad, truth = _warped_cad(template)
    found = tyre_contacts(cad.vertices, cad.faces, 0.04, np.random.default_rng(0))
    assert len(found) == 4
    for c, _ in truth["wheels"].values():
        c = c + truth["offset"]
        got = found[(int(np.sign(c[0])), int(np.sign(c[1])))]
        assert abs(got[0] - c[0]) < 0.02 and abs(got[1] - c[1]) < 0.05 and got[2] == pytest.approx(0.0)


def test_underbody_faces_are_downward_chassis_faces(template):
    m = template.mesh
    ub = underbody_faces(m.vertices, m.faces, m.face_part)
    assert ub.any()
    assert np.all(np.asarray(m.face_part)[ub] == PART_NAMES.index("chassis"))


APOLLO_SAMPLE = ("019-SUV", "biyadi-2x-F0", "aodi-a6")
"""One of each ApolloCar3D type: SUV, 2x (hatchback), 3x (sedan)."""


@pytest.mark.external
@pytest.mark.slow
@pytest.mark.parametrize("name", APOLLO_SAMPLE)
def test_apollocar3d_alignment_meets_the_2cm_target(testdata, template, name):
    cad = load_cad(testdata / "apollocar3d_models" / f"{name}.json")
    res = align_template_to_cad(template.mesh, cad, mirror=template.mirror_vertex)
    m = template.mesh
    keep = ~underbody_faces(res.vertices, m.faces, m.face_part)
    outer = surface_distance(res.vertices, m.faces, cad.vertices, cad.faces, samples=10000,
                             mesh_face_mask=keep, cad_exterior_only=True)
    # outer CAD surface -> aligned template, and aligned template (less the underbody) -> CAD
    assert outer.cad_to_mesh_mean <= 0.020, outer
    assert outer.mesh_to_cad_mean <= 0.020, outer
    assert outer.symmetric_mean <= 0.015, outer
    assert outer.symmetric_p95 <= 0.060, outer
    assert res.flipped_faces <= 10
