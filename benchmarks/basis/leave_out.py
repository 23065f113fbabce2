"""Leave-out error of a CAD shape basis (``permo basis build --holdout``, ``permo basis eval``).

A held-out mesh's aligned template is projected on a basis built from the other meshes (least squares
in coefficient space) and reconstructed; reported are the per-vertex distance between the aligned and
the reconstructed template (mean and 95th percentile, mm) and the surface distance of the
reconstruction to the original CAD mesh.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from core.errors import InputError

if TYPE_CHECKING:
    from training.cad_folder import AlignedSet


def holdout_indices(n: int, k: int) -> np.ndarray:
    """K indices spread evenly over 0..n-1 (deterministic)."""
    return np.unique(np.round(np.linspace(0, n - 1, k) if k > 1 else [n // 2]).astype(int))


def leave_out_errors(aligned: AlignedSet, held: np.ndarray, template, variance: float,
                     samples: int = 20000) -> list[dict]:
    """Build a basis without ``held`` and reconstruct each held-out mesh from it."""
    from perceive.vehicle_model.basis import build_basis
    from training.cad_align import surface_distance, underbody_faces

    n = len(aligned.names)
    train = np.setdiff1d(np.arange(n), held)
    if len(train) < 3:
        raise InputError(f"leave-out of {len(held)} of {n} meshes leaves fewer than 3 to build a basis from")
    basis = build_basis(aligned.vertices[train], [aligned.types[i] for i in train], variance=variance,
                        box_vertex_mask=template.box_vertex_mask)
    out = []
    for i in held:
        X = aligned.vertices[i]
        rec = basis.vertices(basis.project(X)).astype(np.float64)
        err = np.linalg.norm(rec - X, axis=1)
        cad = aligned.cads[i]
        sd = surface_distance(rec, template.mesh.faces, cad.vertices, cad.faces, samples=samples)
        keep = ~underbody_faces(rec, template.mesh.faces, template.mesh.face_part)
        outer = surface_distance(rec, template.mesh.faces, cad.vertices, cad.faces, samples=samples,
                                 mesh_face_mask=keep, cad_exterior_only=True)
        out.append({"name": aligned.names[i], "components": basis.num_components,
                    "vertex_error_mean_mm": 1000 * float(err.mean()),
                    "vertex_error_p95_mm": 1000 * float(np.percentile(err, 95)),
                    "rec_cad_to_mesh_mean_mm": 1000 * sd.cad_to_mesh_mean,
                    "rec_cad_to_mesh_p95_mm": 1000 * sd.cad_to_mesh_p95,
                    "rec_mesh_to_cad_mean_mm": 1000 * sd.mesh_to_cad_mean,
                    "rec_mesh_to_cad_p95_mm": 1000 * sd.mesh_to_cad_p95,
                    "rec_symmetric_mean_mm": 1000 * sd.symmetric_mean,
                    "rec_cad_to_mesh_mean_mm_exterior": 1000 * outer.cad_to_mesh_mean,
                    "rec_mesh_to_cad_mean_mm_no_underbody": 1000 * outer.mesh_to_cad_mean,
                    "rec_symmetric_mean_mm_exterior": 1000 * outer.symmetric_mean,
                    "rec_symmetric_p95_mm_exterior": 1000 * outer.symmetric_p95})
    return out


def leave_out_summary(rows: list[dict]) -> dict:
    """Mean of each distance over the held-out meshes, the worst vertex error and the basis sizes."""
    keys = [k for k in rows[0] if "_mm" in k]
    return {"meshes": len(rows), **{k: round(float(np.mean([r[k] for r in rows])), 2) for k in keys},
            "worst_vertex_error_mean_mm": round(float(max(r["vertex_error_mean_mm"] for r in rows)), 2),
            "components": sorted({r["components"] for r in rows})}
