"""``permo template``: inspect, render and rebuild the deformable vehicle model.

    permo template info [--json] [--basis FILE]
    permo template render --out DIR [--basis FILE] [--size WxH]
    permo template build-basis --out FILE [--seed 0] [--per-type 30] [--variance 0.995] [--preset default]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.log import get_logger, progress
from permo_cli.common import add_verbosity_args
from permo_cli.report import emit

log = get_logger(__name__)

SHIPPED_VARIANCE = 0.995
"""Variance the shipped basis keeps (at least the 0.98 the design asks). On the default template
and library seed 0 it gives r = 11 (99.58 %) and a held-out reconstruction error of mean 16.6 mm /
max 75 mm; 0.98 would give r = 6 with mean 36.7 mm / max 182 mm."""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("template", help="the deformable vehicle model: info, renders, basis rebuild",
                       description="Inspect the part-labelled template and its PCA shape basis, render the "
                                   "PCA figure and the UV atlas, or rebuild the shipped basis.")
    tsub = p.add_subparsers(dest="template_command", metavar="ACTION")
    tsub.required = True

    pi = tsub.add_parser("info", help="parts, counts, components, explained variance, types")
    pi.add_argument("--json", action="store_true", help="print JSON on stdout")
    pi.add_argument("--basis", metavar="FILE", help="basis .npz (default: the shipped one)")
    add_verbosity_args(pi)
    pi.set_defaults(func=run_info)

    pr = tsub.add_parser("render", help="PNGs of the mean, +-2 sigma of the top 3 components, the UV atlas")
    pr.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    pr.add_argument("--basis", metavar="FILE", help="basis .npz (default: the shipped one)")
    pr.add_argument("--size", default="480x320", metavar="WxH", help="size of each view (default 480x320)")
    add_verbosity_args(pr)
    pr.set_defaults(func=run_render)

    pb = tsub.add_parser("build-basis", help="rebuild the PCA basis from the procedural library",
                         description="Sample the procedural library (deterministic for a seed), hold out "
                                     "every 10th vehicle of each type, run PCA on the rest and write the "
                                     "basis .npz (the shipped file is "
                                     "perceive/data/vehicle_model_v1.npz, built with the defaults).")
    pb.add_argument("--out", required=True, metavar="FILE", help="basis .npz to write")
    pb.add_argument("--seed", type=int, default=0, help="library seed (default 0)")
    pb.add_argument("--per-type", type=int, default=30, metavar="N", help="vehicles per type (default 30)")
    pb.add_argument("--variance", type=float, default=SHIPPED_VARIANCE,
                    help=f"explained-variance fraction that sets r (default {SHIPPED_VARIANCE})")
    pb.add_argument("--preset", choices=("default", "fine"), default="default", help="template resolution")
    pb.add_argument("--version", default="vehicle_model_v1", help="version tag stored in the file")
    add_verbosity_args(pb)
    pb.set_defaults(func=run_build_basis)


def _model(path: str | None):
    from perceive.vehicle_model.model import load_default_model, load_model

    if path is None:
        return load_default_model()
    if not Path(path).is_file():
        raise InputError(f"basis file {path} not found")
    return load_model(path)


def run_info(args: argparse.Namespace) -> int:
    from perceive.vehicle_model.model import info_dict

    emit(info_dict(_model(args.basis)), args, _info_text)
    return 0


def _info_text(d: dict, _args: argparse.Namespace) -> None:
    ev = d["explained_variance"]
    print(f"vehicle model {d['version']}: {d['vertices']} vertices, {d['faces']} faces, "
          f"{len(d['components'])} components, {d['keypoints']['count']} keypoints, "
          f"atlas {d['atlas']['size']}x{d['atlas']['size']} ({d['atlas']['coverage']:.0%} used)")
    print("components: " + ", ".join(f"{c['name']} ({c['vertices']} v, {c['faces']} f)" for c in d["components"]))
    print(f"{'part':<22}{'vertices':>9}{'faces':>7}  mirror")
    for p in d["parts"]:
        print(f"{p['name']:<22}{p['vertices']:>9}{p['faces']:>7}  {p['mirror']}")
    print(f"PCA: r = {ev['r']} components explain {ev['cumulative']:.4f} of the variance "
          f"(target {ev['target']}); top: " + ", ".join(f"{x:.3f}" for x in ev["ratio"][:5]))
    ho = d["basis_info"].get("heldout_error_mm")
    if ho:
        print(f"held-out reconstruction error: mean {ho['mean']:.1f} mm, max {ho['max']:.1f} mm "
              f"({d['basis_info'].get('num_heldout')} vehicles)")
    print(f"{'type':<11}{'train':>6}  mean L x W x H (m)")
    for t in d["types"]:
        L, W, H = t["dims_mean_lwh_m"]
        print(f"{t['name']:<11}{t['train_shapes'] or 0:>6}  {L:.2f} x {W:.2f} x {H:.2f}")


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--size must look like 480x320, got {text!r}") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise InputError("--size must be between 16x16 and 4096x4096")
    return w, h


def run_render(args: argparse.Namespace) -> int:
    from core.fsio import ensure_dir
    from core.types import PART_NAMES
    from perceive.vehicle_model.atlas import PART_RGB, part_atlas_rgb
    from perceive.vehicle_model.render import PartRenderer, grid_image, label_image, write_png

    w, h = _parse_size(args.size)
    out = ensure_dir(args.out)
    model = _model(args.basis)
    t0 = time.perf_counter()
    renderer = PartRenderer(w, h)
    r = model.num_components
    jobs = [("mean", None)]
    for k in range(min(3, r)):
        for sgn, tag in ((-2.0, "minus2sd"), (2.0, "plus2sd")):
            c = np.zeros(r, np.float32)
            c[k] = sgn
            jobs.append((f"pc{k + 1}_{tag}", c))
    views = {}
    try:
        for name, coeffs in progress(jobs, total=len(jobs), desc="rendering", unit="shape"):
            mesh = model.mesh(coeffs)
            img = np.concatenate([renderer.render(mesh, "front_left"), renderer.render(mesh, "left")], axis=1)
            views[name] = img
            write_png(out / f"{name}.png", img)
    finally:
        renderer.close()
    # The paper's PCA figure: one row per component, -2 sigma | mean | +2 sigma.
    rows = []
    for k in range(min(3, r)):
        rows.append([label_image(views[f"pc{k + 1}_minus2sd"], f"PC{k + 1} -2sd"),
                     label_image(views["mean"], "mean"),
                     label_image(views[f"pc{k + 1}_plus2sd"], f"PC{k + 1} +2sd")])
    write_png(out / "pca_grid.png", grid_image(rows))
    atlas = part_atlas_rgb(model.template.atlas_part)
    write_png(out / "uv_atlas_parts.png", atlas)
    write_png(out / "uv_atlas_prior.png", model.template.prior_atlas)
    # A legend so the part colours can be read.
    import cv2

    legend = np.full((22 * len(PART_NAMES) + 8, 260, 3), 255, np.uint8)
    for i, n in enumerate(PART_NAMES):
        y = 6 + 22 * i
        legend[y:y + 16, 6:30] = PART_RGB[i]
        cv2.putText(legend, n, (38, y + 13), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    write_png(out / "part_legend.png", legend)
    n_files = len(jobs) + 4
    log.info("wrote %d PNGs to %s in %.1f s", n_files, out, time.perf_counter() - t0)
    print(out)
    return 0


def run_build_basis(args: argparse.Namespace) -> int:
    from core.fsio import check_output_file
    from perceive.vehicle_model.basis import save_basis
    from perceive.vehicle_model.model import build_library_basis
    from perceive.vehicle_model.template import PRESETS

    if args.per_type < 3:
        raise InputError("--per-type must be at least 3")
    if not 0.5 <= args.variance <= 1.0:
        raise InputError("--variance must be in [0.5, 1]")
    out = check_output_file(args.out)
    t0 = time.perf_counter()
    basis = build_library_basis(config=PRESETS[args.preset], per_type=args.per_type, seed=args.seed,
                                variance=args.variance, version=args.version)
    save_basis(out, basis)
    ho = basis.info.get("heldout_error_mm", {})
    log.info("basis: r = %d explains %.4f; held-out error mean %.1f mm, max %.1f mm; %.1f s",
             basis.num_components, float(basis.explained_variance_ratio.sum()), ho.get("mean", float("nan")),
             ho.get("max", float("nan")), time.perf_counter() - t0)
    print(out)
    return 0
