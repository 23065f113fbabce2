"""Procedural library, PCA basis, shipped model file, VehicleModel API."""

from __future__ import annotations

import numpy as np
import pytest

from core.types import VEHICLE_TYPES
from perceive.vehicle_model.basis import (
    BasisFileError,
    build_basis,
    load_basis,
    reconstruction_errors,
    save_basis,
)
from perceive.vehicle_model.library import TYPE_SPECS, holdout_split, sample_library, tyre_radius_width
from perceive.vehicle_model.model import (
    DEFAULT_BASIS_PATH,
    build_template,
    library_vertex_sets,
    load_default_model,
    load_model,
)
from perceive.vehicle_model.template import DEFAULT


@pytest.fixture(scope="module")
def library():
    return library_vertex_sets(DEFAULT)


@pytest.fixture(scope="module")
def model():
    return load_default_model()


def test_library_covers_all_types_inside_the_cited_ranges(library):
    lib, verts = library
    assert len(lib) >= 150
    assert {v.vehicle_type for v in lib} == set(VEHICLE_TYPES)
    assert len({v.name for v in lib}) == len(lib)
    mask = build_template(DEFAULT).box_vertex_mask
    for v, x in zip(lib, verts, strict=True):
        spec = TYPE_SPECS[v.vehicle_type]
        p = v.params
        dims = x[mask].max(0) - x[mask].min(0)
        for col, value in ((1, dims[0]), (2, dims[1]), (3, dims[2]), (4, p.wheelbase)):
            lo, hi = spec.dim_range(col)
            assert lo - 1e-6 <= value <= hi + 1e-6, (v.name, col, value, lo, hi)
        (r_lo, r_hi), _ = spec.wheel_range()
        assert r_lo - 1e-9 <= p.wheel_radius <= r_hi + 1e-9
        assert not p.check(), v.name
    # The classes differ the way real ones do.
    h = {t: np.mean([v.params.height for v in lib if v.vehicle_type == t]) for t in VEHICLE_TYPES}
    assert h["van"] > h["suv"] > h["notchback"] > h["coupe"]


def test_library_is_deterministic():
    a = sample_library(per_type=3, seed=7)
    b = sample_library(per_type=3, seed=7)
    c = sample_library(per_type=3, seed=8)
    assert [v.params for v in a] == [v.params for v in b]
    assert [v.params for v in a] != [v.params for v in c]


def test_tyre_designation():
    r, w = tyre_radius_width("205/55 R16")
    assert r == pytest.approx(0.2032 + 0.11275) and w == pytest.approx(0.205)


def test_pca_explains_98_percent_and_reconstructs_held_out_vehicles(library):
    lib, verts = library
    train, held = holdout_split(lib)
    assert len(held) >= 14 and not set(train) & set(held)
    held_types = {lib[i].vehicle_type for i in held}
    assert held_types == set(VEHICLE_TYPES)
    basis = build_basis(verts[train], [lib[i].vehicle_type for i in train], variance=0.98)
    assert basis.explained_variance_ratio.sum() >= 0.98
    flat = basis.directions.reshape(basis.num_components, -1).astype(np.float64)
    np.testing.assert_allclose(flat @ flat.T, np.eye(basis.num_components), atol=1e-4)
    # Training shapes have unit-variance coefficients.
    coeffs = basis.project(verts[train])
    np.testing.assert_allclose(coeffs.std(0, ddof=1), 1.0, rtol=1e-3)
    err = reconstruction_errors(basis, verts[held])
    # Measured (default template, seed 0): mean 37 mm, max 182 mm at r = 6 (98 %).
    assert err.mean() < 0.045 and err.max() < 0.25
    basis995 = build_basis(verts[train], [lib[i].vehicle_type for i in train], variance=0.995)
    err = reconstruction_errors(basis995, verts[held])
    # Measured: mean 16.7 mm, max 75 mm at r = 11 (the shipped basis).
    assert err.mean() < 0.02 and err.max() < 0.09


def test_shipped_model_loads_and_matches_the_template(model):
    t, b = model.template, model.basis
    assert DEFAULT_BASIS_PATH.is_file() and DEFAULT_BASIS_PATH.stat().st_size < 5_000_000
    assert b.version == "vehicle_model_v1"
    assert b.mean_vertices.shape == (t.num_vertices, 3)
    assert b.explained_variance_ratio.sum() >= 0.98
    assert b.info["heldout_error_mm"]["mean"] < 20
    np.testing.assert_array_equal(t.mesh.vertices, b.mean_vertices)
    assert t.fingerprint() == b.info["template"]
    assert load_default_model() is model


def test_shipped_file_is_what_the_code_rebuilds(tmp_path):
    """Regenerating with the documented command gives the shipped arrays (deterministic build)."""
    from perceive.vehicle_model.model import build_library_basis
    from permo_cli.template import SHIPPED_VARIANCE

    rebuilt = build_library_basis(variance=SHIPPED_VARIANCE)
    shipped = load_basis(DEFAULT_BASIS_PATH)
    assert rebuilt.num_components == shipped.num_components
    np.testing.assert_allclose(rebuilt.mean_vertices, shipped.mean_vertices, atol=1e-6)
    np.testing.assert_allclose(rebuilt.directions, shipped.directions, atol=1e-4)
    np.testing.assert_allclose(rebuilt.stds, shipped.stds, rtol=1e-5)


def test_model_api(model):
    rng = np.random.default_rng(0)
    r = model.num_components
    v0 = model.vertices(np.zeros(r))
    np.testing.assert_allclose(v0, model.basis.mean_vertices, atol=1e-6)
    s = model.sample_coeffs("van", rng)
    assert s.shape == (r,) and s.dtype == np.float32
    v = model.vertices(s)
    assert v.shape == (model.template.num_vertices, 3) and v.dtype == np.float32
    batch = model.vertices(np.stack([s, np.zeros(r)]))
    assert batch.shape == (2,) + v.shape
    mesh = model.mesh(s)
    np.testing.assert_array_equal(mesh.faces, model.template.mesh.faces)
    assert mesh.uv is model.template.mesh.uv or np.array_equal(mesh.uv, model.template.mesh.uv)
    kp = model.keypoints(v)
    assert kp.shape == (len(model.template.keypoint_names), 3)
    # Type priors: sampled vans are taller and longer than sampled coupes.
    dims = {t: np.mean([model.dimensions(model.vertices(model.sample_coeffs(t, rng))) for _ in range(20)], 0)
            for t in ("coupe", "van")}
    assert dims["van"][2] > dims["coupe"][2] + 0.5 and dims["van"][0] > dims["coupe"][0]
    # Per-type dimension priors agree with the sampled type-mean shape.
    ti = VEHICLE_TYPES.index("suv")
    d = model.dimensions(model.vertices(model.type_mean_coeffs("suv")))
    np.testing.assert_allclose(d, model.basis.type_dims_mean[ti], atol=0.08)
    with pytest.raises(ValueError):
        model.sample_coeffs("truck", rng)
    # PCA shapes keep the left/right symmetry of the library.
    mv = model.template.mirror_vertex
    assert np.abs(v[mv] - v * [1, -1, 1]).max() < 1e-4


def test_basis_roundtrip_and_corrupt_files(tmp_path, model):
    p = tmp_path / "b.npz"
    save_basis(p, model.basis)
    b = load_basis(p)
    np.testing.assert_array_equal(b.directions, model.basis.directions)
    assert b.info == model.basis.info and b.version == model.basis.version
    m2 = load_model(p)
    np.testing.assert_array_equal(m2.vertices(np.ones(3)), model.vertices(np.ones(3)))

    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(BasisFileError, match="not a readable"):
        load_basis(junk)
    with pytest.raises(BasisFileError, match="not found"):
        load_basis(tmp_path / "missing.npz")
    arrays = dict(np.load(p, allow_pickle=False))
    del arrays["stds"]
    np.savez(tmp_path / "partial.npz", **arrays)
    with pytest.raises(BasisFileError, match="lacks stds"):
        load_basis(tmp_path / "partial.npz")
    arrays = dict(np.load(p, allow_pickle=False))
    arrays["directions"] = arrays["directions"][:, :10]
    np.savez(tmp_path / "shape.npz", **arrays)
    with pytest.raises(BasisFileError, match="inconsistent"):
        load_basis(tmp_path / "shape.npz")
    # A valid basis for another topology is refused by the model loader.
    arrays = dict(np.load(p, allow_pickle=False))
    arrays["mean_vertices"] = arrays["mean_vertices"][:-1]
    arrays["directions"] = arrays["directions"][:, :-1]
    np.savez(tmp_path / "other.npz", **arrays)
    with pytest.raises(BasisFileError, match="another template"):
        load_model(tmp_path / "other.npz")


def test_build_basis_validates_input():
    x = np.zeros((5, 10, 3))
    with pytest.raises(ValueError, match="unknown vehicle types"):
        build_basis(x, ["car"] * 5)
    with pytest.raises(ValueError, match="types for"):
        build_basis(x, ["suv"] * 4)


def test_sampled_shapes_are_plausible_closed_vehicles(model):
    import trimesh

    rng = np.random.default_rng(1)
    t = model.template
    body_v = t.vertex_component == 0
    body_f = body_v[t.mesh.faces].all(1)
    for ti, vt in enumerate(VEHICLE_TYPES):
        for _ in range(3):
            v = model.vertices(model.sample_coeffs(vt, rng)).astype(np.float64)
            tm = trimesh.Trimesh(v, t.mesh.faces[body_f], process=False)
            assert tm.volume > 0
            d = model.dimensions(v)
            assert np.all(np.abs(d - model.basis.type_dims_mean[ti]) < 4 * model.basis.type_dims_std[ti] + 0.15)
            assert abs(v[:, 2].min()) < 0.05  # stands on the ground
    J = model.shape_jacobian()
    s = model.sample_coeffs("suv", rng)
    np.testing.assert_allclose(model.vertices(s), model.vertices() + J @ s, atol=1e-5)
