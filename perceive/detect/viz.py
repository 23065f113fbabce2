"""Overlay drawing for looking at detections (RGB in, RGB out)."""

from __future__ import annotations

import cv2
import numpy as np

from core.types import Detection

COLORS_RGB = {"car": (0, 220, 0), "bus": (255, 160, 0), "truck": (255, 60, 200)}


def draw_detections(image_rgb: np.ndarray, dets: list[Detection], gt_boxes: np.ndarray | None = None,
                    tiles: np.ndarray | None = None) -> np.ndarray:
    """Copy of the image with detection boxes (colour by label, score written), optional ground
    truth (white, thin) and tile rectangles (grey)."""
    out = np.ascontiguousarray(image_rgb.copy())
    if tiles is not None:
        for x1, y1, x2, y2 in np.asarray(tiles, int):
            cv2.rectangle(out, (x1, y1), (x2 - 1, y2 - 1), (128, 128, 128), 1)
    if gt_boxes is not None:
        for b in np.asarray(gt_boxes).reshape(-1, 4):
            x1, y1, x2, y2 = (round(v) for v in b)
            cv2.rectangle(out, (x1, y1), (x2, y2), (255, 255, 255), 1)
    for d in dets:
        x1, y1, x2, y2 = (round(float(v)) for v in d.box_xyxy)
        c = COLORS_RGB.get(d.label, (255, 0, 0))
        cv2.rectangle(out, (x1, y1), (x2, y2), c, 2)
        cv2.putText(out, f"{d.label} {d.score:.2f}", (x1, max(10, y1 - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, c, 1,
                    cv2.LINE_AA)
    return out
