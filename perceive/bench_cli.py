"""``permo bench``: throughput benchmarks. Sub-benchmarks are listed in BENCH_SUBCOMMANDS; each
module exposes ``add_bench_parser(sub)`` (e.g. ``permo bench synth``); other issues add theirs."""

from __future__ import annotations

import argparse
import importlib

BENCH_SUBCOMMANDS: tuple[str, ...] = (
    "benchmarks.synth.bench",
    "benchmarks.fitting.bench",
    "benchmarks.network.bench",
    "benchmarks.pipeline.perceive_bench",
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="measure throughput of the product's stages",
                       description="Benchmarks on this machine; results on stdout (--json for machines).")
    s = p.add_subparsers(dest="bench_command", metavar="WHAT")
    s.required = True
    for module in BENCH_SUBCOMMANDS:
        importlib.import_module(module).add_bench_parser(s)
