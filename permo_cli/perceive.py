"""``permo perceive IMAGE... | DIR``: the parser and the arguments' configuration
(:func:`perceive_config_from_args`, :func:`camera_config_from_args`); the job is :mod:`perceive.folder`."""

from __future__ import annotations

import argparse

from core.errors import InputError
from perceive import folder
from perceive.config import INITIAL_POSITIONS, REAL_SIZE_PRIOR, CameraConfig, NetworkConfig, PerceiveConfig
from perceive.detect import DETECTOR_NAMES, detect_settings
from perceive.fitting.config import PRESETS as FIT_PRESETS
from perceive.fitting.config import fit_config
from permo_cli.common import add_camera_args, add_verbosity_args


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("perceive", help="reconstruct the vehicles of images (boxes, masks, parts, pose, shape)",
                       description="Detect vehicles, predict dense part/UV correspondences, fit 6-DoF pose and "
                                   "shape, and write the result as JSON (and KITTI lines, an overlay, textures). "
                                   "Several images or folders are done in one process (models loaded once) "
                                   "with --out-dir.")
    p.add_argument("inputs", nargs="+", metavar="IMAGE",
                   help="image files (png, jpg, ...) or folders of images")
    add_camera_args(p, intrinsics_help="KITTI calib (P2) or JSON/YAML with K (or fx, fy, cx, cy) for every "
                                       "image, or a folder with one such file per image stem "
                                       "(calib/000008.txt for image_2/000008.png)")
    o = p.add_mutually_exclusive_group(required=True)
    o.add_argument("--out", metavar="JSON", help="result file (one image)")
    o.add_argument("--out-dir", metavar="DIR", help="one STEM.json per image (any number of images)")
    p.add_argument("--kitti", metavar="PATH", help="also write KITTI label lines (3D box, ry, alpha, score); "
                                                   "with --out-dir a folder of STEM.txt")
    p.add_argument("--viz", metavar="PATH", help="overlay with boxes, masks, part colours and a legend; "
                                                 "with --out-dir a folder of STEM.png")
    p.add_argument("--assets-dir", metavar="DIR", help="write per-vehicle texture atlas and confidence PNGs "
                                                      "(with --out-dir: in DIR/STEM/)")
    p.add_argument("--debug-texture", action="store_true", help="with --assets-dir: the four-stage texture figure")
    p.add_argument("--detector", default="ssd-mobilenet", choices=DETECTOR_NAMES,
                   help="2D detector: ssd-mobilenet (COCO, default) or gt (boxes from the KITTI label_2 "
                        "files of --labels, for evaluation)")
    p.add_argument("--labels", metavar="DIR", help="label_2 folder or file for --detector gt")
    p.add_argument("--weights", metavar="PT", help="dense-network weights (default: shipped)")
    p.add_argument("--fit", default="lm", choices=tuple(FIT_PRESETS),
                   help="fitting preset (default lm)")
    p.add_argument("--camera-height", type=float, default=None, metavar="M",
                   help="camera height over the ground for the ground prior; 0 = no ground prior. Default: "
                        f"{folder.KITTI_CAMERA_HEIGHT_M} m with a KITTI calib (.txt), otherwise estimated from the "
                        f"image's vehicles ({folder.KITTI_CAMERA_HEIGHT_M} m, with a warning, when that fails)")
    p.add_argument("--initial-position", default="learned", choices=INITIAL_POSITIONS,
                   help="initial 3D position for the fit: the learned regressor (default) or the mask-based estimate")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    add_verbosity_args(p)
    p.set_defaults(func=command)


def perceive_config_from_args(args: argparse.Namespace) -> PerceiveConfig:
    """Perception of ``permo perceive``: detector, weights, fitting preset (KITTI size prior), initial
    position; textures only where they are written (``--assets-dir``)."""
    return PerceiveConfig(detect=detect_settings(args.detector), network=NetworkConfig(dense_weights=args.weights),
                          fit=fit_config(args.fit, REAL_SIZE_PRIOR), texture=bool(args.assets_dir),
                          initial_position=args.initial_position)


def camera_config_from_args(args: argparse.Namespace) -> CameraConfig | None:
    """The camera over the road of ``--camera-height``: None for 0 (no ground prior), a level camera at
    that height, or, not given, everything estimated per image (KITTI's rig with a KITTI calib)."""
    h = args.camera_height
    if h is not None and h != 0 and not 0.2 <= h <= 10.0:  # the range permo-capture enforces; NaN fails too
        raise InputError(f"--camera-height must be between 0.2 and 10 m (or 0 for no ground prior), got {h}")
    if h == 0:
        return None
    return CameraConfig(height_m=None, pitch_rad=None) if h is None else CameraConfig(height_m=h, pitch_rad=0.0)


def perceive_job_from_args(args: argparse.Namespace) -> folder.PerceiveJob:
    """The typed job of ``permo perceive``'s arguments (the camera checked first: InputError)."""
    camera = camera_config_from_args(args)
    return folder.PerceiveJob(inputs=tuple(args.inputs), config=perceive_config_from_args(args), camera=camera,
                              out=args.out, out_dir=args.out_dir, kitti=args.kitti, viz=args.viz,
                              assets_dir=args.assets_dir, debug_texture=args.debug_texture,
                              intrinsics=args.intrinsics, fov=args.fov, labels=args.labels,
                              overwrite=args.overwrite)


def command(args: argparse.Namespace) -> int:
    """``permo perceive``: the arguments' typed job, then the job (:func:`perceive.folder.run`)."""
    return folder.run(perceive_job_from_args(args))
