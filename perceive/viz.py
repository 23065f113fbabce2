"""Overlays for people to look at: boxes, instance masks, part colours and 3D boxes on the image."""

from __future__ import annotations

import colorsys

import cv2
import numpy as np

from perceive.camera import project
from perceive.fsio import atomic_path
from perceive.geometry import transform_points
from perceive.types import NUM_PART_CLASSES


def part_palette() -> np.ndarray:
    """(19, 3) uint8 RGB colours: 0 black, parts spread over hue."""
    pal = np.zeros((NUM_PART_CLASSES, 3), np.uint8)
    for k in range(1, NUM_PART_CLASSES):
        r, g, b = colorsys.hsv_to_rgb((k * 0.61803) % 1.0, 0.85, 1.0)
        pal[k] = (int(r * 255), int(g * 255), int(b * 255))
    return pal


def box3d_corners(dims_lwh: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a vehicle-frame box (bottom face first), origin at the bottom centre."""
    L, W, H = (float(v) for v in dims_lwh)
    x, y = L / 2, W / 2
    return np.array([[x, y, 0], [x, -y, 0], [-x, -y, 0], [-x, y, 0], [x, y, H], [x, -y, H], [-x, -y, H], [-x, y, H]])


def overlay(image: np.ndarray, dense, vehicles, cam, alpha: float = 0.55) -> np.ndarray:
    """RGB overlay: part colours where the dense masks are, 2D boxes, 3D boxes of the fits."""
    out = image.astype(np.float32).copy()
    pal = part_palette().astype(np.float32)
    h_img, w_img = image.shape[:2]
    for d in dense:
        cells = d.image_cells(h_img, w_img)
        if cells is None:
            continue
        rs, cs, rows, cols = cells
        parts = d.part[rows[:, None], cols[None, :]]
        m = parts > 0
        region = out[rs, cs]
        region[m] = (1 - alpha) * region[m] + alpha * pal[parts[m]]
    out = np.clip(out, 0, 255).astype(np.uint8)
    for tv in vehicles:
        f = tv.fit
        b = f.detection.box_xyxy.astype(int)
        cv2.rectangle(out, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), (255, 255, 255), 1)
        corners = transform_points(f.T_cam_from_vehicle, box3d_corners(f.dimensions_lwh))
        if np.all(corners[:, 2] > 0.1):
            uv, _ = project(cam, corners)
            pts = np.round(uv).astype(int)
            for a, c in [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6),
                         (3, 7)]:
                colour = (255, 60, 60) if (a, c) in [(0, 1), (4, 5), (0, 4), (1, 5)] else (60, 255, 60)
                cv2.line(out, tuple(pts[a]), tuple(pts[c]), colour, 1, cv2.LINE_AA)
        label = f"{f.vehicle_type} {np.linalg.norm(f.T_cam_from_vehicle[:3, 3]):.1f}m"
        cv2.putText(out, label, (int(b[0]), max(10, int(b[1]) - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1,
                    cv2.LINE_AA)
    return out


def write_png(path, rgb: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.tobytes())
