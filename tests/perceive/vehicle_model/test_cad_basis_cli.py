"""``permo basis build|eval``: bad inputs end with one line and status 2; a small end-to-end build."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from benchmarks.basis.leave_out import holdout_indices
from perceive.vehicle_model.basis import load_basis
from perceive.vehicle_model.model import build_template
from permo_cli.main import permo_main
from training.cad_folder import APOLLO_TYPES, vehicle_type_of
from training.cad_io import CadMesh, axis_rotation


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_bad_inputs_end_with_one_line(tmp_path, capsys):
    out = str(tmp_path / "b.npz")
    assert permo_main(["basis", "build", "--cad", str(tmp_path / "missing"), "--out", out, "-q"]) == 2
    assert "does not exist" in _err_line(capsys)
    (tmp_path / "empty").mkdir()
    assert permo_main(["basis", "build", "--cad", str(tmp_path / "empty"), "--out", out, "-q"]) == 2
    assert "holds no meshes" in _err_line(capsys)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "car.json").write_text('{"vertices": [[0, 0, 0]], "faces": ')
    assert permo_main(["basis", "build", "--cad", str(bad), "--out", out, "-q"]) == 2
    assert "not a readable JSON" in _err_line(capsys)
    assert permo_main(["basis", "eval", "--cad", str(bad), "--leave-out", "1", "--variance", "2", "-q"]) == 2
    assert "--variance" in _err_line(capsys)
    assert not (tmp_path / "b.npz").exists()


def test_types_and_holdout_split():
    v = np.zeros((4, 3))
    f = np.zeros((1, 3), int)
    assert vehicle_type_of(CadMesh("a", v, f, car_type="SUV"), "notchback") == "suv"
    assert vehicle_type_of(CadMesh("a", v, f, car_type="2x"), "notchback") == "hatchback"
    assert vehicle_type_of(CadMesh("a", v, f, car_type="3x"), "suv") == "notchback"
    assert vehicle_type_of(CadMesh("my_pickup_01", v, f), "notchback") == "pickup"
    assert vehicle_type_of(CadMesh("thing", v, f), "van") == "van"
    assert set(APOLLO_TYPES) == {"suv", "2x", "3x"}
    h = holdout_indices(60, 12)
    assert len(h) == 12 and h[0] == 0 and h[-1] == 59


@pytest.mark.slow
def test_build_and_eval_on_synthetic_obj_meshes(tmp_path, capsys):
    template = build_template()
    V0 = np.asarray(template.mesh.vertices, np.float64)
    F = np.asarray(template.mesh.faces)
    cad_dir = tmp_path / "cad"
    cad_dir.mkdir()
    R = axis_rotation("+y", "+z")  # files written in the default glTF axes
    comp = np.asarray(template.vertex_component)
    for i, (sx, sz) in enumerate([(0.92, 0.95), (1.0, 1.0), (1.05, 1.08), (1.1, 0.97)]):
        S = np.array([sx, 1.0 + 0.5 * (sx - 1), sz])
        V = V0 * S
        for w in range(1, 5):  # wheels keep their shape (round), their centres follow the body
            c = V0[comp == w].mean(0)
            V[comp == w] = V0[comp == w] - c + c * S
        trimesh.Trimesh(V @ R, F, process=False).export(cad_dir / f"car{i}.obj")
    out, rep, cache = tmp_path / "basis.npz", tmp_path / "rep.json", tmp_path / "aligned.npz"
    rc = permo_main(["basis", "build", "--cad", str(cad_dir), "--out", str(out), "--holdout", "1",
                     "--report", str(rep), "--cache", str(cache), "-q"])
    assert rc == 0, capsys.readouterr().err
    basis = load_basis(out)
    assert basis.num_vertices == template.num_vertices
    assert basis.info["template"] == template.fingerprint()
    report = json.loads(rep.read_text())
    assert report["alignment_summary"]["meshes"] == 4
    assert report["alignment_summary"]["symmetric_mean_m"]["mean_mm"] < 10
    assert report["leave_out"]["summary"]["meshes"] == 1
    assert cache.is_file()
    capsys.readouterr()
    rc = permo_main(["basis", "eval", "--cad", str(cad_dir), "--leave-out", "1", "--cache", str(cache), "--json",
                     "--variance", "1.0",
                     "-q"])
    assert rc == 0
    ev = json.loads(capsys.readouterr().out)
    assert ev["leave_out"]["summary"]["meshes"] == 4 and ev["leave_out"]["folds"] == 4
    # the shapes differ by body scales only, so three of them span the fourth closely
    lo = ev["leave_out"]["summary"]
    assert lo["vertex_error_mean_mm"] < 15 and lo["rec_symmetric_mean_mm"] < 10, lo
