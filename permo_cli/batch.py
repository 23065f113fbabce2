"""``permo batch INPUTS... --out-dir DIR``: capture many videos as one job (on Ray where installed)."""

from __future__ import annotations

import argparse
from pathlib import Path

from core.errors import InputError
from permo_cli.common import add_verbosity_args
from scenes.capture_run import CaptureJob


def add_parser(sub: argparse._SubParsersAction) -> None:
    from permo_cli.capture import add_capture_options

    p = sub.add_parser(
        "batch", help="capture many videos as one job (Ray: from a laptop to a cluster)",
        description="Capture every video exactly as permo-capture does, into DIR/NAME/ (NAME: the video's "
                    "name), one Ray task per video with the model loaded once per worker; without Ray (pip "
                    "install -e '.[batch]') or with --workers 1, one video after another in this process. "
                    "Videos already complete in DIR are skipped; a failed video is retried, then reported, and "
                    "the others go on. Prints a table and writes DIR/batch_report.json; exit status 1 if any "
                    "video failed.")
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="video files, folders (every video inside, or one folder of frames), or a .txt list "
                        "file: one 'VIDEO [INTRINSICS]' per line, paths relative to the list, # comments")
    p.add_argument("--out-dir", required=True, metavar="DIR", help="each video's outputs go to DIR/NAME/")
    p.add_argument("--scene", action="append", metavar="FILE",
                   help="scene file name(s) in each video's folder, as permo-capture's --out (default scene.usd; "
                        "may be given several times)")
    g = p.add_argument_group("batch")
    g.add_argument("--address", default="local", metavar="local|auto|ray://HOST:PORT",
                   help="local: start a Ray instance on this machine (default); auto: join the cluster this "
                        "machine belongs to (`ray start`); ray://HOST:PORT: a cluster's Ray client server")
    g.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes, each holding one loaded model (default: one per CPU of the "
                        "cluster, at most one per video; 1 on this machine: in-process)")
    g.add_argument("--cpus-per-task", type=float, default=1.0, metavar="X", help="CPUs each worker reserves (default 1)")
    g.add_argument("--gpus-per-task", type=float, default=0.0, metavar="X",
                   help="GPUs each worker reserves (fractions share one; default 0)")
    g.add_argument("--retries", type=int, default=1, metavar="K",
                   help="tries after a video's first failure (default 1; bad input is not retried)")
    g.add_argument("--overwrite", action="store_true", help="capture complete videos again instead of skipping them")
    add_capture_options(p)
    add_verbosity_args(p)
    p.set_defaults(func=run)


PATH_OPTIONS = ("intrinsics", "labels", "weights")
"""Capture options that name files: made absolute, since Ray workers run in folders of their own."""


def capture_options(args: argparse.Namespace) -> dict:
    """The parsed values of permo-capture's own options (:func:`add_capture_options`), by name."""
    from permo_cli.capture import add_capture_options

    probe = argparse.ArgumentParser(add_help=False)
    add_capture_options(probe)
    opts = {k: getattr(args, k) for k in vars(probe.parse_args([]))}
    for k in PATH_OPTIONS:
        if opts.get(k) is not None:
            path = Path(opts[k])
            if not path.exists():
                raise InputError(f"--{k.replace('_', '-')} {path} does not exist")
            opts[k] = str(path.absolute())
    return opts


def capture_defaults() -> dict:
    """permo-capture's default value of every argument (its own parser's, with a placeholder --out)."""
    from permo_cli.capture import build_parser

    return vars(build_parser().parse_args(["--out", "scene.usd"]))


def batch_capture_job(args: argparse.Namespace) -> CaptureJob:
    """The capture every video of the batch shares: permo-capture's defaults with the batch's
    capture options (file paths absolute); the video and its outputs are each video's own."""
    from permo_cli.capture import capture_job_from_args

    video_args = argparse.Namespace(**{**capture_defaults(), **capture_options(args)})
    video_args.quiet, video_args.verbose = True, args.verbose
    return capture_job_from_args(video_args)


def check_cameras(videos, options: dict) -> None:
    """Each video's camera (its list line's intrinsics, else --intrinsics or --fov) resolved from its first
    frame before Ray or any capture starts, so a bad file or value is one line and exit 2 up front rather
    than one failure per video. A video that cannot be read is left to fail on its own (one row of the
    report), so one damaged file does not stop a batch of many."""
    import math

    from core.frames import FrameReader, resolve_intrinsics

    fov = options.get("fov")
    if fov is not None and not (math.isfinite(fov) and 1.0 <= fov <= 179.0):
        raise InputError(f"--fov must be between 1 and 179 degrees, got {fov}")
    for v in videos:
        try:
            info = FrameReader(v.path, 0, 1, 1).info
        except InputError:
            continue
        resolve_intrinsics(info.width, info.height, v.intrinsics or options.get("intrinsics"),
                           None if v.intrinsics else fov)


def run(args: argparse.Namespace) -> int:
    """``permo batch``: the arguments' typed jobs, then the batch (:func:`scenes.batch.run_batch`)."""
    from permo_cli.capture import check_capture_options
    from scenes.batch import BatchJob, collect_videos, run_batch, summary_table
    from scenes.capture_run import SCENE_SUFFIXES

    check_capture_options(args)
    scenes = tuple(args.scene or ["scene.usd"])
    for s in scenes:
        if Path(s).name != s or Path(s).suffix.lower() not in SCENE_SUFFIXES:
            raise InputError(f"--scene {s!r}: give a file name (no folder) ending in {', '.join(SCENE_SUFFIXES)}")
    if len(set(scenes)) < len(scenes):
        raise InputError("the same --scene is given twice")
    if args.address not in ("local", "auto") and not (args.address.startswith("ray://") or ":" in args.address):
        raise InputError(f"--address must be local, auto, ray://HOST:PORT or HOST:PORT, got {args.address!r}")
    if args.retries < 0:
        raise InputError(f"--retries must be 0 or more, got {args.retries}")
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be at least 1, got {args.workers}")
    if not args.cpus_per_task > 0 or args.gpus_per_task < 0:
        raise InputError("--cpus-per-task must be positive and --gpus-per-task 0 or more")
    job = BatchJob(out_dir=Path(args.out_dir).absolute(), scenes=scenes, capture=batch_capture_job(args),
                   verbose=args.verbose)
    videos = collect_videos(args.inputs)
    check_cameras(videos, capture_options(args))
    report = run_batch(videos, job, workers=args.workers, address=args.address, retries=args.retries,
                       cpus_per_task=args.cpus_per_task, gpus_per_task=args.gpus_per_task, overwrite=args.overwrite)
    print(summary_table(report))
    return 1 if report["counts"]["failed"] else 0
