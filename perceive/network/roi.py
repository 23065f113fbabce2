"""RoIAlign-style crops in plain torch (torchvision cannot be installed beside CPU torch).

A box is padded to a square around its centre (the network sees the vehicle undistorted, with some
context) and resampled to ``size x size`` with bilinear ``grid_sample``; label maps use nearest
sampling so classes never blend.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def square_boxes(boxes_xyxy: np.ndarray, padding: float) -> np.ndarray:
    """(N, 4) boxes -> (N, 4) squares of side ``padding * max(w, h)`` with the same centres."""
    b = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    c = (b[:, :2] + b[:, 2:]) / 2.0
    half = padding * np.maximum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]) / 2.0
    half = np.maximum(half, 1.0)
    return np.concatenate([c - half[:, None], c + half[:, None]], axis=1)


def _grid(boxes: torch.Tensor, size: int, height: int, width: int) -> torch.Tensor:
    """Sampling grid (N, size, size, 2) in grid_sample's normalised coordinates.

    Output pixel (i, j) samples the image at the centre of its cell inside the box, so a box
    covering the whole image reproduces it exactly when sizes agree (pixel centres at integers).
    """
    n = boxes.shape[0]
    t = (torch.arange(size, dtype=boxes.dtype, device=boxes.device) + 0.5) / size
    x1, y1, x2, y2 = boxes[:, 0:1], boxes[:, 1:2], boxes[:, 2:3], boxes[:, 3:4]
    # Box corners are pixel edges; pixel centre c sits at c + 0.5 in edge coordinates.
    xs = x1 + (x2 - x1) * t[None, :]  # (N, size), edge coordinates
    ys = y1 + (y2 - y1) * t[None, :]
    gx = 2.0 * xs / width - 1.0
    gy = 2.0 * ys / height - 1.0
    grid = torch.stack([gx[:, None, :].expand(n, size, size), gy[:, :, None].expand(n, size, size)], dim=-1)
    return grid


def roi_crop(image: torch.Tensor, boxes_xyxy: torch.Tensor, size: int) -> torch.Tensor:
    """Bilinear crops of one (C, H, W) float image at (N, 4) square boxes -> (N, C, size, size).

    Box coordinates are in OpenCV pixel coordinates (pixel centres at integers); outside the image is 0.
    """
    c, h, w = image.shape
    edges = boxes_xyxy + 0.5
    grid = _grid(edges, size, h, w)
    return F.grid_sample(image[None].expand(len(boxes_xyxy), c, h, w), grid, mode="bilinear",
                         padding_mode="zeros", align_corners=False)


def roi_crop_nearest(label: torch.Tensor, boxes_xyxy: torch.Tensor, size: int, fill: float = 0.0) -> torch.Tensor:
    """Nearest-neighbour crops of a (C, H, W) label/float map -> (N, C, size, size); outside = ``fill``."""
    c, h, w = label.shape
    grid = _grid(boxes_xyxy + 0.5, size, h, w)
    src = label[None].expand(len(boxes_xyxy), c, h, w).float()
    if fill != 0.0:
        # grid_sample pads with zeros only: shift so the fill value maps to zero and back.
        return F.grid_sample(src - fill, grid, mode="nearest", padding_mode="zeros", align_corners=False) + fill
    return F.grid_sample(src, grid, mode="nearest", padding_mode="zeros", align_corners=False)
