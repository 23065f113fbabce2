"""Training crops from labelled images, with detector-like box jitter and domain randomisation.

Every visible vehicle gives one *context crop*: a square around its visible box, wider than the
network's crop, stored small (uint8 image and labels, float16 UV). Each step draws a jittered square
inside it and resamples image (bilinear) and labels (nearest) with one batched ``grid_sample``,
so box noise differs per epoch without keeping full images in memory.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from perceive.network.config import NetConfig, TrainConfig
from perceive.network.roi import _grid, roi_crop, roi_crop_nearest, square_boxes
from perceive.network.uvcoding import atlas_to_local
from training.losses import DenseTargets

CONTEXT = 1.6
"""Context crops cover the box's longer side times this (> box_padding + jitter)."""


@dataclass(frozen=True)
class VehicleLabel:
    """One vehicle's labels in a labelled image."""

    instance_id: int
    """Value of the vehicle's pixels in the instance map (> 0)."""
    type_index: int
    """Index into VEHICLE_TYPES."""
    box_visible_xyxy: np.ndarray
    """(4,) float visible 2D box, pixels."""
    visible_px: int
    """Visible pixels of the vehicle."""


@dataclass(frozen=True)
class LabelledImage:
    """An image with exact per-pixel labels (synthetic data)."""

    image: np.ndarray
    """(H, W, 3) uint8 RGB."""
    instance: np.ndarray
    """(H, W) int32 instance id, 0 background."""
    part: np.ndarray
    """(H, W) uint8 part class 0..18."""
    uv: np.ndarray
    """(H, W, 2) float32 atlas UV (NaN or anything off-vehicle)."""
    vehicles: tuple[VehicleLabel, ...]


@dataclass
class CropBank:
    """Context crops of many vehicles, stacked (the in-memory training set)."""

    images: torch.Tensor
    """(N, 3, R, R) uint8."""
    own: torch.Tensor
    """(N, 1, R, R) uint8: 1 on the crop's own vehicle."""
    part: torch.Tensor
    """(N, 1, R, R) uint8 part class of the own vehicle (0 elsewhere)."""
    uv_local: torch.Tensor
    """(N, 2, R, R) float16 chart-local UV."""
    types: torch.Tensor
    """(N,) int64."""
    box_in_ctx: torch.Tensor
    """(N, 4) float32 the visible box in context-crop pixel coordinates."""

    def __len__(self) -> int:
        return int(self.types.shape[0])


def context_crops(sample: LabelledImage, net: NetConfig, rects: np.ndarray, min_visible_px: int) -> list[dict]:
    """Context crops of every sufficiently visible vehicle of one labelled image."""
    res = math.ceil(net.crop_size * CONTEXT / net.box_padding)
    vehicles = [v for v in sample.vehicles if v.visible_px >= min_visible_px]
    if not vehicles:
        return []
    boxes = np.stack([v.box_visible_xyxy for v in vehicles]).astype(np.float64)
    regions = square_boxes(boxes, CONTEXT)
    img = torch.from_numpy(np.ascontiguousarray(sample.image)).permute(2, 0, 1).float()
    inst = torch.from_numpy(sample.instance.astype(np.float32))[None]
    uv = np.nan_to_num(sample.uv.astype(np.float32), nan=0.0)
    lab = torch.cat([inst, torch.from_numpy(sample.part.astype(np.float32))[None],
                     torch.from_numpy(uv).permute(2, 0, 1)], dim=0)
    rt = torch.from_numpy(regions).float()
    crops = roi_crop(img, rt, res).round().clamp(0, 255).to(torch.uint8)
    labs = roi_crop_nearest(lab, rt, res)
    out = []
    for k, v in enumerate(vehicles):
        own = labs[k, 0].numpy().round().astype(np.int64) == v.instance_id
        part = np.where(own, labs[k, 1].numpy().round().astype(np.int64), 0)
        own &= part > 0
        uvl = np.zeros((res, res, 2), np.float32)
        fg = part > 0
        uvl[fg] = atlas_to_local(labs[k, 2:].numpy().transpose(1, 2, 0)[fg], part[fg] - 1, rects)
        scale = res / (regions[k, 2] - regions[k, 0])
        box = (boxes[k] - np.tile(regions[k, :2], 2)) * scale
        out.append({"image": crops[k], "own": torch.from_numpy(own.astype(np.uint8))[None],
                    "part": torch.from_numpy(part.astype(np.uint8))[None],
                    "uv_local": torch.from_numpy(uvl.transpose(2, 0, 1).astype(np.float16)),
                    "type": v.type_index, "box": torch.from_numpy(box.astype(np.float32))})
    return out


def build_bank(samples: Iterable[LabelledImage], net: NetConfig, rects: np.ndarray, min_visible_px: int) -> CropBank:
    items: list[dict] = []
    for s in samples:
        items.extend(context_crops(s, net, rects, min_visible_px))
    if not items:
        raise ValueError("no vehicle is visible enough to make a training crop")
    return CropBank(images=torch.stack([i["image"] for i in items]), own=torch.stack([i["own"] for i in items]),
                    part=torch.stack([i["part"] for i in items]),
                    uv_local=torch.stack([i["uv_local"] for i in items]),
                    types=torch.tensor([i["type"] for i in items], dtype=torch.int64),
                    box_in_ctx=torch.stack([i["box"] for i in items]))


def _jittered_regions(boxes: torch.Tensor, net: NetConfig, jitter: float, gen: torch.Generator | None) -> torch.Tensor:
    b = boxes.double()
    wh = (b[:, 2:] - b[:, :2]).clamp(min=1.0)
    if jitter > 0:
        noise = (torch.rand(b.shape, generator=gen, dtype=torch.float64) * 2 - 1) * jitter
        b = b + noise * wh.repeat(1, 2)
    return torch.from_numpy(square_boxes(b.numpy(), net.box_padding)).float()


def _augment(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Photometric domain randomisation on a (N, 3, S, S) batch in [0, 1]."""
    n = x.shape[0]

    def u(lo, hi, *shape):
        return lo + (hi - lo) * torch.rand((n, *shape), generator=gen)

    grey = x.mean(dim=1, keepdim=True)
    x = grey + (x - grey) * u(0.3, 1.6, 1, 1, 1)  # saturation
    x = x * u(0.6, 1.5, 3, 1, 1) ** 0.3  # colour cast
    x = (x - 0.5) * u(0.6, 1.4, 1, 1, 1) + 0.5 + u(-0.2, 0.2, 1, 1, 1)  # contrast, brightness
    x = x.clamp(0, 1) ** u(0.7, 1.4, 1, 1, 1)  # gamma
    blur = torch.rand(n, generator=gen) < 0.35
    if blur.any():
        k = torch.tensor([1.0, 4.0, 6.0, 4.0, 1.0])
        k = (k[:, None] * k[None, :]) / 256.0
        xb = F.conv2d(F.pad(x[blur], (2, 2, 2, 2), mode="replicate"), k.expand(3, 1, 5, 5), groups=3)
        x = x.clone()
        x[blur] = xb
    x = x + torch.randn(x.shape, generator=gen) * u(0.0, 0.06, 1, 1, 1)
    greyscale = torch.rand(n, generator=gen) < 0.1
    x[greyscale] = x[greyscale].mean(dim=1, keepdim=True).expand(-1, 3, -1, -1)
    return x.clamp(0, 1)


def make_batch(bank: CropBank, idx: torch.Tensor, net: NetConfig, train: TrainConfig | None,
               gen: torch.Generator | None) -> tuple[torch.Tensor, DenseTargets]:
    """Network crops and targets for bank entries ``idx`` (no jitter/augmentation when train is None)."""
    jitter = train.box_jitter if train is not None else 0.0
    regions = _jittered_regions(bank.box_in_ctx[idx], net, jitter, gen)
    res = bank.images.shape[-1]
    edges = regions + 0.5
    grid_img = _grid(edges, net.crop_size, res, res)
    crops = F.grid_sample(bank.images[idx].float() / 255.0, grid_img, mode="bilinear", align_corners=False)
    grid_lab = _grid(edges, net.out_size, res, res)
    lab = torch.cat([bank.own[idx].float(), bank.part[idx].float(), bank.uv_local[idx].float()], dim=1)
    lab = F.grid_sample(lab, grid_lab, mode="nearest", align_corners=False)
    if train is not None and train.augment:
        crops = _augment(crops, gen)
    targets = DenseTargets(mask=lab[:, 0], part=lab[:, 1].round().long(), uv_local=lab[:, 2:4],
                           vehicle_type=bank.types[idx])
    return crops, targets


REAL_BACKGROUND = 10
"""Label of real-crop pixels known to be background (far outside the car's polygons)."""


@dataclass
class RealCropBank:
    """Context crops of real photos with merged part labels (partial supervision)."""

    images: torch.Tensor
    """(N, 3, R, R) uint8."""
    labels: torch.Tensor
    """(N, 1, R, R) uint8: 0 unknown, 1..9 merged class (real_parts.MERGED_CLASSES), 10 background."""
    box_in_ctx: torch.Tensor
    """(N, 4) float32 the car's box in context-crop pixel coordinates."""

    def __len__(self) -> int:
        return int(self.images.shape[0])


def background_ring(labels: np.ndarray, box_xyxy: np.ndarray, margin: float = 0.06, top_margin: float = 0.25
                    ) -> np.ndarray:
    """(H, W) bool: pixels safely outside the car, i.e. outside its polygon box grown by a margin.

    The top margin is larger because the roof, never annotated, rises above the highest polygon
    (the windscreen or the doors' window line)."""
    h, w = labels.shape
    x1, y1, x2, y2 = box_xyxy
    bw, bh = x2 - x1, y2 - y1
    inside = np.zeros((h, w), bool)
    r0, r1 = int(max(0, y1 - top_margin * bh)), int(min(h, np.ceil(y2 + margin * bh)))
    c0, c1 = int(max(0, x1 - margin * bw)), int(min(w, np.ceil(x2 + margin * bw)))
    inside[r0:r1, c0:c1] = True
    return ~inside


def build_real_bank(samples, net: NetConfig) -> RealCropBank:
    """Context crops (one car per photo) of :class:`training.real_parts.RealPartsImage` samples."""
    res = math.ceil(net.crop_size * CONTEXT / net.box_padding)
    images, labels, boxes = [], [], []
    for s in samples:
        lab = s.labels.copy()
        lab[background_ring(s.labels, s.box_xyxy)] = REAL_BACKGROUND
        region = square_boxes(s.box_xyxy[None], CONTEXT)
        rt = torch.from_numpy(region).float()
        img = torch.from_numpy(np.ascontiguousarray(s.image)).permute(2, 0, 1).float()
        images.append(roi_crop(img, rt, res).round().clamp(0, 255).to(torch.uint8)[0])
        # Beyond the photo's edge the crop is filled with 0, which reads as unknown, not background.
        labels.append(roi_crop_nearest(torch.from_numpy(lab.astype(np.float32))[None], rt, res)[0]
                      .round().to(torch.uint8))
        scale = res / (region[0, 2] - region[0, 0])
        boxes.append(torch.from_numpy(((s.box_xyxy - np.tile(region[0, :2], 2)) * scale).astype(np.float32)))
    if not images:
        raise ValueError("no real photo with labelled parts")
    return RealCropBank(images=torch.stack(images), labels=torch.stack(labels), box_in_ctx=torch.stack(boxes))


def make_real_batch(bank: RealCropBank, idx: torch.Tensor, net: NetConfig, train: TrainConfig | None,
                    gen: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Network crops (N, 3, S, S) and merged labels (N, M, M) int64 for real bank entries ``idx``."""
    jitter = train.box_jitter if train is not None else 0.0
    regions = _jittered_regions(bank.box_in_ctx[idx], net, jitter, gen)
    res = bank.images.shape[-1]
    edges = regions + 0.5
    crops = F.grid_sample(bank.images[idx].float() / 255.0, _grid(edges, net.crop_size, res, res), mode="bilinear",
                          align_corners=False)
    lab = F.grid_sample(bank.labels[idx].float(), _grid(edges, net.out_size, res, res), mode="nearest",
                        align_corners=False)
    if train is not None and train.augment:
        crops = _augment(crops, gen)
    return crops, lab[:, 0].round().long()
