"""``permo probe``: open an input the way every command does and report what was found."""

from __future__ import annotations

import argparse

from core.frames import FrameReader, resolve_intrinsics
from core.log import get_logger, progress
from permo_cli.common import add_camera_args, add_selection_args, add_verbosity_args
from permo_cli.report import emit

log = get_logger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("probe", help="check an input (video, folder, image) and the camera it will use",
                       description="Decode an input with the frame selection and camera options of "
                                   "permo-capture and report frames, size, fps and intrinsics.")
    p.add_argument("input", help="video file, folder of images, or one image")
    add_selection_args(p)
    add_camera_args(p)
    p.add_argument("--decode", action="store_true", help="decode every selected frame (finds corrupt frames)")
    p.add_argument("--json", action="store_true", help="print JSON on stdout")
    add_verbosity_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    reader = FrameReader(args.input, args.start, args.stride, args.max_frames)
    cam, assumed = resolve_intrinsics(reader.info.width, reader.info.height, args.intrinsics, args.fov)
    decoded = None
    if args.decode:
        decoded = sum(1 for _ in progress(reader, total=len(reader), desc="decoding", unit="frame"))
    out = {
        "input": reader.info.path, "kind": reader.info.kind, "fps": reader.info.fps,
        "width": reader.info.width, "height": reader.info.height, "frame_count": reader.info.frame_count,
        "selected": len(reader), "decoded": decoded,
        "intrinsics": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "dist": cam.dist,
                       "hfov_deg": cam.hfov_deg, "assumed": assumed},
    }
    def text(_report, _args) -> None:
        for k, v in out.items():
            print(f"{k}: {v}")

    emit(out, args, text)
    if assumed:
        log.warning("no --intrinsics or --fov given: assumed a %.0f degree horizontal field of view", cam.hfov_deg)
    return 0
