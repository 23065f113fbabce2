"""``permo eval track``: MOTA, IDF1 (py-motmetrics), HOTA and the trajectory error of a KITTI tracking
result file against a ground-truth file, or of the tracker on a scripted synthetic clip; with
``--kitti-detections`` the peer benchmark: the tracker on KITTI detections, scored by TrackEval's
KITTI 2D-box protocol (:mod:`benchmarks.tracking.kitti_benchmark`).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from core.errors import InputError
from core.log import get_logger
from permo_cli.common import add_verbosity_args
from permo_cli.report import emit

log = get_logger(__name__)


def add_parser(evsub: argparse._SubParsersAction) -> None:
    p = evsub.add_parser(
        "track", help="MOTA, IDF1, HOTA and trajectory error of KITTI tracking files",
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
    src.add_argument("--preset", default=None,
                     help="tracker preset (tracking.config.PRESETS; default 'default', with --kitti-detections 'kitti')")
    src.add_argument("--dump", metavar="DIR", help="--synthetic: also write gt.txt, pred.txt and poses.txt to DIR")
    k = p.add_argument_group(
        "peer benchmark (KITTI detections)",
        "Track the detections of each sequence (AB3DMOT's comma-separated PointRCNN files: frame, type, x1 y1 "
        "x2 y2, score, h w l, x y z, ry, alpha; camera frame, no ego-motion) and score the result with "
        "TrackEval's KITTI 2D-box protocol, class car: CLEAR and Identity at IoU 0.5, HOTA over its alphas, "
        "DontCare regions, vans, occluded and truncated cars and boxes of 25 px or less ignored as TrackEval "
        "does. Prints HOTA, MOTA, IDF1, IDSW, FP, FN and the tracker's own frames per CPU second (fps; "
        "fps_wall by the wall clock).")
    k.add_argument("--kitti-detections", metavar="DIR", help="folder of SEQ.txt detection files")
    k.add_argument("--labels", metavar="DIR", help="folder of KITTI tracking label files SEQ.txt (label_02)")
    k.add_argument("--seqmap", metavar="FILE",
                   help="KITTI seqmap (SEQ empty FIRST NUM_FRAMES per line; default: evaluate_tracking.seqmap.val "
                        "beside or inside --labels, else every label file with its frame count)")
    k.add_argument("--calib", metavar="DIR",
                   help="KITTI calib files SEQ.txt with P2 (default: P2 estimated from the detections' 2D boxes)")
    k.add_argument("--results", metavar="DIR", help="also keep the result files SEQ.txt in DIR")
    k.add_argument("--baseline", choices=("ab3dmot",), default=None,
                   help="side by side in one run: this tracker (as chosen), its other mode (--online or "
                        "not) and AB3DMOT (Weng et al. 2020, its published settings; the 2D protocol with "
                        "its score threshold 3.24 on the mean track score, the 3D protocol on all its tracks)")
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
    p.add_argument("--online", action="store_true",
                   help="causal tracking: each frame's output uses only that frame and earlier ones (no "
                        "smoothing over later frames, no back-fill of a track's first frames or of its gaps, "
                        "no re-identification after the fact)")
    p.add_argument("--json", action="store_true", help="print JSON on stdout")
    p.add_argument("--out", metavar="FILE", help="also write the JSON report to FILE")
    add_verbosity_args(p)
    p.set_defaults(func=run)


def _clean(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def _synthetic(args: argparse.Namespace):
    from benchmarks.tracking.scenario import in_view, make_scenario, run_tracker
    from perceive.formats.kitti_tracking import (
        row_T_cam_from_vehicle,
        tracks_to_rows,
        write_kitti_tracking,
        write_poses,
    )
    from tracking.config import PRESETS

    if args.preset not in PRESETS:
        raise InputError(f"unknown preset {args.preset!r}; choose one of {', '.join(PRESETS)}")
    if args.frames < 2:
        raise InputError("--frames must be at least 2")
    sc = make_scenario(n_frames=args.frames, ego_speed=args.ego_speed, seed=args.seed)
    tracks = run_tracker(sc, PRESETS[args.preset].with_(online=args.online))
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
    from benchmarks.tracking.metrics import evaluate
    from core.fsio import check_output_file
    from perceive.formats.kitti_tracking import read_kitti_tracking

    if args.out:
        check_output_file(args.out)
    if args.kitti_detections or args.labels:
        if args.synthetic or args.pred or args.gt:
            raise InputError("--kitti-detections runs its own tracker: leave out --synthetic, --pred and --gt")
        return _kitti(args)
    if args.baseline or (args.online and not args.synthetic):
        raise InputError("--online and --baseline run a tracker: give --synthetic or --kitti-detections")
    if args.preset is None:
        args.preset = "default"
    if args.synthetic:
        if args.pred or args.gt:
            raise InputError("--synthetic makes its own ground truth and result: leave out --pred and --gt")
        gt, pred = _synthetic(args)
        source = {"synthetic": {"frames": args.frames, "ego_speed": args.ego_speed, "seed": args.seed,
                                "preset": args.preset, "online": args.online}}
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
    def text(_report, _args) -> None:
        rms = "n/a" if report["traj_rms_m"] is None else f"{report['traj_rms_m']:.3f} m"
        print(f"MOTA {m.mota:.4f}  IDF1 {m.idf1:.4f}  HOTA {m.hota:.4f} (DetA {m.deta:.4f}, AssA {m.assa:.4f}, "
              f"LocA {m.loca:.4f})")
        print(f"ID switches {m.num_switches}  false positives {m.num_false_positives}  misses {m.num_misses}  "
              f"objects {m.num_gt}  GT tracks {m.num_gt_tracks}  predicted tracks {m.num_pred_tracks}")
        print(f"trajectory RMS {rms} over {m.traj_count} matches within {m.max_range_m:g} m "
              f"(similarity {m.similarity}, threshold {m.threshold:g})")

    emit(report, args, text)
    return 0


def _find_seqmap(args: argparse.Namespace, labels: Path) -> list[tuple[str, int]]:
    from benchmarks.tracking.trackeval_kitti import read_seqmap
    from perceive.formats.kitti_tracking import read_kitti_tracking

    if args.seqmap:
        return read_seqmap(args.seqmap)
    for cand in (labels.parent / "evaluate_tracking.seqmap.val", labels / "evaluate_tracking.seqmap.val"):
        if cand.is_file():
            return read_seqmap(cand)
    seqs = sorted(labels.glob("*.txt"))
    if not seqs:
        raise InputError(f"{labels}: no label files SEQ.txt (and no --seqmap)")
    return [(f.stem, max((r.frame for r in read_kitti_tracking(f)), default=0) + 1) for f in seqs]


def _kitti_entries(args: argparse.Namespace, preset: str) -> list:
    """The trackers of the table: the chosen one first, then (with --baseline) its other mode and AB3DMOT."""
    from benchmarks.tracking import ab3dmot
    from benchmarks.tracking.kitti_benchmark import permo_tracker
    from benchmarks.tracking.peer_table import Entry
    from tracking.config import PRESETS

    def permo(online: bool) -> Entry:
        # the 3D protocol's sweep ranks every track itself, as AB3DMOT's are: no track-score cut there
        cfg = PRESETS[preset].with_(online=online)
        return Entry(f"permo {preset}{' --online' if online else ''}", permo_tracker(cfg),
                     sweep_fn=permo_tracker(cfg.with_(min_track_score=0.0)) if cfg.min_track_score > 0 else None)

    entries = [permo(args.online)]
    if args.baseline == "ab3dmot":
        entries += [permo(not args.online),
                    Entry(f"AB3DMOT (mean score >= {ab3dmot.SCORE_THRESHOLD:.2f})",
                          lambda dets, proj: ab3dmot.track_sequence(dets), ab3dmot.threshold_mean_score)]
    return entries


def _kitti(args: argparse.Namespace) -> int:
    from benchmarks.tracking.kitti_benchmark import load_sequences
    from benchmarks.tracking.peer_table import peer_table, table_lines
    from benchmarks.tracking.trackeval_kitti import import_trackeval
    from tracking.config import PRESETS

    if not (args.kitti_detections and args.labels):
        raise InputError("give both --kitti-detections DIR and --labels DIR")
    preset = args.preset or "kitti"
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    dets, labels = Path(args.kitti_detections), Path(args.labels)
    for d, opt in ((dets, "--kitti-detections"), (labels, "--labels"), (args.calib, "--calib")):
        if d is not None and not Path(d).is_dir():
            raise InputError(f"{opt} {d}: no such folder")
    import_trackeval()  # a missing evaluator is reported before any tracking
    seqmap = _find_seqmap(args, labels)
    for seq, _ in seqmap:
        if not (labels / f"{seq}.txt").is_file():
            raise InputError(f"{labels / (seq + '.txt')}: no label file for sequence {seq}")
    loaded = load_sequences(dets, seqmap, args.calib)
    rows = peer_table(loaded, labels, seqmap, _kitti_entries(args, preset), args.results)
    first = rows[0]
    run, s, s3 = first.run, first.kitti_2d, first.kitti_3d
    report = {"HOTA": s.hota, "MOTA": s.mota, "IDF1": s.idf1, "IDSW": s.idsw, "FP": s.fp, "FN": s.fn,
              "sAMOTA": s3.samota, "AMOTA": s3.amota, "AMOTP": s3.amotp, "MOTA_3d": s3.mota,
              "fps": run.fps, "fps_wall": run.fps_wall, "DetA": s.deta, "AssA": s.assa, "LocA": s.loca, "TP": s.tp,
              "gt_dets": s.num_gt_dets, "gt_tracks": s.num_gt_ids, "tracks": s.num_tracker_ids, "preset": preset,
              "online": bool(args.online), "sequences": list(run.sequences), "frames": run.frames,
              "p2": "estimated from the detections" if run.p2_estimated else "calib files",
              "p2_residual_px": run.max_p2_residual_px,
              "table": [{"tracker": r.name, **r.kitti_2d.as_dict(), "kitti_3d": r.kitti_3d.as_dict(), "fps": r.run.fps}
                        for r in rows]}

    def text(_report, _args) -> None:
        if len(rows) > 1:
            print("\n".join(table_lines(rows)))
        else:
            print(f"HOTA {s.hota:.4f}  MOTA {s.mota:.4f}  IDF1 {s.idf1:.4f}  IDSW {s.idsw}  FP {s.fp}  FN {s.fn}  "
                  f"sAMOTA {s3.samota:.4f}  fps {run.fps:.0f} (per CPU second of the tracker; {run.fps_wall:.0f} "
                  f"by the wall clock)")
        print(f"DetA {s.deta:.4f}  AssA {s.assa:.4f}  LocA {s.loca:.4f}  over {len(run.sequences)} sequences, "
              f"{run.frames} frames, {s.num_gt_dets} car labels (TrackEval KITTI 2D box, class car; 3D: AB3DMOT's "
              f"protocol, 3D IoU 0.25; preset {preset}{', online' if args.online else ''}; P2 {report['p2']})")

    emit(report, args, text)
    return 0
