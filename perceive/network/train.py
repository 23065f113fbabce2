"""Training loop of the dense head: progress bar, checkpoints, resume, a metrics log.

Layout of a run folder::

    RUN/checkpoint.pt    latest state (model, optimiser, epoch), written atomically every epoch
    RUN/metrics.jsonl    one JSON line per epoch: losses and validation metrics
    RUN/model.pt         final weights (+ model.meta.json), loadable by perceive.network.weights

Determinism: crop order, jitter and augmentation of epoch e come from a generator seeded with
(seed, e), so a resumed run continues exactly as an uninterrupted one would.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import torch

from perceive.errors import InputError
from perceive.fsio import atomic_path, ensure_dir, write_text_atomic
from perceive.log import get_logger, progress
from perceive.network.config import NetConfig, TrainConfig
from perceive.network.crop_metrics import CropMetrics
from perceive.network.data import CropBank, make_batch
from perceive.network.losses import dense_loss
from perceive.network.model import DenseNet
from perceive.network.weights import save_weights

log = get_logger(__name__)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: no CUDA device is available here; use --device cpu")
    return torch.device(name)


def _optimizer(model: DenseNet, cfg: TrainConfig):
    if cfg.optimizer == "sgd":
        return torch.optim.SGD(model.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    if cfg.optimizer == "adamw":
        return torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    raise ValueError(f"unknown optimizer {cfg.optimizer!r}")


def evaluate(model: DenseNet, bank: CropBank, net: NetConfig, device: torch.device, batch_size: int = 64) -> dict:
    model.eval()
    m = CropMetrics(net.num_parts, net.num_types)
    with torch.no_grad():
        for start in range(0, len(bank), batch_size):
            idx = torch.arange(start, min(start + batch_size, len(bank)))
            crops, tgt = make_batch(bank, idx, net, None, None)
            out = model(crops.to(device))
            out = type(out)(**{k: v.cpu() for k, v in out.__dict__.items()})
            m.update(out, tgt)
    return m.result()


def train(train_bank: CropBank, val_bank: CropBank, net: NetConfig, cfg: TrainConfig, out_dir: str | Path,
          device: str = "cpu", resume: bool = False, meta: dict | None = None,
          init_weights: str | Path | None = None) -> dict:
    """Train, checkpoint every epoch, write RUN/model.pt; returns the final validation metrics.

    ``init_weights`` starts a new run from shipped weights (fine-tuning with a fresh optimiser and
    schedule) instead of a random initialisation; it must match ``net``."""
    out = ensure_dir(out_dir)
    dev = resolve_device(device)
    torch.manual_seed(cfg.seed)
    if dev.type == "cpu":
        torch.set_num_threads(cfg.num_threads)
    model = DenseNet(net).to(dev)
    opt = _optimizer(model, cfg)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=cfg.lr_step_epochs, gamma=cfg.lr_gamma)
    start_epoch = 0
    ckpt = out / "checkpoint.pt"
    if resume:
        if not ckpt.is_file():
            raise InputError(f"--resume: no checkpoint in {out}")
        state = torch.load(ckpt, map_location=dev, weights_only=True)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        start_epoch = int(state["epoch"])
        log.info("resumed from %s at epoch %d", ckpt, start_epoch)
    elif ckpt.exists():
        raise InputError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    elif init_weights is not None:
        from perceive.network.weights import load_weights

        init_model, init_meta = load_weights(init_weights)
        if init_model.cfg != net:
            raise InputError(f"--init {init_weights}: its network config differs from the preset's; "
                             "use the preset the weights were trained with")
        model.load_state_dict(init_model.state_dict())
        log.info("initialised from %s (sha256 %s)", init_weights, init_meta.get("sha256", "?")[:12])
    metrics_log = out / "metrics.jsonl"
    steps = (len(train_bank) + cfg.batch_size - 1) // cfg.batch_size
    val = {}
    for epoch in range(start_epoch, cfg.epochs):
        model.train()
        gen = torch.Generator().manual_seed(cfg.seed * 1000 + epoch)
        order = torch.randperm(len(train_bank), generator=gen)
        sums: dict[str, float] = {}
        t0 = time.time()
        for s in progress(range(steps), total=steps, desc=f"epoch {epoch + 1}/{cfg.epochs}", unit="step"):
            idx = order[s * cfg.batch_size:(s + 1) * cfg.batch_size]
            crops, tgt = make_batch(train_bank, idx, net, cfg, gen)
            tgt = type(tgt)(**{k: v.to(dev) for k, v in tgt.__dict__.items()})
            terms = dense_loss(model(crops.to(dev)), tgt, cfg.loss_weights)
            opt.zero_grad(set_to_none=True)
            terms["total"].backward()
            opt.step()
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
        sched.step()
        val = evaluate(model, val_bank, net, dev)
        record = {"epoch": epoch + 1, "lr": opt.param_groups[0]["lr"], "seconds": round(time.time() - t0, 1),
                  **{f"loss_{k}": v / steps for k, v in sums.items()}, **{f"val_{k}": v for k, v in val.items()}}
        log.info("epoch %d: loss %.3f, val part mIoU %.1f, mask IoU %.1f, type %.1f%%", epoch + 1,
                 record["loss_total"], val["part_miou"], val["mask_iou"], val["type_acc"])
        with open(metrics_log, "a") as f:
            f.write(json.dumps(record) + "\n")
        if (epoch + 1) % cfg.checkpoint_every == 0 or epoch + 1 == cfg.epochs:
            with atomic_path(ckpt) as tmp:
                torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(),
                            "scheduler": sched.state_dict(), "epoch": epoch + 1}, tmp)
    model = model.cpu().eval()
    if not val:
        val = evaluate(model, val_bank, net, torch.device("cpu"))
    save_weights(out / "model.pt", model, {**(meta or {}), "config": {"train": asdict(cfg)},
                                          "validation_crops": val, "train_crops": len(train_bank),
                                          "val_crops": len(val_bank)})
    write_text_atomic(out / "final_metrics.json", json.dumps(val, indent=2) + "\n")
    return val
