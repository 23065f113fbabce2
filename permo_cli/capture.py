"""``permo-capture VIDEO --out scene.usd``: the main job's command line (the job is :mod:`scenes.capture_run`)."""

from __future__ import annotations

import argparse

from perceive.detect import DETECTOR_NAMES
from perceive.fitting.config import PRESETS as FIT_PRESETS
from permo_cli.common import ArgumentParser, add_camera_args, add_selection_args, add_verbosity_args
from scenes.capture_run import DEMO_FRAMES


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog="permo-capture",
        description="Turn a driving video (or one image) into a 3D traffic scene: every vehicle as a "
                    "textured, part-labelled model with its 6-DoF trajectory, as USD/glTF.")
    p.add_argument("video", nargs="?", help="video file (mp4/avi/mkv), folder of frames, or one image")
    p.add_argument("--out", required=True, action="append", metavar="SCENE",
                   help="output scene: .usd/.usda/.usdc (USD), .glb (glTF), .xosc (OpenSCENARIO), .txt (KITTI "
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
    p.add_argument("--camera-motion", default="estimate", choices=("estimate", "static"),
                   help="estimate the camera's motion from the background (default) or assume it stands still")
    add_selection_args(p)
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
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"), help="torch device")
    p.add_argument("--flatten", action="store_true", help="USD: write one flattened layer (best for Blender)")
