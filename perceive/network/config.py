"""Typed configuration of the dense network and its training, with named presets."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass(frozen=True)
class NetConfig:
    """Architecture of :class:`perceive.network.model.DenseNet`."""

    crop_size: int = 96
    """Side of the square RoI crop fed to the backbone, pixels (the box is padded to a square)."""
    box_padding: float = 1.15
    """The square crop covers the box's longer side times this (context around the vehicle)."""
    widths: tuple[int, ...] = (24, 40, 64, 96)
    """Channels of the encoder stages; each stage halves the resolution (first one included)."""
    decoder_width: int = 48
    """Channels of the decoder, which upsamples back to crop_size / 2."""
    num_parts: int = 18
    """Vehicle parts (part classes = num_parts + 1 with background)."""
    num_types: int = 7
    """Vehicle types (VEHICLE_TYPES)."""

    @property
    def out_size(self) -> int:
        """Side of the predicted maps (half the crop)."""
        return self.crop_size // 2


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation of the multi-task loss L = L_mask + L_part + L_UV + L_type (paper eq. 8)."""

    epochs: int = 12
    """Passes over the training crops."""
    batch_size: int = 32
    """Crops per step."""
    lr: float = 0.002
    """Initial learning rate (paper: 0.002)."""
    momentum: float = 0.9
    """SGD momentum (paper: 0.9)."""
    weight_decay: float = 1e-4
    """L2 weight decay (paper: 1e-4)."""
    lr_step_epochs: int = 5
    """Multiply the learning rate by lr_gamma every this many epochs (paper: 0.1 every 5)."""
    lr_gamma: float = 0.1
    optimizer: str = "sgd"
    """'sgd' (the paper's) or 'adamw' (measured alternative; see README)."""
    loss_weights: dict[str, float] = field(
        default_factory=lambda: {"mask": 1.0, "part": 1.0, "uv": 1.0, "type": 1.0})
    """Per-term weights of the multi-task loss (all 1 in the paper)."""
    box_jitter: float = 0.08
    """Random shift/scale of training boxes, as a fraction of box size (detector noise)."""
    augment: bool = True
    """Photometric domain randomisation (colour, blur, noise, grey) for transfer to real photos."""
    min_visible_px: int = 150
    """Training crops need at least this many visible pixels of their vehicle."""
    seed: int = 0
    """Seeds crop order, jitter and augmentation."""
    num_threads: int = 2
    """torch CPU threads."""
    checkpoint_every: int = 1
    """Epochs between checkpoints."""


PRESETS: dict[str, tuple[NetConfig, TrainConfig]] = {
    # Default: the shipped weights (CPU-trainable in tens of minutes on 2 cores).
    "default": (NetConfig(), TrainConfig()),
    # Tiny: tests and smoke runs (seconds).
    "tiny": (NetConfig(crop_size=32, widths=(8, 12, 16, 24), decoder_width=12),
             TrainConfig(epochs=2, batch_size=8, lr_step_epochs=1, min_visible_px=20)),
}


def config_dict(net: NetConfig, train: TrainConfig | None = None) -> dict:
    out = {"net": asdict(net)}
    if train is not None:
        out["train"] = asdict(train)
    return out


def net_config_from_dict(d: dict) -> NetConfig:
    d = dict(d)
    d["widths"] = tuple(d["widths"])
    return NetConfig(**d)
