"""``permo basis``: a shape basis from external CAD meshes by template-to-CAD alignment (appendix A).

    permo basis build --cad DIR --out basis.npz [--variance 0.98] [--holdout K] [--report report.json]
    permo basis eval  --cad DIR --leave-out K [--report report.json]

``build`` aligns the template to every mesh in DIR (ApolloCar3D ``car_models_json`` files or
OBJ/GLB/glTF/PLY/STL/OFF), prints the surface distance per mesh, builds the PCA basis of the aligned
shapes and writes it atomically. With ``--holdout K``, K meshes spread over the sorted list are
kept out of the PCA and reconstructed from it (leave-out error). ``eval`` runs the leave-out test
over every mesh: folds of K held-out meshes, each reconstructed by a basis built from the others.

Leave-out error of a held-out mesh: its aligned template is projected on the basis (least squares
in coefficient space) and reconstructed; reported are the per-vertex distance between the aligned
and the reconstructed template (mean and 95th percentile, mm) and the surface distance of the
reconstruction to the original CAD mesh.

Vehicle types: ApolloCar3D's ``car_type`` maps SUV -> suv, 2x (two-box) -> hatchback,
3x (three-box) -> notchback; other files use a type named in the file name, else ``--default-type``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from benchmarks.basis.leave_out import holdout_indices, leave_out_errors, leave_out_summary
from core.errors import InputError
from core.fsio import check_output_file
from core.log import progress
from core.types import VEHICLE_TYPES
from permo_cli.common import add_verbosity_args
from permo_cli.report import emit

if TYPE_CHECKING:
    from training.cad_folder import AlignedSet


def _template(preset: str):
    from perceive.vehicle_model.model import build_template
    from perceive.vehicle_model.template import PRESETS

    return build_template(PRESETS[preset])


def _aligned(args, template) -> AlignedSet:
    """The CAD folder of ``args`` aligned (through ``args.cache``; the product's
    :func:`training.cad_folder.align_folder_cached`)."""
    from training.cad_folder import align_folder_cached

    return align_folder_cached(args.cad, template, args.up, args.forward, args.default_type,
                               symmetric=not args.no_symmetric, cache=args.cache)


def alignment_summary(stats: list[dict]) -> dict:
    """Mean over meshes of each distance, the worst mesh, in millimetres."""
    keys = ["cad_to_mesh_mean_m", "cad_to_mesh_p95_m", "mesh_to_cad_mean_m", "mesh_to_cad_p95_m",
            "symmetric_mean_m", "mesh_to_cad_mean_m_no_underbody", "mesh_to_cad_p95_m_no_underbody",
            "cad_to_mesh_mean_m_exterior", "cad_to_mesh_p95_m_exterior", "symmetric_mean_m_exterior"]
    out: dict = {"meshes": len(stats)}
    for k in keys:
        vals = np.array([s[k] for s in stats])
        i = int(np.argmax(vals))
        out[k] = {
            "mean_mm": round(1000 * float(vals.mean()), 2), "median_mm": round(1000 * float(np.median(vals)), 2),
            "worst_mm": round(1000 * float(vals[i]), 2), "worst": stats[i]["name"]}
    out["meshes_symmetric_mean_over_20mm"] = int(sum(s["symmetric_mean_m"] > 0.02 for s in stats))
    out["meshes_symmetric_mean_exterior_over_20mm"] = int(sum(s["symmetric_mean_m_exterior"] > 0.02 for s in stats))
    out["meshes_cad_to_mesh_mean_over_20mm"] = int(sum(s["cad_to_mesh_mean_m"] > 0.02 for s in stats))
    out["flipped_faces_total"] = int(sum(s["flipped_faces"] for s in stats))
    out["seconds_per_mesh"] = round(float(np.mean([s["seconds"] for s in stats])), 2)
    return out


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------


def _common(p: argparse.ArgumentParser) -> None:
    from training.cad_io import DEFAULT_FORWARD, DEFAULT_UP

    p.add_argument("--cad", required=True, metavar="DIR",
                   help="folder of CAD meshes: ApolloCar3D car_models_json .json, or .obj/.glb/.gltf/.ply/.stl/.off")
    g = p.add_argument_group("mesh axes (OBJ/GLB/PLY only; ApolloCar3D JSON axes are fixed)")
    g.add_argument("--up", default=DEFAULT_UP, choices=["+x", "-x", "+y", "-y", "+z", "-z"],
                   help=f"up axis of the files (default {DEFAULT_UP}, glTF)")
    g.add_argument("--forward", default=DEFAULT_FORWARD, choices=["+x", "-x", "+y", "-y", "+z", "-z"],
                   help=f"axis the car's front points along (default {DEFAULT_FORWARD}, glTF)")
    p.add_argument("--default-type", default="notchback", choices=VEHICLE_TYPES,
                   help="vehicle type of meshes without one (default notchback)")
    p.add_argument("--variance", type=float, default=0.98,
                   help="fraction of shape variance the basis keeps (default 0.98)")
    p.add_argument("--template", default="default", choices=["default", "fine"],
                   help="template resolution preset (default: default)")
    p.add_argument("--no-symmetric", action="store_true", help="do not symmetrise the aligned shapes")
    p.add_argument("--report", metavar="FILE", help="write the statistics as JSON")
    p.add_argument("--cache", metavar="FILE",
                   help="aligned shapes (.npz): reused when made from the same files and options, else written")
    p.add_argument("--json", action="store_true", help="print the statistics as JSON on stdout")
    add_verbosity_args(p)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("basis", help="build a shape basis from CAD meshes (template-to-CAD alignment)",
                       description=__doc__.split("\n\n")[0])
    bsub = p.add_subparsers(dest="basis_command", metavar="ACTION")
    bsub.required = True
    b = bsub.add_parser("build", help="align the template to every CAD mesh and build a PCA basis",
                        description="Align the template to every CAD mesh in --cad, report the surface "
                                    "distances and write the PCA basis of the aligned shapes.")
    _common(b)
    b.add_argument("--out", required=True, metavar="FILE", help="basis file to write (.npz)")
    b.add_argument("--holdout", type=int, default=0, metavar="K",
                   help="keep K meshes out of the basis and report their reconstruction error")
    b.set_defaults(func=run_build)
    e = bsub.add_parser("eval", help="leave-out reconstruction error of a CAD-built basis",
                        description="Every mesh is held out once (folds of K): a basis built from the "
                                    "others reconstructs it.")
    _common(e)
    e.add_argument("--leave-out", type=int, required=True, metavar="K", help="meshes held out per fold")
    e.set_defaults(func=run_eval)


def _check_common(args) -> None:
    if not 0 < args.variance <= 1:
        raise InputError(f"--variance must be in (0, 1], got {args.variance}")
    if args.report:
        check_output_file(args.report)


def _summary_lines(summ: dict) -> list[str]:
    s = summ
    return [
        f"aligned {s['meshes']} meshes, {s['seconds_per_mesh']} s each",
        (f"CAD->aligned   mean {s['cad_to_mesh_mean_m']['mean_mm']:.1f} mm (worst {s['cad_to_mesh_mean_m']['worst_mm']:.1f}, "
        f"{s['cad_to_mesh_mean_m']['worst']}), p95 {s['cad_to_mesh_p95_m']['mean_mm']:.1f} mm "
        f"(worst {s['cad_to_mesh_p95_m']['worst_mm']:.1f})"),
        (f"CAD->aligned, exterior CAD surface only: mean {s['cad_to_mesh_mean_m_exterior']['mean_mm']:.1f} mm "
        f"(worst {s['cad_to_mesh_mean_m_exterior']['worst_mm']:.1f}), p95 {s['cad_to_mesh_p95_m_exterior']['mean_mm']:.1f} mm"),
        (f"aligned->CAD   mean {s['mesh_to_cad_mean_m']['mean_mm']:.1f} mm (worst {s['mesh_to_cad_mean_m']['worst_mm']:.1f}, "
        f"{s['mesh_to_cad_mean_m']['worst']}), p95 {s['mesh_to_cad_p95_m']['mean_mm']:.1f} mm "
        f"(worst {s['mesh_to_cad_p95_m']['worst_mm']:.1f})"),
        (f"aligned->CAD without the underbody: mean {s['mesh_to_cad_mean_m_no_underbody']['mean_mm']:.1f} mm, "
        f"p95 {s['mesh_to_cad_p95_m_no_underbody']['mean_mm']:.1f} mm"),
        (f"symmetric mean {s['symmetric_mean_m']['mean_mm']:.1f} mm (worst {s['symmetric_mean_m']['worst_mm']:.1f}, "
        f"{s['symmetric_mean_m']['worst']}); flipped faces {s['flipped_faces_total']}"),
        (f"symmetric mean, outer surfaces (CAD exterior <-> aligned without underbody): "
        f"{s['symmetric_mean_m_exterior']['mean_mm']:.1f} mm (worst {s['symmetric_mean_m_exterior']['worst_mm']:.1f}, "
        f"{s['symmetric_mean_m_exterior']['worst']}; {s['meshes_symmetric_mean_exterior_over_20mm']} meshes over 20 mm)"),
    ]


def _leave_out_lines(lo: dict) -> list[str]:
    return [(f"leave-out ({lo['meshes']} meshes, r = {lo['components']}): per-vertex error mean "
            f"{lo['vertex_error_mean_mm']:.1f} mm, p95 {lo['vertex_error_p95_mm']:.1f} mm; reconstruction vs CAD: "
            f"CAD->rec mean {lo['rec_cad_to_mesh_mean_mm']:.1f} mm, rec->CAD mean {lo['rec_mesh_to_cad_mean_mm']:.1f} mm, "
            f"symmetric {lo['rec_symmetric_mean_mm']:.1f} mm; outer surfaces (CAD exterior <-> reconstruction "
            f"without underbody) {lo['rec_symmetric_mean_mm_exterior']:.1f} mm "
            f"(CAD exterior->rec {lo['rec_cad_to_mesh_mean_mm_exterior']:.1f}, "
            f"rec->CAD {lo['rec_mesh_to_cad_mean_mm_no_underbody']:.1f})")]


def run_build(args: argparse.Namespace) -> int:
    from perceive.vehicle_model.basis import build_basis, save_basis

    _check_common(args)
    check_output_file(args.out)
    if args.holdout < 0:
        raise InputError("--holdout must be >= 0")
    template = _template(args.template)
    aligned = _aligned(args, template)
    n = len(aligned.names)
    held = holdout_indices(n, args.holdout) if args.holdout else np.zeros(0, dtype=int)
    train = np.setdiff1d(np.arange(n), held)
    if len(train) < 3:
        raise InputError(f"need at least 3 meshes to build a basis from, have {len(train)} "
                         f"({n} in {args.cad}, {len(held)} held out)")
    info = {"builder": "permo_cli.basis", "source": str(Path(args.cad).resolve()),
            "cad_meshes": [aligned.names[i] for i in train], "heldout_meshes": [aligned.names[i] for i in held],
            "template": template.fingerprint(), "template_config": template.config.to_dict()}
    basis = build_basis(aligned.vertices[train], [aligned.types[i] for i in train], variance=args.variance,
                        version="cad", info=info, box_vertex_mask=template.box_vertex_mask)
    summ = alignment_summary(aligned.stats)
    basis.info["alignment_mm"] = {k: v for k, v in summ.items()}
    out = {"alignment_summary": summ, "per_mesh": aligned.stats, "components": basis.num_components}
    lines = _summary_lines(summ)
    if len(held):
        rows = leave_out_errors(aligned, held, template, args.variance)
        lo = leave_out_summary(rows)
        basis.info["heldout_error_mm"] = lo
        out["leave_out"] = {"summary": lo, "per_mesh": rows}
        lines += _leave_out_lines(lo)
    save_basis(args.out, basis)
    lines.append(f"wrote {args.out}: {basis.num_components} components from {len(train)} meshes")
    emit(out, args, lambda _r, _args: "\n".join(lines), out=args.report)  # --out is the basis file
    return 0


def run_eval(args: argparse.Namespace) -> int:
    _check_common(args)
    template = _template(args.template)
    aligned = _aligned(args, template)
    n = len(aligned.names)
    k = args.leave_out
    if k < 1 or n - k < 3:
        raise InputError(f"--leave-out must be between 1 and {n - 3} for {n} meshes, got {k}")
    order = np.arange(n)
    rows = []
    folds = [order[i::int(np.ceil(n / k))] for i in range(int(np.ceil(n / k)))]
    for held in progress(folds, total=len(folds), desc="leave-out", unit="fold"):
        rows += leave_out_errors(aligned, np.asarray(held), template, args.variance)
    lo = leave_out_summary(rows)
    summ = alignment_summary(aligned.stats)
    out = {"alignment_summary": summ, "per_mesh": aligned.stats,
           "leave_out": {"summary": lo, "folds": len(folds), "per_mesh": rows}}
    lines = _summary_lines(summ) + _leave_out_lines(lo)
    emit(out, args, lambda _r, _args: "\n".join(lines), out=args.report)
    return 0


__all__ = ["add_parser", "alignment_summary", "run_build", "run_eval"]
