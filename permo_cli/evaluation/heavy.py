"""``permo eval heavy``: the parser; the evaluation is :mod:`benchmarks.fitting.eval_heavy`."""

from __future__ import annotations

import argparse

from benchmarks.fitting import eval_heavy
from permo_cli.report import report_command


def add_parser(evsub: argparse._SubParsersAction) -> None:
    p = evsub.add_parser("heavy", help="trucks and buses through the fit, on shaded synthetic images",
                         description=eval_heavy.__doc__)
    p.add_argument("--images", type=int, default=12, metavar="N", help="images of heavy vehicles (default 12)")
    p.add_argument("--car-images", type=int, default=8, metavar="N",
                   help="car-only images, for COCO calling cars trucks and buses (default 8)")
    p.add_argument("--seed", type=int, default=5, help="dataset seed (default 5)")
    p.add_argument("--min-px", type=int, default=800, metavar="PX", help="smallest visible area (default 800)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=report_command(eval_heavy.run, text=summary_text, job=eval_heavy.EvalHeavyJob))


def summary_text(report: dict, args: argparse.Namespace | None = None) -> str:
    """One line per setting (images / COCO's label / templates) of the report's summaries."""
    lines = []
    for name, summary in report["settings"].items():
        values = "  ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in summary.items())
        lines.append(f"{name}: {values}")
    lines.append(f"seconds per fit: {report['seconds_per_fit']:.2f}")
    return "\n".join(lines)
