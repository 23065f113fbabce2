"""``permo eval track``: MOTA, IDF1 (py-motmetrics), HOTA and the trajectory error of a KITTI tracking
result file against a ground-truth file, or of the tracker on a scripted synthetic clip.

Registration keeps the data flow one way (perceive must not import tracking): ``scenes/cli.py``
lists this module in ``PERMO_SUBCOMMANDS`` after ``perceive.evaluation.eval_cli``; :func:`add_parser`
then attaches ``track`` to the existing ``permo eval`` command. Where no ``eval`` command is
registered it adds a top-level ``permo track`` with ``permo track eval`` instead.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from perceive.cli_common import add_verbosity_args, subcommands_of
from perceive.errors import InputError
from perceive.log import get_logger

log = get_logger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``permo eval track`` (or ``permo track eval`` when there is no ``permo eval``)."""
    evsub = subcommands_of(sub, "eval")
    if evsub is not None:
        add_eval_parser(evsub)
        from tracking import eval_ego

        eval_ego.add_eval_parser(evsub)
        return
    p = sub.add_parser("track", help="tracking tools (evaluation)", description="Tracking tools.")
    tsub = p.add_subparsers(dest="track_command", metavar="TOOL")
    tsub.required = True
    add_eval_parser(tsub, name="eval")


def add_eval_parser(evsub: argparse._SubParsersAction, name: str = "track") -> None:
    """Add the tracking evaluation as ``name`` to a group of subcommands."""
    p = evsub.add_parser(
        name, help="MOTA, IDF1, HOTA and trajectory error of KITTI tracking files",
        description="Evaluate a KITTI tracking result (frame track_id type trunc occ alpha x1 y1 x2 y2 h w l "
                    "x y z ry [score]) against ground truth of the same sequence: MOTA and IDF1 with "
                    "py-motmetrics, HOTA (Luiten et al. 2021), and the RMS 3D position error of matched "
                    "vehicles within --max-range of the camera. With --synthetic, run the tracker on a "
                    "scripted clip with ground truth instead.")
    src = p.add_argument_group("input")
    src.add_argument("--pred", metavar="FILE", help="tracking result, KITTI tracking format")
    src.add_argument("--gt", metavar="FILE", help="ground truth, KITTI tracking format")
    src.add_argument("--synthetic", action="store_true",
                     help="track a scripted 10-vehicle clip with noisy detections (0.3 m, 5 deg, 10%% missed, "
                          "5%% flipped) and evaluate it")
    src.add_argument("--frames", type=int, default=200, help="--synthetic: clip length in frames (default 200)")
    src.add_argument("--ego-speed", type=float, default=0.0, metavar="M_S",
                     help="--synthetic: camera speed along the road, m/s (default 0: static camera)")
    src.add_argument("--seed", type=int, default=0, help="--synthetic: random seed (default 0)")
    src.add_argument("--preset", default="default", help="--synthetic: tracker preset (default, noisy, static-camera)")
    src.add_argument("--dump", metavar="DIR", help="--synthetic: also write gt.txt, pred.txt and poses.txt to DIR")
    m = p.add_argument_group("matching")
    m.add_argument("--similarity", choices=("bev", "iou"), default="bev",
                   help="bev: BEV centre distance (camera x-z); iou: 2D box IoU (default bev)")
    m.add_argument("--threshold", type=float, default=None,
                   help="match threshold: metres for bev (default 2.0), IoU for iou (default 0.5)")
    m.add_argument("--classes", default=None, metavar="A,B",
                   help="KITTI types to evaluate, comma separated (default: all but DontCare)")
    m.add_argument("--max-range", type=float, default=30.0, metavar="M",
                   help="trajectory error only for ground truth within this BEV distance of the camera (default 30)")
    m.add_argument("--hota-backend", choices=("builtin", "trackeval"), default="builtin",
                   help="HOTA implementation (trackeval only where that package is installed)")
    p.add_argument("--json", action="store_true", help="print JSON on stdout")
    p.add_argument("--out", metavar="FILE", help="also write the JSON report to FILE")
    add_verbosity_args(p)
    p.set_defaults(func=run)


def _clean(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def _synthetic(args: argparse.Namespace):
    from tracking.config import PRESETS
    from tracking.kitti_tracking_io import (
        row_T_cam_from_vehicle,
        tracks_to_rows,
        write_kitti_tracking,
        write_poses,
    )
    from tracking.scenario import in_view, make_scenario, run_tracker

    if args.preset not in PRESETS:
        raise InputError(f"unknown preset {args.preset!r}; choose one of {', '.join(PRESETS)}")
    if args.frames < 2:
        raise InputError("--frames must be at least 2")
    sc = make_scenario(n_frames=args.frames, ego_speed=args.ego_speed, seed=args.seed)
    tracks = run_tracker(sc, PRESETS[args.preset])
    pred = [r for r in tracks_to_rows(tracks, sc.T_world_from_cam, sc.camera)
            if in_view(row_T_cam_from_vehicle(r), sc.max_depth_m, sc.camera)]
    gt = list(sc.gt_rows)
    if args.dump:
        d = Path(args.dump)
        d.mkdir(parents=True, exist_ok=True)
        write_kitti_tracking(d / "gt.txt", gt)
        write_kitti_tracking(d / "pred.txt", pred)
        write_poses(d / "poses.txt", sc.T_world_from_cam)
    return gt, pred


def run(args: argparse.Namespace) -> int:
    from perceive.fsio import check_output_file, write_text_atomic
    from tracking.kitti_tracking_io import read_kitti_tracking
    from tracking.metrics import evaluate

    if args.out:
        check_output_file(args.out)
    if args.synthetic:
        if args.pred or args.gt:
            raise InputError("--synthetic makes its own ground truth and result: leave out --pred and --gt")
        gt, pred = _synthetic(args)
        source = {"synthetic": {"frames": args.frames, "ego_speed": args.ego_speed, "seed": args.seed,
                                "preset": args.preset}}
    else:
        if not (args.pred and args.gt):
            raise InputError("give --pred FILE and --gt FILE (KITTI tracking format), or --synthetic")
        gt, pred = read_kitti_tracking(args.gt), read_kitti_tracking(args.pred)
        source = {"pred": args.pred, "gt": args.gt}
    if not gt:
        raise InputError("the ground truth has no objects")
    if args.similarity == "iou" and args.threshold is not None and not 0 < args.threshold <= 1:
        raise InputError("--threshold for --similarity iou must be in (0, 1]")
    if args.threshold is not None and args.threshold <= 0:
        raise InputError("--threshold must be positive")
    classes = None if args.classes is None else [c.strip() for c in args.classes.split(",") if c.strip()]
    try:
        m = evaluate(gt, pred, similarity=args.similarity, threshold=args.threshold, classes=classes,
                     max_range_m=args.max_range, hota_backend=args.hota_backend)
    except ValueError as e:
        raise InputError(str(e)) from None
    except ImportError as e:
        raise InputError(f"--hota-backend trackeval: {e}") from None
    report = {**source, **_clean(m.as_dict())}
    text = json.dumps(report, indent=2)
    if args.out:
        write_text_atomic(args.out, text + "\n")
    if args.json:
        print(text)
    else:
        rms = "n/a" if report["traj_rms_m"] is None else f"{report['traj_rms_m']:.3f} m"
        print(f"MOTA {m.mota:.4f}  IDF1 {m.idf1:.4f}  HOTA {m.hota:.4f} (DetA {m.deta:.4f}, AssA {m.assa:.4f}, "
              f"LocA {m.loca:.4f})")
        print(f"ID switches {m.num_switches}  false positives {m.num_false_positives}  misses {m.num_misses}  "
              f"objects {m.num_gt}  GT tracks {m.num_gt_tracks}  predicted tracks {m.num_pred_tracks}")
        print(f"trajectory RMS {rms} over {m.traj_count} matches within {m.max_range_m:g} m "
              f"(similarity {m.similarity}, threshold {m.threshold:g})")
    return 0
