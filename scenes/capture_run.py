"""The ``permo-capture VIDEO --out scene.usd`` job (its parser is :mod:`permo_cli.capture`): checks every
input and output first, then captures and writes the scenes, the assets and the report."""

from __future__ import annotations

import dataclasses
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from core.errors import InputError
from core.fsio import (
    check_inputs_outputs,
    check_output_file,
    ensure_dir,
    part_path,
    remove_stale_parts,
    undo_on_failure,
    user_cache_root,
)
from core.log import get_logger
from scenes.config import CaptureConfig

if TYPE_CHECKING:
    from scenes.capture_stages import RefineFn

log = get_logger(__name__)

SCENE_SUFFIXES = (".usd", ".usda", ".usdc", ".glb", ".xosc", ".txt", ".xodr")
DEMO_FRAMES = 40
DEMO_SEED = 0


@dataclass(frozen=True)
class CaptureJob:
    """One ``permo-capture`` run, typed: the input, every output path and the configuration
    (:func:`permo_cli.capture.capture_job_from_args` makes it from the command line)."""

    outs: tuple[str, ...]
    """Scene files (.usd/.usda/.usdc/.glb/.xosc/.txt), in order; the capture file goes beside the first."""
    config: CaptureConfig = field(default_factory=CaptureConfig)
    video: str | None = None
    """A video file, a folder of frames or one image; None with ``demo``."""
    demo: bool = False
    """Capture the project's own rendered demo clip instead of ``video``."""
    intrinsics: str | None = None
    """Camera intrinsics file; None: ``fov`` (or an assumed field of view)."""
    fov: float | None = None
    """Horizontal field of view, degrees, where no intrinsics file is given."""
    start: int = 0
    """First frame index used."""
    stride: int = 1
    """Every ``stride``-th frame is used."""
    max_frames: int | None = None
    fps: float | None = None
    """The video's true frame rate, overriding the container's (None: the container's)."""
    labels: str | None = None
    """KITTI label_2 folder of the ground-truth detector."""
    assets_dir: str | None = None
    """Where the vehicle assets go; None: beside the first scene."""
    report: str | None = None
    """Run report (JSON) path."""
    preview: str | None = None
    """Preview video (MP4) path."""
    rerun: str = "off"
    """'off', 'spawn' or 'save:PATH'."""
    overwrite: bool = False
    flatten: bool = False
    """USD: one flattened layer."""
    presets: dict | None = None
    """The preset names ``config`` was resolved from (report.json's ``presets``)."""
    arguments: dict = field(default_factory=dict)
    """The command line's values, as report.json records them (``arguments``): provenance only."""


def demo_clip(frames: int = DEMO_FRAMES) -> Path:
    """The demo clip, rendered once into the user cache (a few minutes on 2 cores)."""
    from synth import generator_fingerprint
    from synth.video import make_demo_clip

    cache = user_cache_root() / f"demo_{frames}_{DEMO_SEED}_{generator_fingerprint()}"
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


def check_outputs(job: CaptureJob) -> tuple[list[Path], Path]:
    """Every output path checked before any work: the scenes (``--out``), the capture file beside the
    first, assets, report, preview and rerun file. Returns the scene paths and the capture file's."""
    outs = [Path(o) for o in job.outs]
    for o in outs:
        check_output_file(o, overwrite=job.overwrite)
        if o.suffix.lower() not in SCENE_SUFFIXES:
            raise InputError(f"--out {o}: unknown scene format {o.suffix!r}; use one of {', '.join(SCENE_SUFFIXES)}")
    if len({o.resolve() for o in outs}) < len(outs):
        raise InputError("the same --out is given twice")
    if job.flatten and not any(o.suffix.lower() in SCENE_SUFFIXES[:3] for o in outs):
        raise InputError("--flatten applies to USD scenes only (.usd, .usda, .usdc)")
    out = outs[0]
    from scenes.export import (
        assets_dirs,
        capture_file_path,
        check_assets_dirs,
        default_assets_dir,
        implied_roads,
    )

    for road in implied_roads(outs):  # the .xodr an .xosc writes beside it
        check_output_file(road, overwrite=job.overwrite)
    capture_json = check_output_file(capture_file_path(out), overwrite=job.overwrite)
    own_assets = Path(job.assets_dir) if job.assets_dir else default_assets_dir(out)
    if (own_assets not in assets_dirs(outs, job.assets_dir) and not job.overwrite and own_assets.is_dir()
            and any(own_assets.glob("track_*"))):
        # The capture file writes its own assets here (a .txt first --out has none); the track names
        # are known only after the capture, so any earlier vehicle asset counts as one to clobber.
        raise InputError(f"{own_assets} already holds vehicle assets; pass --overwrite to replace them")
    if job.report:
        check_output_file(job.report, overwrite=job.overwrite)
    if job.preview:
        from scenes.preview import check_preview_path

        check_preview_path(job.preview, overwrite=job.overwrite)
    if job.rerun != "off" and job.rerun != "spawn" and not job.rerun.startswith("save:"):
        raise InputError(f"--rerun must be off, spawn or save:PATH, got {job.rerun!r}")
    if job.rerun.startswith("save:"):
        check_output_file(job.rerun[5:], overwrite=job.overwrite)
    rerun_file = job.rerun[5:] if job.rerun.startswith("save:") else None
    # The inputs come first so that an output on one (--report video.mp4) is refused, not written over it.
    check_inputs_outputs(*capture_paths(job, outs, capture_json, rerun_file))
    check_assets_dirs(outs, job.assets_dir, job.overwrite)
    return outs, capture_json


def capture_paths(job: CaptureJob, outs: list[Path], capture_json: Path, rerun_file: str | None):
    """(inputs, outputs) of a capture, option name -> path, for :func:`core.fsio.check_inputs_outputs`."""
    from scenes.export import implied_roads

    net = job.config.perceive.network
    inputs = {"the input video": None if job.demo else job.video, "--intrinsics": job.intrinsics,
              "--weights": net.dense_weights, "--position-weights": net.position_weights, "--labels": job.labels}
    outputs = [*(("--out", o) for o in outs), *(("the road of the .xosc", r) for r in implied_roads(outs)),
               ("the capture file", capture_json), ("--report", job.report),
               ("--preview", job.preview), ("--rerun save:", rerun_file)]
    return inputs, outputs


def claimed_outputs(job: CaptureJob) -> list[Path]:
    """Every file and folder a capture of ``job`` writes (for :func:`core.fsio.claim_outputs`), derived
    from the job alone so it can be taken before the outputs are checked."""
    from scenes.export import assets_dirs, capture_file_path, default_assets_dir, implied_roads

    outs = [Path(o) for o in job.outs]
    rerun = job.rerun[5:] if job.rerun.startswith("save:") else None
    own = Path(job.assets_dir) if job.assets_dir else default_assets_dir(outs[0])
    extra = [job.report, job.preview, rerun]
    return [*outs, *implied_roads(outs), capture_file_path(outs[0]), *sorted(assets_dirs(outs, job.assets_dir) | {own}),
            *(Path(p) for p in extra if p)]


def open_input(job: CaptureJob):
    """(video path, FrameReader, camera intrinsics) of the input (the demo clip with ``demo``)."""
    from core.frames import FrameReader, intrinsics_for_frames, resolve_intrinsics

    video = demo_clip() if job.demo else job.video
    reader = FrameReader(video, job.start, job.stride, job.max_frames, fps=job.fps)
    if reader.info.source_fps is not None:
        log.info("timing the frames at %g frames/s (--fps), not the source's %g", reader.info.fps,
                 reader.info.source_fps)
    if job.demo and job.intrinsics is None and job.fov is None:
        # The demo clip is rendered with the KITTI camera preset: its own intrinsics, principal point
        # included (a field of view would put it at the image centre, 15 rows off).
        from synth.dataset import camera_rig

        cam = intrinsics_for_frames(camera_rig("kitti").intrinsics, reader.info.width, reader.info.height,
                                    "the demo camera's intrinsics")
        return video, reader, cam
    cam, assumed = resolve_intrinsics(reader.info.width, reader.info.height, job.intrinsics, job.fov)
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


def write_outputs(job: CaptureJob, result, cfg: CaptureConfig, outs: list[Path], capture_json: Path, video, cam,
                  arguments: dict) -> list:
    """The export stage: scenes, capture file, preview and report of a finished capture, all or
    nothing: an interrupt or error while writing removes what this run wrote, so the same command can
    be run again as it was. ``cfg``: the configuration as run (device resolved); ``arguments``: the
    report's record of the command line."""
    from core.frames import FrameReader
    from scenes.capture import write_report
    from scenes.capture_file import write_capture_file
    from scenes.export import assets_dirs, default_assets_dir, export_scenes

    adir = Path(job.assets_dir) if job.assets_dir else default_assets_dir(outs[0])
    extra = [Path(p) for p in (job.report, job.preview) if p]
    with undo_on_failure([*outs, capture_json, *extra], sorted(assets_dirs(outs, job.assets_dir) | {adir})):
        written = export_scenes(result.scene, outs, job.assets_dir, overwrite=job.overwrite,
                                flatten=job.flatten)
        # The capture file points at the first --out's assets; a .txt first writes them itself.
        from core.frames import source_signature

        written += write_capture_file(capture_json, result.scene, adir, overwrite=job.overwrite,
                                      write_assets=adir not in assets_dirs(outs, job.assets_dir),
                                      source_check=source_signature(video, int(result.scene.frame_indices[0])))
        if job.preview:
            from core.frames import iter_frames
            from scenes.preview import write_preview

            # The frames are decoded again rather than kept: a long clip would not fit in memory.
            frames = iter_frames(FrameReader(video, job.start, job.stride, job.max_frames, fps=job.fps), cam)
            written.append(write_preview(job.preview, result.scene, frames, overwrite=job.overwrite))
        if job.report:
            from perceive.network.infer import DEFAULT_WEIGHTS

            write_report(job.report, result, cfg, arguments, str(cfg.perceive.network.dense_weights or DEFAULT_WEIGHTS),
                         job.presets)
    return written


def run(job: CaptureJob, load_perceiver=None, refine: RefineFn | None = None) -> int:
    """Capture ``job.video`` (or the demo clip) with ``job.config`` into the job's outputs.
    ``load_perceiver(PerceiveConfig, labels) -> Perceiver``, where given, supplies an already loaded
    model (``permo batch`` workers keep one across videos); by default the capture loads its own.
    ``refine``: the capture's refine stage (default: the tracks as tracked)."""
    if job.demo == bool(job.video):
        raise InputError("give a video (or folder or image) or --demo, not both" if job.demo
                         else "no input given: pass a video file, a folder of frames, an image, or --demo")
    outs, capture_json = check_outputs(job)
    video, reader, cam = open_input(job)
    arguments = job.arguments
    # Heavy imports only once the inputs are known to be good: bad input fails fast.
    cfg = with_device(job.config)
    from scenes.capture import capture
    from scenes.capture_stages import identity_refine

    rerun_logger = None
    if job.rerun != "off":
        from scenes.viz_rerun import RerunLogger

        rerun_logger = RerunLogger(job.rerun)
    ok = False
    try:
        perceiver = None if load_perceiver is None else load_perceiver(cfg.perceive, job.labels)
        result = capture(reader, cam, cfg, rerun_logger=rerun_logger, labels=job.labels, perceiver=perceiver,
                         refine=refine or identity_refine)
        written = write_outputs(job, result, cfg, outs, capture_json, video, cam, arguments)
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
