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

from core.errors import InputError
from core.fsio import atomic_path, write_text_atomic
from perceive.network.config import NetConfig, net_config_from_dict
from perceive.network.model import DenseNet, PretrainedDenseNet, make_dense_net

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


SHIPPED_DIR = Path(__file__).resolve().parents[1] / "data"
"""Where the package's own weights live; each must have its metafile with a matching sha256."""


def _first_line(e: BaseException) -> str:
    lines = str(e).strip().splitlines()
    return lines[0][:120] if lines else type(e).__name__


def _read_meta(mp: Path) -> dict:
    try:
        meta = json.loads(mp.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
        raise InputError(f"weights metafile {mp} is not valid JSON") from None
    except OSError as e:
        raise InputError(f"cannot read weights metafile {mp}: {e.strerror or e}") from None
    if not isinstance(meta, dict):
        raise InputError(f"weights metafile {mp} must hold a JSON object, not a {type(meta).__name__}")
    if "sha256" in meta and not isinstance(meta["sha256"], str):
        raise InputError(f"weights metafile {mp}: sha256 must be a string")
    return meta


def load_payload(path: str | Path, fmt: str, what: str, check_hash: bool = True) -> tuple[dict, dict]:
    """(payload, meta) of a file written by :func:`save_payload`, read with ``weights_only=True``.

    InputError for a missing or empty file, a sha256 mismatch, an unloadable file or another format.
    A file in the package's own data folder is checked against its metafile's sha256 always: one
    flipped byte there would otherwise load silently and give wrong results everywhere."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} file {path} does not exist")
    if path.stat().st_size == 0:
        raise InputError(f"{what} file {path} is empty (0 bytes)")
    mp = meta_path(path)
    shipped = path.resolve().parent == SHIPPED_DIR
    if shipped and not mp.is_file():
        raise InputError(f"shipped {what} file {path} has no {mp.name} beside it to check it against; "
                         "reinstall the package")
    meta = _read_meta(mp) if mp.is_file() else {}
    if shipped and not meta.get("sha256"):
        raise InputError(f"shipped {what} metafile {mp} has no sha256; reinstall the package")
    if (check_hash or shipped) and meta.get("sha256") and meta["sha256"] != sha256_file(path):
        raise InputError(f"{what} file {path} does not match the sha256 in {mp.name}: corrupt or replaced")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, OSError, KeyError, IndexError,
            TypeError, AttributeError, UnicodeDecodeError) as e:
        raise InputError(f"{path} is not a loadable weights file ({_first_line(e)})") from None
    if not isinstance(payload, dict) or payload.get("format") != fmt:
        raise InputError(f"{path} is not a PerMO {what} file (format {fmt})")
    return payload, meta


def save_weights(path: str | Path, model: DenseNet | PretrainedDenseNet, meta: dict) -> Path:
    """Write dense-network weights (atomically) and the metafile with the file's sha256."""
    from dataclasses import asdict

    meta = {**meta, "config": {**meta.get("config", {}), "net": asdict(model.cfg)}}
    return save_payload(path, FORMAT, asdict(model.cfg), model.state_dict(), meta)


def load_weights(path: str | Path, check_hash: bool = True) -> tuple[DenseNet | PretrainedDenseNet, dict]:
    """Load a DenseNet from a weights file; InputError for a missing, corrupt or foreign file."""
    payload, meta = load_payload(path, FORMAT, "dense-network weights", check_hash)
    try:
        cfg: NetConfig = net_config_from_dict(json.loads(payload["config"]))
        model = make_dense_net(cfg)
        model.load_state_dict(payload["state_dict"])
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError, RecursionError,
            ZeroDivisionError) as e:  # a config the network cannot be built from (e.g. widths []) included
        raise InputError(f"{path}: weights do not fit the network ({_first_line(e)})") from None
    model.eval()
    return model, meta
