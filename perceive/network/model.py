"""The dense head: a U-Net-style encoder/decoder over RoI crops with four sub-branches.

Encoders (``NetConfig.encoder``): a pretrained one, the COCO MobileNetV2 of the detector's SSD graph
(:mod:`perceive.network.ssd_mobilenetv2`, dense_v5, the default) or ImageNet EfficientNet-Lite0
(:mod:`perceive.network.backbone`, dense_v4), each up to stride 16 (real-image features are what made the
part maps hold on real photos); or a small from-scratch stack of depthwise-separable residual stages
(dense_v1-v3). Either feeds an FPN-style decoder back to half the crop resolution. Heads (paper
§6.2-6.4):

* mask: 1 logit per pixel (sigmoid cross entropy);
* part: 19 logits per pixel (background + 18 parts);
* uv: 18 x 2 per pixel, one (u, v) regressor per part, in the part chart's local [0, 1] square;
  eq. 1 picks the regressor of the arg-max part;
* type: 7 logits from globally pooled encoder features.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from perceive.network.config import NetConfig
from perceive.network.outputs import RawDenseOutput


def _conv_bn(cin: int, cout: int, stride: int = 1, groups: int = 1, k: int = 3) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, groups=groups, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class _Stage(nn.Module):
    """Stride-2 downsampling followed by one residual depthwise-separable block."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.down = _conv_bn(cin, cout, stride=2)
        self.dw = _conv_bn(cout, cout, groups=cout)
        self.pw = nn.Sequential(nn.Conv2d(cout, cout, 1, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.down(x)
        return F.relu(x + self.pw(self.dw(x)))


class _SeparableBlock(nn.Module):
    """Residual depthwise 3x3 + pointwise refinement at full decoder resolution (cheap on CPU)."""

    def __init__(self, d: int):
        super().__init__()
        self.dw = _conv_bn(d, d, groups=d)
        self.pw = nn.Sequential(nn.Conv2d(d, d, 1, bias=False), nn.BatchNorm2d(d))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.pw(self.dw(x)))


class DenseNet(nn.Module):
    """RoI crops (N, 3, S, S) in [0, 1] -> :class:`RawDenseOutput` at S/2."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.cfg = cfg
        w = cfg.widths
        self.stem = _conv_bn(3, w[0] // 2)
        self.stages = nn.ModuleList()
        cin = w[0] // 2
        for cout in w:
            self.stages.append(_Stage(cin, cout))
            cin = cout
        d = cfg.decoder_width
        self.lateral = nn.ModuleList([nn.Conv2d(c, d, 1) for c in w])
        self.smooth = _conv_bn(d, d)
        self.refine = nn.Sequential(_conv_bn(d, d), _conv_bn(d, d))
        self.mask_head = nn.Conv2d(d, 1, 1)
        self.part_head = nn.Conv2d(d, cfg.num_parts + 1, 1)
        self.uv_head = nn.Conv2d(d, 2 * cfg.num_parts, 1)
        self.type_head = nn.Sequential(nn.Linear(w[-1], 64), nn.ReLU(inplace=True), nn.Linear(64, cfg.num_types))
        self.register_buffer("mean", torch.tensor([0.45, 0.45, 0.45]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1))

    def forward(self, crops: torch.Tensor) -> RawDenseOutput:
        x = self.stem((crops - self.mean) / self.std)
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        # Top-down pathway (FPN-like) from 1/16 to 1/2 of the crop.
        y = self.lateral[-1](feats[-1])
        for f, lat in zip(reversed(feats[:-1]), reversed(self.lateral[:-1])):
            y = F.interpolate(y, size=f.shape[-2:], mode="bilinear", align_corners=False) + lat(f)
            y = self.smooth(y) if f is feats[0] else y
        y = self.refine(y)
        type_logits = self.type_head(feats[-1].mean(dim=(2, 3)))
        return RawDenseOutput(mask_logits=self.mask_head(y)[:, 0], part_logits=self.part_head(y),
                              uv=torch.sigmoid(self.uv_head(y)).view(y.shape[0], self.cfg.num_parts, 2,
                                                                     *y.shape[-2:]),
                              type_logits=type_logits)


def make_encoder(name: str) -> nn.Module:
    """The pretrained encoder ``name`` (randomly initialised): features at strides 2, 4, 8, 16, with
    ``feature_channels`` and ``frozen_modules(blocks)``."""
    if name == "efficientnet-lite0":
        from perceive.network.backbone import EfficientNetLite0Features

        return EfficientNetLite0Features()
    if name == "ssd-mobilenetv2":
        from perceive.network.ssd_mobilenetv2 import MobileNetV2Features

        return MobileNetV2Features()
    raise ValueError(f"no pretrained encoder {name!r}")


class PretrainedDenseNet(nn.Module):
    """The dense head over a pretrained encoder's features at strides 2, 4, 8, 16 (EfficientNet-Lite0 or
    the SSD's MobileNetV2, ``NetConfig.encoder``).

    The top-down pathway adds 1x1 laterals from stride 16 to 4, smooths there with a full 3x3
    convolution, then adds the stride-2 lateral and refines with a separable block, because a full 3x3
    convolution at stride 2 of a 128 px crop would cost as much as the whole encoder."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.decoder_width
        self.encoder = make_encoder(cfg.encoder)
        channels = self.encoder.feature_channels
        self.lateral = nn.ModuleList([nn.Conv2d(c, d, 1) for c in channels])
        self.smooth = _conv_bn(d, d)
        self.refine = _SeparableBlock(d)
        self.mask_head = nn.Conv2d(d, 1, 1)
        self.part_head = nn.Conv2d(d, cfg.num_parts + 1, 1)
        self.uv_head = nn.Conv2d(d, 2 * cfg.num_parts, 1)
        c = channels[-1]
        self.type_head = nn.Sequential(nn.Linear(2 * c, 128), nn.ReLU(inplace=True), nn.Linear(128, cfg.num_types))

    def forward(self, crops: torch.Tensor) -> RawDenseOutput:
        f2, f4, f8, f16 = self.encoder(crops)
        y = self.lateral[3](f16)
        y = F.interpolate(y, size=f8.shape[-2:], mode="bilinear", align_corners=False) + self.lateral[2](f8)
        y = F.interpolate(y, size=f4.shape[-2:], mode="bilinear", align_corners=False) + self.lateral[1](f4)
        y = self.smooth(y)
        y = F.interpolate(y, size=f2.shape[-2:], mode="bilinear", align_corners=False) + self.lateral[0](f2)
        y = self.refine(y)
        # Mean and max pooling: the type depends on the whole silhouette and on small details (a bed, a hatch).
        pooled = torch.cat([f16.mean(dim=(2, 3)), f16.amax(dim=(2, 3))], dim=1)
        return RawDenseOutput(mask_logits=self.mask_head(y)[:, 0], part_logits=self.part_head(y),
                              uv=torch.sigmoid(self.uv_head(y)).view(y.shape[0], self.cfg.num_parts, 2,
                                                                     *y.shape[-2:]),
                              type_logits=self.type_head(pooled))

    def frozen_modules(self, blocks: int) -> list[nn.Module]:
        """The stem and the first ``blocks`` encoder blocks (what ``TrainConfig.freeze_blocks`` fixes)."""
        return self.encoder.frozen_modules(blocks)


def make_dense_net(cfg: NetConfig) -> DenseNet | PretrainedDenseNet:
    """The dense head of ``cfg.encoder`` (randomly initialised; see backbone.load_pretrained_lite0 and
    ssd_mobilenetv2.load_from_ssd_graph)."""
    return DenseNet(cfg) if cfg.encoder == "scratch" else PretrainedDenseNet(cfg)
