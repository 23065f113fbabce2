"""Typed configuration of the dense network and its training, with named presets."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

ENCODERS: tuple[str, ...] = ("scratch", "efficientnet-lite0", "ssd-mobilenetv2")
"""Encoders of the dense head: the small from-scratch one, ImageNet EfficientNet-Lite0 (backbone.py), or the
COCO MobileNetV2 of the shipped SSD detector graph (ssd_mobilenetv2.py)."""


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
    encoder: str = "scratch"
    """One of ENCODERS. With a pretrained encoder, ``widths`` is unused (the backbone fixes them)."""

    def __post_init__(self):
        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder must be one of {ENCODERS}, not {self.encoder!r}")
        if self.crop_size < 16 or self.crop_size % 16:
            raise ValueError(f"crop_size must be a positive multiple of 16, not {self.crop_size}")
        if self.encoder == "scratch" and (not self.widths or min(self.widths) < 1):
            raise ValueError("widths must list at least one positive channel count")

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
    freeze_blocks: int = 0
    """Pretrained encoder only: keep its stem and first this many blocks fixed (weights and batch-norm
    statistics). Their features at strides 2-4 are generic edges and colours, and the frozen part costs no
    backward pass, which is most of a CPU training step at those resolutions."""
    real_per_step: int = 0
    """Real Car Parts crops added to every step (partial-label loss); 0 trains on synthetic data only."""
    real_weight: float = 1.0
    """Weight of the real crops' loss against the synthetic multi-task loss."""


PRESETS: dict[str, tuple[NetConfig, TrainConfig]] = {
    # The from-scratch 192k-parameter head of dense_v1-v3 (NetConfig's defaults).
    "default": (NetConfig(), TrainConfig()),
    # The pretrained EfficientNet-Lite0 encoder on 128 px crops (dense_v4).
    # Measured on 2 cores at load 7 (32 crops of 128 px, forward + backward): 12-14 s with blocks 0-2 frozen or
    # none, 4-5 s with blocks 0-4 frozen, because depthwise backward passes at strides 2-8 dominate; on quiet
    # cores 0.39 s (README, "Dense network").
    "lite0": (NetConfig(crop_size=128, decoder_width=48, encoder="efficientnet-lite0"),
              TrainConfig(epochs=5, batch_size=24, optimizer="adamw", lr=0.001, lr_step_epochs=4, freeze_blocks=5,
                          real_per_step=8)),
    # The COCO MobileNetV2 of the SSD detector graph, otherwise as lite0 (the second encoder candidate of
    # issue 13, better at a matched budget; the shipped dense_v5). freeze_blocks=6 fixes the stem and blocks up
    # to the first stride-8 one plus its two repeats, the same depth (all of strides 2-8) as lite0's 5.
    "ssd-mbv2": (NetConfig(crop_size=128, decoder_width=48, encoder="ssd-mobilenetv2"),
                 TrainConfig(epochs=5, batch_size=24, optimizer="adamw", lr=0.001, lr_step_epochs=4, freeze_blocks=6,
                             real_per_step=8)),
    # Tiny: tests and smoke runs (seconds).
    "tiny": (NetConfig(crop_size=32, widths=(8, 12, 16, 24), decoder_width=12),
             TrainConfig(epochs=2, batch_size=8, lr_step_epochs=1, min_visible_px=20)),
    "tiny-lite0": (NetConfig(crop_size=32, decoder_width=12, encoder="efficientnet-lite0"),
                   TrainConfig(epochs=1, batch_size=4, lr_step_epochs=1, min_visible_px=20, optimizer="adamw",
                               lr=0.001, freeze_blocks=3, real_per_step=2)),
    "tiny-mbv2": (NetConfig(crop_size=32, decoder_width=12, encoder="ssd-mobilenetv2"),
                  TrainConfig(epochs=1, batch_size=4, lr_step_epochs=1, min_visible_px=20, optimizer="adamw",
                              lr=0.001, freeze_blocks=3, real_per_step=2)),
}


def config_dict(net: NetConfig, train: TrainConfig | None = None) -> dict:
    out = {"net": asdict(net)}
    if train is not None:
        out["train"] = asdict(train)
    return out


def net_config_from_dict(d: dict) -> NetConfig:
    """NetConfig from its dict (weights written before ``encoder`` existed are "scratch")."""
    if not isinstance(d, dict):
        raise TypeError("network config must be a mapping")
    d = dict(d)
    d["widths"] = tuple(d.get("widths", ()))
    return NetConfig(**d)
