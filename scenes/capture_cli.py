"""``permo-capture VIDEO --out scene.usd``: the main job's command line."""

from __future__ import annotations

import argparse

from perceive.cli_common import add_camera_args, add_selection_args, add_verbosity_args
from perceive.errors import InputError
from perceive.frames import FrameReader, resolve_intrinsics
from perceive.fsio import check_output_file
from perceive.log import get_logger

log = get_logger(__name__)

SCENE_SUFFIXES = (".usd", ".usda", ".usdc", ".glb")

EXIT_NOT_BUILT = 3


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="permo-capture",
        description="Turn a driving video (or one image) into a 3D traffic scene: every vehicle as a "
                    "textured, part-labelled model with its 6-DoF trajectory, as USD/glTF.")
    p.add_argument("video", nargs="?", help="video file (mp4/avi/mkv), folder of frames, or one image")
    p.add_argument("--out", required=True, metavar="SCENE", help="output scene: .usd, .usda, .usdc or .glb")
    p.add_argument("--demo", action="store_true", help="run on the project's own rendered demo clip")
    add_camera_args(p)
    p.add_argument("--camera-height", type=float, metavar="M", help="camera height over the ground, metres")
    add_selection_args(p)
    p.add_argument("--detector", default="ssd-mobilenet", choices=("ssd-mobilenet", "permo", "gt"),
                   help="2D detection backend (default ssd-mobilenet)")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"), help="torch device")
    p.add_argument("--assets-dir", metavar="DIR", help="where per-vehicle assets go (default: next to --out)")
    p.add_argument("--rerun", default="off", metavar="off|spawn|save:PATH", help="rerun recording")
    p.add_argument("--report", metavar="JSON", help="write a run report (timings, versions, configuration)")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    add_verbosity_args(p)
    return p


def run(args: argparse.Namespace) -> int:
    if args.demo == bool(args.video):
        raise InputError("give a video (or folder or image) or --demo, not both" if args.demo
                         else "no input given: pass a video file, a folder of frames, an image, or --demo")
    if args.demo:
        raise InputError("--demo needs the synthetic clip generator, which is not built yet (see README 'Status')")
    out = check_output_file(args.out, overwrite=args.overwrite)
    if out.suffix.lower() not in SCENE_SUFFIXES:
        raise InputError(f"--out {out}: unknown scene format {out.suffix!r}; use one of {', '.join(SCENE_SUFFIXES)}")
    if args.report:
        check_output_file(args.report, overwrite=args.overwrite)
    if args.camera_height is not None and not 0.2 <= args.camera_height <= 10.0:
        raise InputError(f"--camera-height must be between 0.2 and 10 m, got {args.camera_height}")
    reader = FrameReader(args.video, args.start, args.stride, args.max_frames)
    cam, assumed = resolve_intrinsics(reader.info.width, reader.info.height, args.intrinsics, args.fov)
    if assumed:
        log.warning("no --intrinsics or --fov given: assuming a %.0f degree horizontal field of view",
                    cam.hfov_deg)
    log.error("input OK (%s, %d selected frames, %dx%d at %.1f fps), but the reconstruction pipeline is not "
              "built yet; nothing was written (see README 'Status')", reader.info.kind, len(reader),
              reader.info.width, reader.info.height, reader.info.fps)
    return EXIT_NOT_BUILT
