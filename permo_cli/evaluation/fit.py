"""``permo eval fit``: the parser; the evaluation is :mod:`benchmarks.fitting.eval_fit`."""

from __future__ import annotations

import argparse

from benchmarks.fitting import eval_fit
from perceive.config import INITIAL_POSITIONS
from perceive.fitting.size_priors import SIZE_SOURCES
from permo_cli.report import report_command


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fit", help="pose/shape ablation (A, A+B, A+B+C, joint) on synthetic data",
                       description=eval_fit.__doc__)
    p.add_argument("--data", required=True, metavar="DIR", help="a `permo synth images` folder (validation seed)")
    p.add_argument("--dense", default="net", choices=("gt", "net"), help="exact or predicted dense inputs")
    p.add_argument("--weights", metavar="PT", help="dense-network weights for --dense net (default: shipped)")
    p.add_argument("--presets", default=None,
                   help="comma-separated fitting presets (default A,A+B,A+B+C,lm,joint; with --ablation one, default lm)")
    p.add_argument("--max-images", type=int, default=40)
    p.add_argument("--min-visible-px", type=int, default=400)
    p.add_argument("--no-ground", action="store_true", help="fit without the ground-plane prior")
    p.add_argument("--position", default="learned", choices=INITIAL_POSITIONS,
                   help="initial position for (C): the learned regressor or the geometric estimate")
    p.add_argument("--position-weights", metavar="PT", help="learned position regressor (default: shipped)")
    p.add_argument("--views", type=int, default=10, help="silhouette azimuths for shape similarity")
    p.add_argument("--size-prior", default="none", choices=(*SIZE_SOURCES, "none"),
                   help="metric size prior of the fit: none (default: on synthetic data the type prior on the shape "
                        "coefficients already holds the size; the metric prior measured 27.7 against 34.7 A3DP-Abs), "
                        "model (the CAD library's statistics) or kitti (real cars)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", type=_fit_option,
                   help="override a FitConfig field for every preset (e.g. yaw_hypotheses=false, lambda_box=0); "
                        "repeatable")
    p.add_argument("--ablation", action="store_true",
                   help="instead of the presets: the steps of the real-frame fitting (issue 14) on one preset, "
                        "switched on in turn from all off (tight boxes, ground contact by distance, box term, "
                        "yaw hypotheses, fit-quality score = the default) and each flipped alone (the size prior "
                        "is toggled on: off by default here); benchmarks.fitting.ablation")
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", metavar="JSON", help="also write the results here")
    p.set_defaults(func=report_command(eval_fit.run, eval_fit.format_text, job=eval_fit.EvalFitJob))


def _fit_option(text: str) -> tuple[str, object]:
    """KEY=VALUE of a FitConfig field, the value parsed by the field's type."""
    import dataclasses

    from perceive.fitting.config import FitConfig

    key, sep, value = text.partition("=")
    fields = {f.name: f for f in dataclasses.fields(FitConfig)}
    if not sep or key not in fields:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE with KEY a FitConfig field ({', '.join(sorted(fields))}), "
                                         f"got {text!r}")
    default = getattr(FitConfig(), key)
    try:
        if isinstance(default, bool):
            if value.lower() not in ("true", "false", "1", "0"):
                raise ValueError(value)
            return key, value.lower() in ("true", "1")
        if isinstance(default, int):
            return key, int(value)
        if isinstance(default, float):
            return key, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{key}: cannot parse {value!r} as {type(default).__name__}") from None
    return key, (None if value.lower() == "none" else value)
