"""Contact sheet for a person to look at: per sample one row of RGB | parts | UV | depth."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from core.fsio import write_bytes_atomic


def part_colours() -> np.ndarray:
    """(19, 3) uint8 BGR: black background, 18 distinct part colours."""
    rng = np.random.default_rng(7)
    c = np.zeros((19, 3), np.uint8)
    hsv = np.stack([np.linspace(0, 179, 18, endpoint=False), np.full(18, 200), np.full(18, 230)], 1)
    c[1:] = cv2.cvtColor(hsv[rng.permutation(18)].astype(np.uint8)[None], cv2.COLOR_HSV2BGR)[0]
    return c


def panels(out: Path, stem: str) -> np.ndarray:
    rgb = cv2.imread(str(out / "image_2" / f"{stem}.png"))
    part = cv2.imread(str(out / "part" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
    d = np.load(out / "dense" / f"{stem}.npz")
    uv, depth = d["uv"], d["depth"]
    pc = part_colours()[part]
    uvi = np.zeros_like(rgb)
    ok = ~np.isnan(uv[..., 0])
    uvi[ok, 2] = (uv[ok, 0] * 255).astype(np.uint8)
    uvi[ok, 1] = (uv[ok, 1] * 255).astype(np.uint8)
    uvi[ok, 0] = 128
    dv = np.zeros(depth.shape, np.uint8)
    has = depth > 0
    dv[has] = np.clip(255 * (1 - np.log1p(depth[has]) / np.log1p(120.0)), 0, 255).astype(np.uint8)
    di = cv2.applyColorMap(dv, cv2.COLORMAP_TURBO)
    di[~has] = 0
    lab = json.loads((out / "labels" / f"{stem}.json").read_text())
    for v in lab["vehicles"]:
        x1, y1, x2, y2 = (round(c) for c in v["box2d_visible_xyxy"])
        cv2.rectangle(pc, (x1, y1), (x2, y2), (255, 255, 255), 1)
    return np.concatenate([rgb, pc, uvi, di], axis=1)


def contact_sheet(out_dir: str | Path, indices: list[int], max_width: int = 2400) -> Path:
    out = Path(out_dir)
    rows = [panels(out, f"{i:06d}") for i in indices]
    sheet = np.concatenate(rows, axis=0)
    if sheet.shape[1] > max_width:
        s = max_width / sheet.shape[1]
        sheet = cv2.resize(sheet, (max_width, int(sheet.shape[0] * s)), interpolation=cv2.INTER_AREA)
    _ok, buf = cv2.imencode(".png", sheet)
    path = out / "preview" / "contact_sheet.png"
    write_bytes_atomic(path, buf.tobytes())
    return path
