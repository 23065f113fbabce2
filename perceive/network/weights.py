"""Saving and safely loading network weights with their metafile.

A weights file is a ``torch.save`` of plain tensors and strings (``{"format", "config", "state_dict"}``)
and is read with ``torch.load(weights_only=True)``, which refuses arbitrary pickled objects. Beside it,
``NAME.meta.json`` records the training configuration, data seed and size, validation metrics and the
file's sha256, which loading checks.
"""

from __future__ import annotations

import hashlib
import json
import pickle
from pathlib import Path

import torch

from perceive.errors import InputError
from perceive.fsio import atomic_path, write_text_atomic
from perceive.network.config import NetConfig, net_config_from_dict
from perceive.network.model import DenseNet

FORMAT = "permo-dense/1"


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def meta_path(weights: str | Path) -> Path:
    p = Path(weights)
    return p.with_name(p.stem + ".meta.json")


def save_payload(path: str | Path, fmt: str, config: dict, state_dict: dict, meta: dict) -> Path:
    """Write ``{"format", "config" (JSON text), "state_dict"}`` atomically and the metafile with its sha256."""
    payload = {"format": fmt, "config": json.dumps(config),
               "state_dict": {k: v.detach().cpu().contiguous() for k, v in state_dict.items()}}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    meta = {**meta, "format": fmt, "sha256": sha256_file(path), "bytes": Path(path).stat().st_size}
    write_text_atomic(meta_path(path), json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return Path(path)


def load_payload(path: str | Path, fmt: str, what: str, check_hash: bool = True) -> tuple[dict, dict]:
    """(payload, meta) of a file written by :func:`save_payload`, read with ``weights_only=True``.

    InputError for a missing file, a sha256 mismatch, an unloadable file or another format."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} file {path} does not exist")
    meta = {}
    mp = meta_path(path)
    if mp.is_file():
        try:
            meta = json.loads(mp.read_text())
        except json.JSONDecodeError:
            raise InputError(f"weights metafile {mp} is not valid JSON") from None
        if check_hash and meta.get("sha256") and meta["sha256"] != sha256_file(path):
            raise InputError(f"{what} file {path} does not match the sha256 in {mp.name}: corrupt or replaced")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, OSError) as e:
        raise InputError(f"{path} is not a loadable weights file ({str(e).splitlines()[0][:120]})") from None
    if not isinstance(payload, dict) or payload.get("format") != fmt:
        raise InputError(f"{path} is not a PerMO {what} file (format {fmt})")
    return payload, meta


def save_weights(path: str | Path, model: DenseNet, meta: dict) -> Path:
    """Write dense-network weights (atomically) and the metafile with the file's sha256."""
    from dataclasses import asdict

    meta = {**meta, "config": {**meta.get("config", {}), "net": asdict(model.cfg)}}
    return save_payload(path, FORMAT, asdict(model.cfg), model.state_dict(), meta)


def load_weights(path: str | Path, check_hash: bool = True) -> tuple[DenseNet, dict]:
    """Load a DenseNet from a weights file; InputError for a missing, corrupt or foreign file."""
    payload, meta = load_payload(path, FORMAT, "dense-network weights", check_hash)
    try:
        cfg: NetConfig = net_config_from_dict(json.loads(payload["config"]))
        model = DenseNet(cfg)
        model.load_state_dict(payload["state_dict"])
    except (KeyError, TypeError, RuntimeError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: weights do not fit the network ({str(e).splitlines()[0][:120]})") from None
    model.eval()
    return model, meta
