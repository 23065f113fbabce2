"""``permo train``: train the dense head on synthetic data made by ``permo synth images``."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from core.errors import InputError
from core.log import get_logger, progress
from perceive.config import DEVICES
from permo_cli.common import add_verbosity_args
from permo_cli.report import as_json, emit
from training.real_parts import DEFAULT_SPLIT

log = get_logger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the dense network on synthetic data",
                       description="Train the PerMO dense head (mask, parts, UV, type) on a dataset made by "
                                   "`permo synth images`. Checkpoints every epoch; --resume continues a run.")
    p.add_argument("--data", required=True, metavar="DIR", help="training dataset (permo synth images --out)")
    p.add_argument("--val", metavar="DIR", help="validation dataset (another seed); default: last 10%% of --data")
    p.add_argument("--out", required=True, metavar="RUN", help="run folder (checkpoint, metrics.jsonl, model.pt)")
    from perceive.network.config import PRESETS

    p.add_argument("--preset", default="ssd-mbv2", choices=tuple(PRESETS),
                   help="network/training preset (default ssd-mbv2: the pretrained encoder of the shipped weights)")
    p.add_argument("--device", default="auto", choices=DEVICES)
    p.add_argument("--epochs", type=int, help="override the preset's epochs")
    p.add_argument("--batch-size", type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--optimizer", choices=("sgd", "adamw"))
    p.add_argument("--lr-step-epochs", type=int)
    p.add_argument("--max-images", type=int, help="use at most this many training images")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--init", metavar="WEIGHTS", help="start a new run from these weights (fine-tuning)")
    p.add_argument("--lr-gamma", type=float, help="learning-rate factor at each step (default 0.1)")
    p.add_argument("--real-parts", metavar="COCO_JSON",
                   help="real photos with part polygons (the Car Parts dataset's annotations.json): adds the "
                        "partial-label loss; images are read from --real-images")
    p.add_argument("--real-images", metavar="DIR", help="folder of the --real-parts images (default: beside it, JPEGImages/)")
    p.add_argument("--real-split", metavar="JSON", help="train/val split of the real photos (default: the shipped "
                                                      "perceive/data/car_parts_split.json)")
    p.add_argument("--real-per-step", type=int, help="real crops per step (default: the preset's)")
    add_verbosity_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from perceive.network.config import PRESETS
    from perceive.network.uvcoding import chart_rects
    from perceive.vehicle_model import load_default_model
    from training.data import build_bank
    from training.synth_data import read_sample, sample_ids
    from training.train import train

    net, cfg = PRESETS[args.preset]
    overrides = {k: v for k, v in {"epochs": args.epochs, "batch_size": args.batch_size, "lr": args.lr,
                                   "optimizer": args.optimizer, "lr_step_epochs": args.lr_step_epochs, "lr_gamma": args.lr_gamma,
                                   "num_threads": args.threads, "real_per_step": args.real_per_step}.items()
                 if v is not None}
    cfg = dataclasses.replace(cfg, **overrides)
    if cfg.epochs < 1 or cfg.batch_size < 1:
        raise InputError("--epochs and --batch-size must be at least 1")
    if net.encoder == "ssd-mobilenetv2" and not args.resume and args.init is None:
        from perceive.detect.ssd_mobilenet import model_files

        model_files()  # the encoder's initial weights come from the SSD graph: check it before loading data
    real_train = real_val = None
    if args.real_parts:
        real_train, real_val, real_meta = _real_banks(args, net)
    train_ids = sample_ids(args.data)[: args.max_images]
    if args.val:
        val_root, val_ids = args.val, sample_ids(args.val)
    else:
        n_val = max(1, len(train_ids) // 10)
        if len(train_ids) < 2:
            raise InputError("--data needs at least 2 samples when no --val is given")
        val_root, val_ids, train_ids = args.data, train_ids[-n_val:], train_ids[:-n_val]
    model = load_default_model()
    rects = chart_rects(model.template.mesh)
    bank = build_bank((read_sample(args.data, s) for s in progress(train_ids, desc="loading train", unit="img")),
                      net, rects, cfg.min_visible_px)
    val = build_bank((read_sample(val_root, s) for s in progress(val_ids, desc="loading val", unit="img")),
                     net, rects, cfg.min_visible_px)
    log.info("%d training crops from %d images, %d validation crops", len(bank), len(train_ids), len(val))

    def manifest_seed(root):
        m = json.loads((Path(root) / "manifest.json").read_text())
        return m.get("seed", m.get("config", {}).get("seed"))

    meta = {"data": {"train_dir": str(args.data), "train_seed": manifest_seed(args.data), "train_images": len(train_ids),
                     "val_dir": str(val_root), "val_seed": manifest_seed(val_root), "val_images": len(val_ids)},
            "model_basis": model.basis.version}
    if args.init:
        meta["init_weights"] = str(args.init)
    if args.real_parts:
        meta["data"]["real_parts"] = real_meta
    result = train(bank, val, net, cfg, args.out, device=args.device, resume=args.resume, meta=meta,
                   init_weights=args.init, real_bank=real_train, real_val_bank=real_val)
    emit(result, args, as_json, out=None)  # --out is the run folder
    return 0


def _real_banks(args, net):
    """Real train/val crop banks from the Car Parts annotations and the split, with their metadata."""
    from training.data import build_real_bank
    from training.real_parts import iter_real_parts, read_split

    ann = Path(args.real_parts)
    images = Path(args.real_images) if args.real_images else ann.parent / "JPEGImages"
    if not images.is_dir():
        raise InputError(f"--real-images {images}: no such folder")
    split_path = Path(args.real_split) if args.real_split else DEFAULT_SPLIT
    split = read_split(split_path)
    train = build_real_bank(progress(iter_real_parts(ann, images, set(split["train"])), desc="loading real train",
                                     unit="img"), net)
    val = build_real_bank(iter_real_parts(ann, images, set(split["val"])), net)
    log.info("%d real training crops, %d real validation crops", len(train), len(val))
    meta = {"annotations": str(ann), "split": split_path.name, "train_images": len(train), "val_images": len(val),
            "dataset": "Car Parts Dataset V2, training set (Pasupa et al., Evaluation of deep learning algorithms for "
                       "semantic segmentation of car parts, Complex & Intelligent Systems 2021, "
                       "doi 10.1007/s40747-021-00397-8); research use, cited as its authors ask"}
    return train, val, meta
