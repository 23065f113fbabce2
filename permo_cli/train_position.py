"""``permo train-position``: fit the learned initial-position regressor (paper §6.5) on synthetic data.

Inputs are the dense head's own predictions on the training images (boxes: the ground-truth visible
boxes, once exact and once jittered like a detector's), so the regressor learns from the maps it
will see at run time, not from perfect labels. The validation split compares it with the geometric
estimate (:mod:`perceive.network.position`) on the same boxes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.log import get_logger, progress
from permo_cli.common import add_verbosity_args
from permo_cli.report import as_json, emit

log = get_logger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train-position", help="train the learned initial-position regressor",
                       description=__doc__)
    p.add_argument("--data", required=True, metavar="DIR", help="training dataset (permo synth images --out)")
    p.add_argument("--val", metavar="DIR", help="validation dataset; default: last 10%% of --data")
    p.add_argument("--out", required=True, metavar="PT", help="weights file to write (+ .meta.json)")
    p.add_argument("--dense-weights", metavar="PT", help="dense-head weights whose outputs feed it (default: shipped)")
    p.add_argument("--max-images", type=int)
    p.add_argument("--epochs", type=int, default=300)
    p.add_argument("--min-visible-px", type=int, default=150)
    p.add_argument("--jitter", type=float, default=0.08, help="box jitter of the second pass, fraction of box size")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    add_verbosity_args(p)
    p.set_defaults(func=run)


def collect(root: str | Path, stems: list[str], head, featurizer, type_heights: np.ndarray, min_visible_px: int,
            jitter: float, rng: np.random.Generator, desc: str) -> dict[str, np.ndarray]:
    """Features, targets, references, true and geometric positions of every usable vehicle."""
    from core.types import CameraIntrinsics, Detection
    from perceive.network.position import geometric_position
    from perceive.network.position_net import PositionFeaturizer
    from training.synth_data import read_sample

    rows: dict[str, list] = {"features": [], "targets": [], "refs": [], "truth": [], "geometric": []}
    for stem in progress(stems, desc=desc, unit="img"):
        meta = json.loads((Path(root) / "labels" / f"{stem}.json").read_text())
        c = meta["camera"]
        cam = CameraIntrinsics(fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"], width=c["width"], height=c["height"])
        vehicles = [v for v in meta["vehicles"] if v.get("visible_px", 0) >= min_visible_px]
        if not vehicles:
            continue
        image = read_sample(root, stem).image
        boxes = [np.asarray(v["box2d_visible_xyxy"], np.float64) for v in vehicles]
        passes = [boxes]
        if jitter > 0:
            passes.append([b + rng.uniform(-jitter, jitter, 4) * np.tile(b[2:] - b[:2], 2) for b in boxes])
        for bxs in passes:
            dets = [Detection(b, 1.0, "car", "gt") for b in bxs]
            for v, d in zip(vehicles, head.predict(image, dets)):
                f = featurizer.features(d, cam)
                if f is None:
                    continue
                truth = np.asarray(v["T_cam_from_vehicle"], np.float64)[:3, 3]
                geo = geometric_position(d, cam, float(type_heights[int(np.argmax(d.type_probs))]), c.get("height_m"))
                rows["features"].append(f[0])
                rows["refs"].append(f[1])
                rows["targets"].append(PositionFeaturizer.target(truth, f[1]))
                rows["truth"].append(truth)
                rows["geometric"].append(geo if geo is not None else np.full(3, np.nan))
    if not rows["features"]:
        raise InputError(f"{root}: no vehicle gave a usable dense result")
    return {k: np.stack(v) for k, v in rows.items()}


def errors_m(pred: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    e = np.linalg.norm(pred - truth, axis=1)
    rel = e / np.linalg.norm(truth, axis=1)
    ok = np.isfinite(e)
    return {"median_m": float(np.median(e[ok])), "mean_m": float(np.mean(e[ok])),
            "median_rel": float(np.median(rel[ok])), "within_10pct": float(np.mean(rel[ok] < 0.1)), "n": int(ok.sum())}


def run(args: argparse.Namespace) -> int:
    import torch

    from perceive.network.infer import DenseHead
    from perceive.network.position_net import (
        LearnedPosition,
        PositionFeaturizer,
        PositionNetConfig,
        fit_position_net,
        save_position_net,
    )
    from perceive.vehicle_model import load_default_model
    from training.synth_data import sample_ids

    torch.set_num_threads(args.threads)
    model = load_default_model()
    head = DenseHead(args.dense_weights, "cpu", model.template.mesh)
    featurizer = PositionFeaturizer(model.template.mesh, model.basis.mean_vertices, PositionNetConfig())
    heights = np.asarray(model.basis.type_dims_mean)[:, 2]
    train_ids = sample_ids(args.data)[: args.max_images]
    if args.val:
        val_root, val_ids = args.val, sample_ids(args.val)
    else:
        if len(train_ids) < 2:
            raise InputError("--data needs at least 2 samples when no --val is given")
        n_val = max(1, len(train_ids) // 10)
        val_root, val_ids, train_ids = args.data, train_ids[-n_val:], train_ids[:-n_val]
    rng = np.random.default_rng(args.seed)
    tr = collect(args.data, train_ids, head, featurizer, heights, args.min_visible_px, args.jitter, rng, "train features")
    va = collect(val_root, val_ids, head, featurizer, heights, args.min_visible_px, 0.0, rng, "val features")
    log.info("%d training and %d validation vehicles", len(tr["features"]), len(va["features"]))
    net = fit_position_net(tr["features"], tr["targets"], epochs=args.epochs, seed=args.seed)
    with torch.no_grad():
        t = net(torch.from_numpy(va["features"])).numpy().astype(np.float64)
    learned = np.stack([PositionFeaturizer.position(ti, ri) for ti, ri in zip(t, va["refs"])])
    val = {"learned": errors_m(learned, va["truth"]), "geometric": errors_m(va["geometric"], va["truth"])}

    def manifest_seed(root):
        m = json.loads((Path(root) / "manifest.json").read_text())
        return m.get("seed", m.get("config", {}).get("seed"))

    meta = {"data": {"train_dir": str(args.data), "train_seed": manifest_seed(args.data),
                     "train_images": len(train_ids), "train_vehicles": len(tr["features"]),
                     "val_dir": str(val_root), "val_seed": manifest_seed(val_root), "val_images": len(val_ids),
                     "val_vehicles": len(va["features"])},
            "dense_weights_sha256": head.meta.get("sha256"), "epochs": args.epochs, "jitter": args.jitter,
            "seed": args.seed, "validation": val,
            "command": "permo train-position " + " ".join(f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items()
                                                          if k in ("data", "val", "epochs", "max_images", "seed")
                                                          and v is not None)}
    save_position_net(args.out, net, meta)
    LearnedPosition(args.out, model.template.mesh, model.basis.mean_vertices)  # round trip: it loads
    emit(val, args, as_json, out=None)  # --out is the weights file
    return 0
