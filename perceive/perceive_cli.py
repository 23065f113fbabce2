"""``permo perceive IMAGE``: every vehicle of one image with its mask, parts, type, 6-DoF pose and shape."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from perceive.cli_common import add_camera_args, add_verbosity_args
from perceive.errors import InputError
from perceive.fsio import check_output_file, ensure_dir, write_text_atomic
from perceive.log import get_logger

log = get_logger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("perceive", help="reconstruct the vehicles of one image (boxes, masks, parts, pose, shape)",
                       description="Detect vehicles, predict dense part/UV correspondences, fit 6-DoF pose and "
                                   "shape, and write the result as JSON (and KITTI lines, an overlay, textures).")
    p.add_argument("image", help="an image file")
    add_camera_args(p)
    p.add_argument("--out", required=True, metavar="JSON", help="result file")
    p.add_argument("--kitti", metavar="TXT", help="also write KITTI label lines (3D box, ry, alpha, score)")
    p.add_argument("--viz", metavar="PNG", help="overlay with boxes, masks and part colours")
    p.add_argument("--assets-dir", metavar="DIR", help="write per-vehicle texture atlas and confidence PNGs")
    p.add_argument("--debug-texture", action="store_true", help="with --assets-dir: the four-stage texture figure")
    p.add_argument("--detector", default="ssd-mobilenet", choices=("ssd-mobilenet", "gt"))
    p.add_argument("--labels", metavar="DIR", help="label_2 folder or file for --detector gt")
    p.add_argument("--weights", metavar="PT", help="dense-network weights (default: shipped)")
    p.add_argument("--fit", default="lm", choices=("A", "A+B", "A+B+C", "lm", "joint", "fast"),
                   help="fitting preset (default lm)")
    p.add_argument("--camera-height", type=float, default=1.65, metavar="M",
                   help="camera height over the ground for the ground prior (default 1.65, KITTI); 0 = none")
    p.add_argument("--initial-position", default="learned", choices=("learned", "geometric"),
                   help="initial 3D position for the fit: the learned regressor (default) or the mask-based estimate")
    p.add_argument("--overwrite", action="store_true")
    add_verbosity_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from perceive.camera import load_kitti_calib
    from perceive.frames import FrameReader, iter_frames, resolve_intrinsics
    from perceive.pipeline import PerceiveConfig, Perceiver

    for path in (args.out, args.kitti, args.viz):
        if path:
            check_output_file(path, overwrite=args.overwrite)
    if args.assets_dir:
        ensure_dir(args.assets_dir)
    reader = FrameReader(args.image, max_frames=1)
    cam, assumed = resolve_intrinsics(reader.info.width, reader.info.height, args.intrinsics, args.fov)
    if assumed:
        log.warning("no --intrinsics or --fov given: assumed a %.0f degree horizontal field of view", cam.hfov_deg)
    frame = next(iter(iter_frames(reader, cam)), None)
    if frame is None:
        raise InputError(f"{args.image}: no usable frame")
    cfg = PerceiveConfig(detector=args.detector, weights=args.weights, fit_preset=args.fit,
                         camera_height_m=args.camera_height or None, texture=bool(args.assets_dir),
                         initial_position=args.initial_position)
    perceiver = Perceiver(cfg, labels=args.labels)
    res = perceiver.perceive(frame, frame_id=Path(args.image).stem)
    offset = np.zeros(3)
    if args.intrinsics and Path(args.intrinsics).suffix.lower() == ".txt":
        # KITTI labels live in the rectified camera-0 frame; our camera frame is camera 2's.
        offset = load_kitti_calib(args.intrinsics).t_cam2_from_rect
    vehicles = []
    lines = []
    for i, (tv, d) in enumerate(zip(res.perception.vehicles, res.dense)):
        f = tv.fit
        vehicles.append(vehicle_json(f, d, offset))
        lines.append(kitti_line(f, offset))
    out = {"image": str(args.image), "camera": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
                                                 "width": cam.width, "height": cam.height, "assumed": assumed},
           "timings_ms": res.timings_ms, "vehicles": vehicles}
    write_text_atomic(args.out, json.dumps(out, indent=2) + "\n")
    if args.kitti:
        write_text_atomic(args.kitti, "".join(line + "\n" for line in lines))
    if args.viz:
        from perceive.viz import overlay, write_png

        write_png(args.viz, overlay(np.asarray(frame.image), res.dense, res.perception.vehicles, cam))
    if args.assets_dir and perceiver.texturer is not None:
        from perceive.dense_maps import instance_map_from_dense
        from perceive.texture import TextureConfig, texture_vehicles, write_texture_outputs

        fits = [tv.fit for tv in res.perception.vehicles]
        stages: list = []
        if args.debug_texture and fits:
            # Recomputed with the intermediate stages kept (debug only: the pipeline keeps just the result).
            texture_vehicles(np.asarray(frame.image), cam, fits, instance_map=instance_map_from_dense(list(res.dense), cam),
                             config=TextureConfig(keep_stages=True), stages_out=stages)
        for i, tv in enumerate(res.perception.vehicles):
            if tv.texture is not None:
                write_texture_outputs(args.assets_dir, i, tv.texture, debug_stages=stages[i] if stages else None,
                                      fit=tv.fit)
    log.info("%d vehicles reconstructed (%s)", len(vehicles),
             ", ".join(f"{k} {v:.0f} ms" for k, v in res.timings_ms.items()))
    return 0


def vehicle_json(fit, dense, offset: np.ndarray) -> dict:
    from perceive.geometry import quat_from_matrix

    T = fit.T_cam_from_vehicle
    return {"box_xyxy": [float(v) for v in fit.detection.box_xyxy], "score": float(fit.detection.score),
            "detector_label": fit.detection.label, "type": fit.vehicle_type,
            "type_probs": [float(p) for p in dense.type_probs],
            "translation_cam": [float(v) for v in T[:3, 3]],
            "quaternion_xyzw_cam": [float(v) for v in quat_from_matrix(T[:3, :3])],
            "dimensions_lwh": [float(v) for v in fit.dimensions_lwh],
            "shape_coeffs": [float(v) for v in fit.shape_coeffs], "confidence": fit.confidence,
            "residuals": {k: float(v) for k, v in fit.residuals.items()},
            "mask_cells": int(dense.mask.sum()), "kitti": kitti_line(fit, offset)}


def kitti_line(fit, offset: np.ndarray) -> str:
    """A KITTI label line (type trunc occ alpha x1 y1 x2 y2 h w l x y z ry score) for one fit."""
    from perceive.geometry import T_cam_from_vehicle_to_kitti

    loc, ry = T_cam_from_vehicle_to_kitti(fit.T_cam_from_vehicle)
    loc = loc - offset
    alpha = ry - np.arctan2(loc[0], loc[2])
    alpha = (alpha + np.pi) % (2 * np.pi) - np.pi
    L, W, H = (float(v) for v in fit.dimensions_lwh)
    # KITTI's Car class holds cars, SUVs, MPVs and pickups alike; bus/truck detections are Trucks.
    kt = "Truck" if fit.detection.label in ("bus", "truck") else "Car"
    x1, y1, x2, y2 = (float(v) for v in fit.detection.box_xyxy)
    return (f"{kt} -1 -1 {alpha:.2f} {x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f} {H:.2f} {W:.2f} {L:.2f} "
            f"{loc[0]:.2f} {loc[1]:.2f} {loc[2]:.2f} {ry:.2f} {fit.confidence:.4f}")
