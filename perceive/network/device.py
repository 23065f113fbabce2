"""The torch device of a device name, decided on the machine that runs the network."""

from __future__ import annotations

from core.errors import InputError


def resolve_device(name: str) -> str:
    """The torch device of ``name`` (:data:`perceive.config.DEVICES`, or any torch device string such as
    'cuda:1'): 'auto' is 'cuda' where torch sees a device, else 'cpu'. InputError for a CUDA device that
    is not there."""
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise InputError(f"--device {name}: no CUDA device is available here; use --device cpu")
    return name
