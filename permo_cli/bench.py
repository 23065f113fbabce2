"""``permo bench``: throughput benchmarks of the product's stages; the benchmarks themselves are in
:mod:`benchmarks` (one ``run`` per benchmark), the parsers here, in the order ``permo bench --help`` lists them."""

from __future__ import annotations

import argparse

from benchmarks.capture import bench_capture
from benchmarks.fitting import bench as fit_bench
from benchmarks.network import bench as network_bench
from benchmarks.pipeline import perceive_bench
from benchmarks.synth import bench as synth_bench
from perceive.detect import DETECTOR_NAMES
from perceive.detect import PRESETS as DETECTOR_PRESETS
from perceive.fitting.config import PRESETS as FIT_PRESETS
from perceive.fitting.size_priors import SIZE_SOURCES
from permo_cli.common import add_verbosity_args
from permo_cli.report import report_command
from scenes.config import CAMERA_MOTIONS


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="measure throughput of the product's stages",
                       description="Benchmarks on this machine; results on stdout (--json for machines).")
    s = p.add_subparsers(dest="bench_command", metavar="WHAT")
    s.required = True
    for add in (_synth, _fit, _network, _perceive_folder, _capture):
        add(s)


def _synth(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth", help="labelled synthetic images per second",
                       description="Generates --count labelled images --repeats times into a temporary folder "
                                   "with --workers processes and reports the median images/s over the runs: wall clock "
                                   "including worker start-up, and steady state (workers / median seconds per image).")
    p.add_argument("--count", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--camera", default="kitti")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    add_verbosity_args(p)
    p.set_defaults(func=report_command(synth_bench.run, synth_bench.format_text, job=synth_bench.SynthBenchJob))

def _fit(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fit", help="pose+shape fitting time per frame with N vehicles",
                       description="Median time of Fitter.fit_frame on a rendered frame with exact dense inputs.")
    p.add_argument("--vehicles", type=int, default=10)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--preset", default="lm", choices=tuple(FIT_PRESETS), help="fitting preset (default lm)")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--threads", type=int, default=1, help="torch threads (the silhouette step)")
    p.add_argument("--size-prior", default="model", choices=(*SIZE_SOURCES, "none"),
                   help="metric size prior of the fit (default model: the synthetic frame's own library)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=report_command(fit_bench.run, job=fit_bench.FitBenchJob))

def _network(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("perceive", help="detection + dense head time per 1242x375 frame with N vehicles",
                       description="Median wall time of the detector and of the dense head on a rendered frame.")
    p.add_argument("--vehicles", type=int, default=10)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--preset", default="default", choices=tuple(DETECTOR_PRESETS), help="detector preset")
    p.add_argument("--weights", metavar="PT")
    p.add_argument("--threads", type=int, default=1, help="torch threads of the dense head (default 1, as permo-capture uses)")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=report_command(network_bench.run, job=network_bench.NetworkBenchJob))

def _perceive_folder(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("perceive-folder", help="start-up and per-frame CPU of `permo perceive DIR --out-dir OUT`",
                       description="Runs `permo perceive` on a folder's N images and on 2N (each image twice), "
                                   "each in a fresh process, --repeats times; start-up = 2 CPU(N) - CPU(2N), "
                                   "per frame = (CPU(2N) - CPU(N)) / N; medians over the repeats.")
    p.add_argument("--images", required=True, metavar="DIR", help="folder of images (e.g. KITTI image_2)")
    p.add_argument("--intrinsics", metavar="PATH", help="calib file, or folder of per-stem calibs (KITTI calib)")
    p.add_argument("--frames", type=int, default=None, metavar="N", help="use the first N images (default all)")
    p.add_argument("--repeats", type=int, default=3, metavar="R", help="pairs of runs (default 3)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=report_command(perceive_bench.run, perceive_bench.format_text, job=perceive_bench.PerceiveBenchJob))

def _capture(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "capture", help="per-stage ms per frame and peak memory of the whole capture, 1-20 vehicles",
        description=bench_capture.__doc__.split("\n\n")[0] + " Fixed synthetic clips (1242x375, static camera), rendered once "
                    "into the user cache; each measurement in a fresh process; medians over --repeat runs.")
    p.add_argument("--vehicles", default="1,5,10,20", metavar="N,N,..", help="vehicle counts (default 1,5,10,20)")
    p.add_argument("--frames", type=int, default=30, help="frames per timing run (default 30)")
    p.add_argument("--repeat", type=int, default=3, help="runs per configuration (default 3)")
    p.add_argument("--detector", default="ssd-mobilenet", choices=DETECTOR_NAMES,
                   help="2D detection backend (default ssd-mobilenet; gt: the clip's exact boxes)")
    p.add_argument("--fit", default="lm", choices=tuple(FIT_PRESETS))
    p.add_argument("--texture", action="store_true", help="also extract textures (the texture column)")
    p.add_argument("--camera-motion", default="estimate", choices=CAMERA_MOTIONS)
    p.add_argument("--threads", type=int, default=2,
                   help="torch intra-op threads (default 2: what permo-capture gets from torch on a 2-core "
                        "machine, as it sets none). On a shared, oversubscribed machine 1 can be much faster")
    m = p.add_argument_group("memory against video length",
                             "a stream of periodic traffic: vehicles keep entering and leaving the view, each pass a new track")
    m.add_argument("--memory-frames", default="100,1000", metavar="N,N",
                   help="stream lengths of the memory check (default 100,1000; '' to skip it)")
    m.add_argument("--memory-vehicles", type=int, default=5,
                   help="vehicles driving round the memory check's traffic loop (default 5)")
    m.add_argument("--memory-detector", default="gt", choices=DETECTOR_NAMES,
                   help="detector of the memory check (default gt: cheap, so 1000 frames fit in minutes)")
    p.add_argument("--json", action="store_true", help="print JSON on stdout")
    p.add_argument("--out", metavar="FILE", help="also write the JSON report to FILE")
    add_verbosity_args(p)
    p.set_defaults(func=report_command(bench_capture.run, bench_capture.format_table, job=bench_capture.CaptureBenchJob))
