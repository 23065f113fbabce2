"""The ``permo-capture VIDEO --out scene.usd`` job (its parser is :mod:`permo_cli.capture`): checks every
input and output first, then captures and writes the scenes, the assets and the report."""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
from pathlib import Path

from core.errors import InputError
from core.fsio import (
    check_distinct_outputs,
    check_output_file,
    ensure_dir,
    part_path,
    remove_stale_parts,
    undo_on_failure,
)
from core.log import get_logger
from scenes.config import CaptureConfig

log = get_logger(__name__)

SCENE_SUFFIXES = (".usd", ".usda", ".usdc", ".glb", ".xosc", ".txt", ".xodr")
DEMO_FRAMES = 40
DEMO_SEED = 0


def check_capture_options(args: argparse.Namespace) -> None:
    """The checks of :func:`add_capture_options`' values that need no input file (``permo batch``
    makes them once, before any video)."""
    if args.camera_height is not None and not 0.2 <= args.camera_height <= 10.0:
        raise InputError(f"--camera-height must be between 0.2 and 10 m, got {args.camera_height}")
    if args.camera_pitch is not None and not -45.0 <= args.camera_pitch <= 45.0:
        raise InputError(f"--camera-pitch must be between -45 and 45 degrees, got {args.camera_pitch}")
    if args.calibration_frames < 1:
        raise InputError(f"--calibration-frames must be at least 1, got {args.calibration_frames}")
    if args.texture_views < 0:
        raise InputError(f"--texture-views must be 0 (every frame) or more, got {args.texture_views}")
    if args.detector == "gt" and not args.labels:
        raise InputError("--detector gt needs --labels (a KITTI label_2 folder)")


def demo_clip(frames: int = DEMO_FRAMES) -> Path:
    """The demo clip, rendered once into the user cache (a few minutes on 2 cores)."""
    from synth import generator_fingerprint
    from synth.video import make_demo_clip

    cache = Path(os.environ.get("PERMO_CACHE", Path.home() / ".cache" / "permo-capture")) / f"demo_{frames}_{DEMO_SEED}_{generator_fingerprint()}"
    mp4 = cache / "video.mp4"
    if mp4.is_file():
        return mp4
    log.info("rendering the demo clip into %s (once)", cache)
    ensure_dir(cache.parent)
    remove_stale_parts(cache.parent)  # renders of killed runs
    # Each run renders into its own folder and renames it into place: two first runs at once both
    # render, one rename wins and the other run uses the winner's clip.
    tmp = part_path(cache)
    try:
        tmp.mkdir()
        make_demo_clip(tmp, frames=frames, seed=DEMO_SEED)
        try:
            os.replace(tmp, cache)
        except OSError:
            if not mp4.is_file():
                # A cache folder without its video (an old interrupted render): replace it.
                shutil.rmtree(cache, ignore_errors=True)
                os.replace(tmp, cache)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return mp4


def check_outputs(args: argparse.Namespace) -> tuple[list[Path], Path]:
    """Every output path checked before any work: the scenes (``--out``), the capture file beside the
    first, assets, report, preview and rerun file. Returns the scene paths and the capture file's."""
    outs = [Path(o) for o in (args.out if isinstance(args.out, list) else [args.out])]
    for o in outs:
        check_output_file(o, overwrite=args.overwrite)
        if o.suffix.lower() not in SCENE_SUFFIXES:
            raise InputError(f"--out {o}: unknown scene format {o.suffix!r}; use one of {', '.join(SCENE_SUFFIXES)}")
    if len({o.resolve() for o in outs}) < len(outs):
        raise InputError("the same --out is given twice")
    if args.flatten and not any(o.suffix.lower() in SCENE_SUFFIXES[:3] for o in outs):
        raise InputError("--flatten applies to USD scenes only (.usd, .usda, .usdc)")
    out = outs[0]
    from scenes.export import (
        assets_dirs,
        capture_file_path,
        check_assets_dirs,
        default_assets_dir,
        with_roads,
    )

    for road in [p for p in with_roads(outs) if p not in outs]:  # the .xodr an .xosc writes beside it
        check_output_file(road, overwrite=args.overwrite)
    capture_json = check_output_file(capture_file_path(out), overwrite=args.overwrite)
    own_assets = Path(args.assets_dir) if args.assets_dir else default_assets_dir(out)
    if (own_assets not in assets_dirs(outs, args.assets_dir) and not args.overwrite and own_assets.is_dir()
            and any(own_assets.glob("track_*"))):
        # The capture file writes its own assets here (a .txt first --out has none); the track names
        # are known only after the capture, so any earlier vehicle asset counts as one to clobber.
        raise InputError(f"{own_assets} already holds vehicle assets; pass --overwrite to replace them")
    if args.report:
        check_output_file(args.report, overwrite=args.overwrite)
    if getattr(args, "preview", None):
        from scenes.preview import check_preview_path

        check_preview_path(args.preview, overwrite=args.overwrite)
    check_capture_options(args)
    if args.rerun != "off" and args.rerun != "spawn" and not args.rerun.startswith("save:"):
        raise InputError(f"--rerun must be off, spawn or save:PATH, got {args.rerun!r}")
    if args.rerun.startswith("save:"):
        check_output_file(args.rerun[5:], overwrite=args.overwrite)
    rerun_file = args.rerun[5:] if args.rerun.startswith("save:") else None
    # The inputs come first so that an output on one (--report video.mp4) is refused, not written over it.
    check_distinct_outputs({"the input video": None if args.demo else args.video, "--intrinsics": args.intrinsics,
                            **{f"--out {o}": o for o in outs}, "the capture file": capture_json,
                            "--report": args.report, "--preview": getattr(args, "preview", None),
                            "--rerun save:": rerun_file})
    check_assets_dirs(outs, args.assets_dir, args.overwrite)
    return outs, capture_json


def open_input(args: argparse.Namespace):
    """(video path, FrameReader, camera intrinsics) of the input (the demo clip with ``--demo``)."""
    import math

    from core.frames import FrameReader, resolve_intrinsics

    video = args.video
    if args.demo:
        video = demo_clip()
        if args.intrinsics is None and args.fov is None:
            # The demo clip is rendered with the KITTI camera preset.
            from synth.dataset import camera_rig

            rig = camera_rig("kitti")
            args.fov = math.degrees(2 * math.atan(rig.intrinsics.width / (2 * rig.intrinsics.fx)))
    reader = FrameReader(video, args.start, args.stride, args.max_frames)
    cam, assumed = resolve_intrinsics(reader.info.width, reader.info.height, args.intrinsics, args.fov)
    if assumed:
        log.warning("no --intrinsics or --fov given: assuming a %.0f degree horizontal field of view", cam.hfov_deg)
    return video, reader, cam


def with_device(cfg: CaptureConfig) -> CaptureConfig:
    """``cfg`` with its torch device resolved on this machine ('auto': CUDA where torch sees a device), so
    the report holds the device used; InputError for a CUDA device that is not there."""
    from perceive.network.device import resolve_device

    net = cfg.perceive.network
    return dataclasses.replace(cfg, perceive=dataclasses.replace(
        cfg.perceive, network=dataclasses.replace(net, device=resolve_device(net.device))))


def write_outputs(args: argparse.Namespace, result, cfg: CaptureConfig, presets: dict | None, outs: list[Path],
                  capture_json: Path, video, cam) -> list:
    """Scenes, capture file, preview and report of a finished capture, all or nothing: an interrupt
    or error while writing removes what this run wrote, so the same command can be run again as it was."""
    from core.frames import FrameReader
    from scenes.capture import write_report
    from scenes.capture_file import write_capture_file
    from scenes.export import assets_dirs, default_assets_dir, export_scenes

    adir = Path(args.assets_dir) if args.assets_dir else default_assets_dir(outs[0])
    extra = [Path(p) for p in (args.report, getattr(args, "preview", None)) if p]
    with undo_on_failure([*outs, capture_json, *extra], sorted(assets_dirs(outs, args.assets_dir) | {adir})):
        written = export_scenes(result.scene, outs, args.assets_dir, overwrite=args.overwrite,
                                flatten=args.flatten)
        # The capture file points at the first --out's assets; a .txt first writes them itself.
        written += write_capture_file(capture_json, result.scene, adir, overwrite=args.overwrite,
                                      write_assets=adir not in assets_dirs(outs, args.assets_dir))
        if getattr(args, "preview", None):
            from core.frames import iter_frames
            from scenes.preview import write_preview

            # The frames are decoded again rather than kept: a long clip would not fit in memory.
            frames = iter_frames(FrameReader(video, args.start, args.stride, args.max_frames), cam)
            written.append(write_preview(args.preview, result.scene, frames, overwrite=args.overwrite))
        if args.report:
            from perceive.network.infer import DEFAULT_WEIGHTS

            write_report(args.report, result, cfg, {k: v for k, v in vars(args).items() if k != "func"},
                         str(cfg.perceive.network.dense_weights or DEFAULT_WEIGHTS), presets)
    return written


def run(args: argparse.Namespace, cfg: CaptureConfig, presets: dict | None = None, load_perceiver=None) -> int:
    """Capture ``args.video`` (or the demo clip) with ``cfg`` into the outputs of ``args``; ``presets``:
    the preset names ``cfg`` was resolved from, for the report. ``load_perceiver(PerceiveConfig, labels)
    -> Perceiver``, where given, supplies an already loaded model (``permo batch`` workers keep one
    across videos); by default the capture loads its own."""
    if args.demo == bool(args.video):
        raise InputError("give a video (or folder or image) or --demo, not both" if args.demo
                         else "no input given: pass a video file, a folder of frames, an image, or --demo")
    outs, capture_json = check_outputs(args)
    video, reader, cam = open_input(args)
    # Heavy imports only once the inputs are known to be good: bad input fails fast.
    cfg = with_device(cfg)
    from scenes.capture import capture

    rerun_logger = None
    if args.rerun != "off":
        from scenes.viz_rerun import RerunLogger

        rerun_logger = RerunLogger(args.rerun)
    ok = False
    try:
        perceiver = None if load_perceiver is None else load_perceiver(cfg.perceive, args.labels)
        result = capture(reader, cam, cfg, rerun_logger=rerun_logger, labels=args.labels, perceiver=perceiver)
        written = write_outputs(args, result, cfg, presets, outs, capture_json, video, cam)
        ok = True
    finally:
        if rerun_logger is not None:
            rerun_logger.close(keep=ok)
    log.info("%d frames, %d tracks -> %s (%d files); %.0f ms per frame", result.frames, len(result.scene.tracks),
             ", ".join(map(str, [*outs, capture_json])), len(written), result.timings_ms.get("frame", float("nan")))
    if result.quality:
        from scenes.quality import format_quality

        log.info("quality (label-free): %s", format_quality(result.quality))
    return 0
