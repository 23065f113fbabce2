"""Overlays for people to look at: boxes, instance masks, part colours and 3D boxes on the image, with a
legend of the colours."""

from __future__ import annotations

import colorsys

import cv2
import numpy as np

from core.camera import project
from core.fsio import atomic_path
from core.geometry import transform_points
from core.types import NUM_PART_CLASSES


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


BOX_2D = (255, 255, 255)
"""Colour of the detector's 2D box."""
BOX_3D_FRONT = (255, 60, 60)
"""Colour of the fitted 3D box's front face edges (where the vehicle points)."""
BOX_3D = (60, 255, 60)
"""Colour of the other 3D box edges."""
LABEL = (255, 255, 0)
"""Colour of the per-vehicle label: predicted type and distance from the camera."""
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_SCALE = 0.4
# Edges of box3d_corners: bottom face, top face, uprights; the first four are the front (x = +L/2).
_FRONT_EDGES = ((0, 1), (4, 5), (0, 4), (1, 5))
_EDGES = _FRONT_EDGES + ((1, 2), (2, 3), (3, 0), (5, 6), (6, 7), (7, 4), (2, 6), (3, 7))


def overlay(image: np.ndarray, dense, vehicles, cam, alpha: float = 0.55, legend: bool = False) -> np.ndarray:
    """RGB overlay: part colours where the dense masks are, 2D boxes, 3D boxes of the fits, one label per
    vehicle placed where it overlaps no other label, and (``legend``) a strip below the image that says
    what each colour means. The result is taller than ``image`` by the legend strip."""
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
    texts, boxes = [], []
    for tv in vehicles:
        f = tv.fit
        b = f.detection.box_xyxy.astype(int)
        cv2.rectangle(out, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), BOX_2D, 1)
        corners = transform_points(f.T_cam_from_vehicle, box3d_corners(f.dimensions_lwh))
        if np.all(corners[:, 2] > 0.1):
            uv, _ = project(cam, corners)
            pts = np.round(uv).astype(int)
            for a, c in _EDGES:
                cv2.line(out, tuple(pts[a]), tuple(pts[c]), BOX_3D_FRONT if (a, c) in _FRONT_EDGES else BOX_3D, 1,
                         cv2.LINE_AA)
        texts.append(f"{f.vehicle_type} {np.linalg.norm(f.T_cam_from_vehicle[:3, 3]):.1f}m")
        boxes.append(b)
    sizes = [cv2.getTextSize(t, _FONT, _SCALE, 1)[0] for t in texts]
    for t, (x1, y1, x2, y2) in zip(texts, place_labels(boxes, sizes, w_img, h_img)):
        cv2.rectangle(out, (x1, y1), (x2, y2), (0, 0, 0), -1)
        cv2.putText(out, t, (x1 + 1, y2 - 2), _FONT, _SCALE, LABEL, 1, cv2.LINE_AA)
    return np.vstack([out, legend_strip(w_img)]) if legend else out


def place_labels(boxes, sizes, width: int, height: int) -> list[tuple[int, int, int, int]]:
    """A rectangle (x1, y1, x2, y2), pixels, for each label of text size (w, h) near its vehicle's box.

    Nearer (taller) boxes are placed first; each label goes to the first spot, tried outwards from just
    above its box (then stepping up and down by a line), that stays in the image and overlaps no label
    placed before; where there is none it takes the spot with the least overlap, so distant cars
    bunched near the horizon get readable labels."""
    order = sorted(range(len(boxes)), key=lambda i: -(float(boxes[i][3]) - float(boxes[i][1])))
    placed: list[tuple[int, int, int, int]] = []
    result: list[tuple[int, int, int, int] | None] = [None] * len(boxes)

    def overlap(r):
        return sum(max(0, min(r[2], q[2]) - max(r[0], q[0])) * max(0, min(r[3], q[3]) - max(r[1], q[1]))
                   for q in placed)

    for i in order:
        bx1, by1 = int(boxes[i][0]), int(boxes[i][1])
        tw, th = sizes[i]
        w, h = tw + 2, th + 5
        x = int(np.clip(bx1, 0, max(0, width - w)))
        best = None
        for k in range(40):
            step = (k + 1) // 2 * (1 if k % 2 else -1)  # 0, +1, -1, +2, -2, ... lines from above the box
            y = by1 - h - 1 + step * h
            y = int(np.clip(y, 0, max(0, height - h)))
            r = (x, y, x + w, y + h)
            cost = overlap(r)
            if best is None or cost < best[0]:
                best = (cost, r)
            if cost == 0:
                break
        result[i] = best[1]
        placed.append(best[1])
    return result  # type: ignore[return-value]


def legend_strip(width: int) -> np.ndarray:
    """(H, width, 3) uint8 strip: what the box and label colours mean, then a swatch per part."""
    from core.types import PART_NAMES

    items = [(BOX_2D, "2D detection"), (BOX_3D_FRONT, "3D box, front"), (BOX_3D, "3D box"),
             (LABEL, "type, distance")]
    pal = part_palette()
    items += [(tuple(int(c) for c in pal[k + 1]), name.replace("_", " ")) for k, name in enumerate(PART_NAMES)]
    line_h, pad, sw = 14, 4, 10
    cells = [(colour, text, cv2.getTextSize(text, _FONT, _SCALE, 1)[0][0] + sw + 3 * pad) for colour, text in items]
    rows, row, used = [], [], 0
    for c in cells:
        if row and used + c[2] > width:
            rows.append(row)
            row, used = [], 0
        row.append(c)
        used += c[2]
    rows.append(row)
    strip = np.full((len(rows) * line_h + 2 * pad, width, 3), 30, np.uint8)
    for r, row in enumerate(rows):
        x, y = pad, pad + r * line_h
        for colour, text, cw in row:
            cv2.rectangle(strip, (x, y + 2), (x + sw, y + 2 + sw), colour, -1)
            cv2.putText(strip, text, (x + sw + pad, y + sw + 1), _FONT, _SCALE, (230, 230, 230), 1, cv2.LINE_AA)
            x += cw
    return strip


def write_png(path, rgb: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.tobytes())
