"""``permo-capture VIDEO --out scene.usd``: the main job's command line (the job is :mod:`scenes.capture_run`).

The arguments become the typed configuration in one place, :func:`capture_config_from_args` (preset
names resolved into their values once, here); the job takes that configuration.
"""

from __future__ import annotations

import argparse
import math

from core.errors import InputError
from perceive.config import DEVICES, REAL_SIZE_PRIOR, CameraConfig, NetworkConfig, PerceiveConfig
from perceive.detect import DETECTOR_NAMES, detect_settings
from perceive.fitting.config import PRESETS as FIT_PRESETS
from perceive.fitting.config import fit_config
from permo_cli.common import ArgumentParser, add_camera_args, add_selection_args, add_verbosity_args
from scenes.capture_run import DEMO_FRAMES, CaptureJob
from scenes.config import CAMERA_MOTIONS, TRACKER_DEFAULT, CaptureConfig
from tracking.config import PlausibilityConfig


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog="permo-capture",
        description="Turn a driving video (or one image) into a 3D traffic scene: every vehicle as a "
                    "textured, part-labelled model with its 6-DoF trajectory, as USD/glTF.")
    p.add_argument("video", nargs="?", help="video file (mp4/avi/mkv), folder of frames, or one image")
    p.add_argument("--out", required=True, action="append", metavar="SCENE",
                   help="output scene: .usd/.usda/.usdc (USD), .glb (glTF), .xosc (OpenSCENARIO, with its OpenDRIVE "
                        "road beside it), .xodr (the road alone), .txt (KITTI "
                        "tracking); may be given several times. The capture is also saved as SCENE.permo.json "
                        "beside the first (for `permo scene convert`)")
    p.add_argument("--demo", action="store_true",
                   help=f"run on the project's own rendered demo clip ({DEMO_FRAMES} frames, made on first use)")
    add_capture_options(p)
    p.add_argument("--assets-dir", metavar="DIR", help="where per-vehicle assets go (default: SCENE_assets/)")
    p.add_argument("--rerun", default="off", metavar="off|spawn|save:PATH", help="rerun recording of the timeline")
    p.add_argument("--report", metavar="JSON", help="write a run report (timings, versions, configuration)")
    p.add_argument("--preview", metavar="MP4",
                   help="write an H.264 video: each source frame beside the scene rendered from the captured "
                        "camera (textured vehicles, 3D boxes, track ids)")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    add_verbosity_args(p)
    return p


def add_capture_options(p: argparse.ArgumentParser) -> None:
    """How to capture (camera, frames, detector, fitting, texture, device, scene layout): every option
    but the input and the output paths, shared with ``permo batch``."""
    add_camera_args(p)
    p.add_argument("--camera-height", type=float, default=None, metavar="M",
                   help="camera height over the ground, metres (default: estimated from the vehicles in the "
                        "first --calibration-frames frames; 1.65 where too few are seen)")
    p.add_argument("--camera-pitch", type=float, default=None, metavar="DEG",
                   help="camera pitch down, degrees (default: estimated with the roll, like the height)")
    p.add_argument("--calibration-frames", type=int, default=10, metavar="N",
                   help="frames used to estimate the camera height/pitch (default 10; up to 3N while the "
                        "estimate is uncertain)")
    p.add_argument("--camera-motion", default="estimate", choices=CAMERA_MOTIONS,
                   help="estimate the camera's motion from the background (default) or assume it stands still")
    add_selection_args(p)
    p.add_argument("--fps", type=float, default=None, metavar="RATE",
                   help="frames per second of the input, overriding the video container's (for clips whose "
                        "metadata is wrong; a folder of images defaults to 10); the times written follow it")
    p.add_argument("--detector", default="ssd-mobilenet", choices=DETECTOR_NAMES,
                   help="2D detection backend (default ssd-mobilenet; gt needs --labels)")
    p.add_argument("--labels", metavar="DIR", help="KITTI label_2 folder for --detector gt")
    p.add_argument("--weights", metavar="PT", help="dense-network weights (default: the shipped ones)")
    p.add_argument("--fit", default="lm", choices=tuple(FIT_PRESETS),
                   help="pose/shape fitting preset (default lm)")
    p.add_argument("--no-texture", action="store_true", help="skip texture extraction (faster)")
    p.add_argument("--texture-views", type=int, default=3, metavar="N",
                   help="texture each track from its N best views (largest unoccluded area); 0: from every "
                        "frame (slower; default 3)")
    p.add_argument("--track-priors", action="store_true",
                   help="fit detections that match a track from the track's predicted pose (experimental: "
                        "not better on the demo clip, see the README)")
    p.add_argument("--track-search", action="store_true",
                   help="where a track predicts a vehicle and no detection comes, look again there at twice "
                        "the scale and with the dense mask (not with --detector gt)")
    p.add_argument("--online", action="store_true",
                   help="causal tracking: each frame's poses use only that frame and earlier ones (no smoothing "
                        "over later frames, no back-fill of a track's first frames or gaps, no re-identification "
                        "after the fact), as a live system would see them; so also no track-level refit and no "
                        "plausibility repair at export (both use whole tracks; the plausibility figures are "
                        "still reported)")
    p.add_argument("--no-refit", action="store_true",
                   help="leave the tracks as the tracker smoothed them (no track-level refit over all frames)")
    p.add_argument("--no-plausibility", action="store_true",
                   help="export the tracks without the plausibility repair (motion bounds, headings, overlaps); "
                        "the plausibility figures are still reported")
    p.add_argument("--device", default="auto", choices=DEVICES, help="torch device")
    p.add_argument("--flatten", action="store_true", help="USD: write one flattened layer (best for Blender)")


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
    from core.frames import check_fps

    check_fps(getattr(args, "fps", None))
    if args.detector == "gt" and not args.labels:
        raise InputError("--detector gt needs --labels (a KITTI label_2 folder)")


def camera_config_from_args(args: argparse.Namespace) -> CameraConfig:
    """The camera over the road: ``--camera-height`` / ``--camera-pitch`` where given, the rest estimated
    (the roll with the pitch)."""
    pitch = None if args.camera_pitch is None else math.radians(args.camera_pitch)
    return CameraConfig(height_m=args.camera_height, pitch_rad=pitch, roll_rad=None)


def perceive_config_from_args(args: argparse.Namespace) -> PerceiveConfig:
    """Single-frame perception of a capture: the detector, weights, fitting preset (with the KITTI size
    prior), texture and device of the arguments ('auto' device resolved by the job)."""
    return PerceiveConfig(detect=detect_settings(args.detector), fit=fit_config(args.fit, REAL_SIZE_PRIOR),
                          network=NetworkConfig(dense_weights=args.weights, device=args.device),
                          texture=not args.no_texture)


def capture_config_from_args(args: argparse.Namespace) -> CaptureConfig:
    """The configuration tree of :func:`add_capture_options`' values, checked (InputError)."""
    check_capture_options(args)
    try:
        return CaptureConfig(perceive=perceive_config_from_args(args), camera=camera_config_from_args(args),
                             camera_motion=args.camera_motion, calibration_frames=args.calibration_frames,
                             calibration_max_frames=3 * args.calibration_frames,
                             track_priors=args.track_priors, track_search=args.track_search,
                             texture_views=args.texture_views or None,
                             tracker=TRACKER_DEFAULT.with_(online=args.online),
                             refit=not (args.no_refit or args.online),
                             plausibility=PlausibilityConfig(enabled=not (args.online or args.no_plausibility)))
    except ValueError as e:
        raise InputError(str(e)) from None


def capture_presets_from_args(args: argparse.Namespace) -> dict[str, str | None]:
    """The preset names the configuration's values came from (report.json's ``presets``: provenance)."""
    return {"detector": args.detector, "detector_preset": "default" if args.detector == "ssd-mobilenet" else None,
            "fit": args.fit, "size_prior": REAL_SIZE_PRIOR, "tracker": "default"}


def capture_job_from_args(args: argparse.Namespace) -> CaptureJob:
    """The typed job of permo-capture's (or a batch video's) arguments: inputs, outputs, the checked
    configuration and its preset names; the arguments themselves as the report's record."""
    return CaptureJob(outs=tuple(args.out if isinstance(args.out, list) else [args.out]),
                      config=capture_config_from_args(args), video=args.video, demo=args.demo,
                      intrinsics=args.intrinsics, fov=args.fov, start=args.start, stride=args.stride,
                      max_frames=args.max_frames, fps=args.fps, labels=args.labels, assets_dir=args.assets_dir,
                      report=args.report, preview=args.preview, rerun=args.rerun, overwrite=args.overwrite,
                      flatten=args.flatten, presets=capture_presets_from_args(args),
                      arguments={k: v for k, v in vars(args).items() if k != "func"})


def command(args: argparse.Namespace) -> int:
    """``permo-capture``: the arguments' typed job, then the job (:func:`scenes.capture_run.run`) with its
    outputs claimed (a second run on one of them is refused; a killed run's leftovers are removed)."""
    from core.fsio import claim_outputs
    from scenes.capture_run import claimed_outputs, run

    job = capture_job_from_args(args)
    with claim_outputs(claimed_outputs(job)):
        return run(job)
