"""Inference of the dense head on one image: boxes in, DenseCorrespondence results out."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from core.errors import InputError
from core.types import DenseCorrespondence, Detection
from perceive.network.decode import decode
from perceive.network.roi import roi_crop, square_boxes
from perceive.network.uvcoding import chart_rects
from perceive.network.weights import load_weights

DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "data" / "dense_v5.pt"
"""Weights shipped with the package: `permo train --preset ssd-mbv2` on `permo synth images` data and the Car
Parts photos (dense_v5.meta.json names every source). dense_v4.pt (the ImageNet Lite0 encoder) and dense_v3.pt
(the synthetic-only scratch head) stay for comparison and for the README tables measured with them."""


class DenseHead:
    """Loaded network + template chart rectangles; ``predict`` runs one batched forward per image.
    ``template_mesh``: the vehicle model's template mesh (its UV charts decode the network's UV)."""

    def __init__(self, weights: str | Path | None, device: str, template_mesh):
        path = Path(weights) if weights is not None else DEFAULT_WEIGHTS
        if weights is None and not path.is_file():
            raise InputError(f"no default dense-network weights at {path}; train some with `permo train` and pass "
                             "--weights RUN/model.pt")
        self.model, self.meta = load_weights(path)
        self.device = torch.device(device)
        # channels_last: the pretrained encoder's depthwise convolutions are faster in that layout on CPU.
        self.memory_format = (torch.channels_last if self.model.cfg.encoder != "scratch"
                              else torch.contiguous_format)
        self.model.to(self.device, memory_format=self.memory_format).eval()
        self.rects = chart_rects(template_mesh)
        self.path = path

    def predict(self, image_rgb: np.ndarray, detections: list[Detection], batch: int = 32) -> list[DenseCorrespondence]:
        if not detections:
            return []
        cfg = self.model.cfg
        boxes = np.stack([d.box_xyxy for d in detections]).astype(np.float64)
        regions = square_boxes(boxes, cfg.box_padding)
        img = torch.from_numpy(np.array(image_rgb, dtype=np.float32)).permute(2, 0, 1).div_(255.0)
        out = []
        with torch.no_grad():
            for start in range(0, len(detections), batch):
                sl = slice(start, start + batch)
                crops = roi_crop(img, torch.from_numpy(regions[sl]).float(), cfg.crop_size)
                raw = self.model(crops.to(self.device).contiguous(memory_format=self.memory_format))
                raw = type(raw)(**{k: v.cpu() for k, v in raw.__dict__.items()})
                out.extend(decode(raw, detections[sl], regions[sl], self.rects))
        return out
