"""``permo eval capture``: the parser; the evaluation is :mod:`benchmarks.capture.eval_capture`."""

from __future__ import annotations

import argparse

from benchmarks.capture import eval_capture
from perceive.config import PerceiveConfig
from perceive.detect import DETECTOR_NAMES, detect_settings
from perceive.fitting.config import PRESETS as FIT_PRESETS
from perceive.fitting.config import fit_config
from perceive.fitting.size_priors import SIZE_SOURCES
from permo_cli.common import add_verbosity_args
from permo_cli.report import report_command
from scenes.config import CAMERA_MOTIONS, CaptureConfig
from tracking.config import PRESETS as TRACKER_PRESETS
from tracking.config import PlausibilityConfig


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "capture", help="MOTA, IDF1, HOTA and world-frame trajectory error of the whole capture on a synthetic clip",
        description="Run permo-capture's pipeline on a `permo synth video` clip and score it against the clip's "
                    "ground truth: MOTA and IDF1 (py-motmetrics), HOTA, and the RMS world-frame position error of "
                    "matched vehicles within --max-range of the camera (worlds aligned by the first camera pose "
                    "only). Also: the same error in the camera frame, the per-frame fits' error and recall, and "
                    "the camera's drift, to tell tracking, fitting and ego-motion errors apart.")
    src = p.add_argument_group("clip")
    src.add_argument("--clip", metavar="DIR", help="a `permo synth video` folder")
    src.add_argument("--synthetic", action="store_true",
                     help="use (and make once, in ~/.cache/permo-capture/clips) a clip of --frames at --seed")
    src.add_argument("--frames", type=int, default=60, help="--synthetic: clip length (default 60)")
    src.add_argument("--seed", type=int, default=0, help="--synthetic: seed (default 0)")
    src.add_argument("--ego-motion", action="store_true", help="--synthetic: the camera drives along its lane")
    src.add_argument("--max-frames", type=int, metavar="N", help="capture only the first N frames")
    c = p.add_argument_group("capture")
    c.add_argument("--detector", default="ssd-mobilenet", choices=DETECTOR_NAMES,
                   help="2D detection backend (gt: the clip's label_2 boxes)")
    c.add_argument("--camera-motion", default="estimate", choices=CAMERA_MOTIONS,
                   help="estimate the camera's motion from the background (default) or assume it stands still")
    c.add_argument("--fit", default="lm", choices=tuple(FIT_PRESETS),
                   help="fitting preset (default lm)")
    c.add_argument("--size-prior", default="none", choices=("none", *SIZE_SOURCES),
                   help="metric size prior of the fit: none (default, as `permo eval fit` on synthetic data: the "
                        "shape prior holds the CAD vehicles' sizes), model (the CAD library's statistics) or kitti "
                        "(real cars, what permo-capture uses on video)")
    c.add_argument("--tracker-preset", default="default", choices=tuple(TRACKER_PRESETS),
                   help="tracker preset of tracking.config.PRESETS (default 'default')")
    c.add_argument("--camera-height", default="truth", choices=("truth", "estimate"),
                   help="truth (default): give the capture the clip's camera height and a level pitch; estimate: "
                        "leave height, pitch and roll to the capture's calibration and report the estimate's error")
    c.add_argument("--texture", action="store_true", help="also extract textures (slower; not scored)")
    c.add_argument("--track-search", choices=("on", "off"), default=None,
                   help="look again where a track predicts a vehicle and none was detected (default: the "
                        "capture's, CaptureConfig.track_search; never with --detector gt)")
    c.add_argument("--no-refit", action="store_true",
                   help="leave the tracks as the tracker smoothed them (no track-level refit)")
    c.add_argument("--no-plausibility", action="store_true",
                   help="score the tracks without the export's plausibility repair (figures still reported)")
    m = p.add_argument_group("scoring")
    m.add_argument("--threshold", type=float, default=2.0, metavar="M", help="BEV match distance, metres (default 2)")
    m.add_argument("--max-range", type=float, default=30.0, metavar="M",
                   help="evaluate vehicles within this BEV distance of the camera (default 30)")
    p.add_argument("--dump", metavar="DIR", help="also write gt.txt and pred.txt (KITTI tracking) of what was scored")
    p.add_argument("--json", action="store_true", help="print JSON on stdout")
    p.add_argument("--out", metavar="FILE", help="also write the JSON report to FILE")
    add_verbosity_args(p)
    p.set_defaults(func=report_command(eval_capture.run, eval_capture.format_report, job=eval_capture_job))


def capture_config_from_args(args: argparse.Namespace) -> CaptureConfig:
    """The capture of ``permo eval capture`` (the camera is the clip's: set by the evaluation)."""
    size = None if args.size_prior == "none" else args.size_prior
    pcfg = PerceiveConfig(detect=detect_settings(args.detector), fit=fit_config(args.fit, size), texture=args.texture)
    return CaptureConfig(perceive=pcfg, tracker=TRACKER_PRESETS[args.tracker_preset], camera_motion=args.camera_motion,
                         refit=not args.no_refit,
                         track_search=(CaptureConfig.track_search if args.track_search is None
                                       else args.track_search == "on"),
                         plausibility=PlausibilityConfig(enabled=not args.no_plausibility))


def eval_capture_job(args: argparse.Namespace) -> eval_capture.EvalCaptureJob:
    """The typed job of ``permo eval capture``'s arguments: its configuration and the clip and scoring."""
    from dataclasses import replace

    from permo_cli.report import typed_job

    # ``config`` is no argument: the placeholder is replaced at once by the resolved tree.
    job = typed_job(eval_capture.EvalCaptureJob)(argparse.Namespace(**vars(args), config=None))
    return replace(job, config=capture_config_from_args(args))
