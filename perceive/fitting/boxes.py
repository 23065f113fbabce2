"""Tight 2D boxes from the dense head's instance mask and part layout, how much each edge can be
trusted, and the amodal box of a fitted vehicle.

A detector box (SSD) is often loose or offset by a few pixels (on the shared KITTI frames the
matched boxes' median IoU with their labels is about 0.75), and the box's bottom edge is what fixes a
vehicle's depth on the road plane. The dense head's instance mask follows the vehicle more closely,
so each edge of the reported box is the mask's where the mask is confident:

- the vehicle is the connected component of the mask (8-connected cells) that covers most of the
  detector box; blobs of other vehicles or of the background elsewhere in the square region are not
  part of it, and a component holding too small a share of the mask cells inside the detector box
  (a mask split in two) or filling too little of its own box (ragged, hollow) is not trusted at all;
- its extent is the outer side of its outermost cells (a cell is on when its centre is on the
  vehicle, so the edge lies half a cell beyond that centre, on average);
- the part layout bounds the bottom and top edges: a vehicle stands on its wheels and bumpers, so
  component cells far below the lowest wheel, chassis or bumper cell (the road, a shadow the mask
  took in) do not move the bottom edge down, and its roof and windows are its top, so cells far
  above them (background the mask took in) do not move the top edge up;
- an edge is the mask's only within a margin of the detector's edge (a mask edge farther away is an
  occluder or a mask error), and never where the detector box touches the image border: there the
  vehicle is truncated, the border stays the edge and carries no weight in the fit's box term.

The amodal box (:func:`amodal_box`) is the full extent of the vehicle, also beyond the image border:
the box of the fitted mesh's projection. The fit is driven by the visible parts only (truncated
edges weigh nothing), and the part layout of the template then says how far the car continues: a
visible front half with its wheel and door tells where the rear must be.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.camera import project
from core.geometry import transform_points
from core.types import PART_NAMES, CameraIntrinsics, DenseCorrespondence, VehicleFit

GROUND_PARTS: tuple[str, ...] = ("front_face", "rear_face", "chassis", "wheel_front_left", "wheel_front_right",
                                 "wheel_rear_left", "wheel_rear_right")
"""Parts whose lowest pixel is the vehicle's lowest (bumpers, sills, wheels)."""
GROUND_PART_IDS = np.array([PART_NAMES.index(p) + 1 for p in GROUND_PARTS], np.uint8)
"""Their ids in per-pixel part maps (0 is background)."""
TOP_PARTS: tuple[str, ...] = ("roof", "front_windshield", "rear_windshield", "left_doors", "right_doors")
"""Parts whose highest pixel is the vehicle's highest (the roof, the windows; side windows belong to
the doors)."""
TOP_PART_IDS = np.array([PART_NAMES.index(p) + 1 for p in TOP_PARTS], np.uint8)
"""Their ids in per-pixel part maps."""


@dataclass(frozen=True)
class TightBoxConfig:
    """When a mask's box replaces the detector's box."""

    min_component_frac: float = 0.85
    """The vehicle's component must hold this share of the mask cells inside the detector box."""
    min_fill: float = 0.35
    """... and fill this share of its own box (a ragged or hollow mask is not trusted)."""
    max_edge_shift_frac: float = 0.25
    """A mask edge farther than this fraction of the detector box's size (width for left/right,
    height for top/bottom) from the detector's edge is not trusted: the detector's edge is kept. On the
    shared KITTI frames 0.1 kept the detector's bottom edge on most far cars, whose boxes are 3-5 px
    (10-25%) too short; 0.25-0.4 measured the same."""
    shadow_frac: float = 0.1
    """Component cells more than this fraction of its height below its lowest wheel, chassis or bumper
    cell do not move the bottom edge (road or shadow), nor those as far above its highest roof or
    window cell the top edge."""
    border_px: float = 2.0
    """A detector edge, or a trusted mask edge, this close to the image border is a truncated edge."""
    min_cells: int = 20
    """Masks with fewer cells are not trusted at all."""


@dataclass(frozen=True)
class TightBox:
    """The reported box of one vehicle and the reliability of its edges."""

    box_xyxy: np.ndarray
    """(4,) float64 (x1, y1, x2, y2), image pixels."""
    from_mask: np.ndarray
    """(4,) bool: the edge (left, top, right, bottom) is the mask's."""
    truncated: np.ndarray
    """(4,) bool: the edge is at the image border (the vehicle continues outside)."""

    def edge_weights(self, mask_weight: float = 1.0, detector_weight: float = 0.3) -> np.ndarray:
        """(4,) weight of each edge in a box-consistency term: 0 at truncated edges."""
        w = np.where(self.from_mask, mask_weight, detector_weight)
        return np.where(self.truncated, 0.0, w).astype(np.float64)


def vehicle_component(mask: np.ndarray, det_cells: np.ndarray, cfg: TightBoxConfig = TightBoxConfig()
                      ) -> np.ndarray | None:
    """(h, w) bool: the 8-connected component of ``mask`` that covers most of the detector box
    ``det_cells`` (x1, y1, x2, y2 in cell units of the map); None when no component is trusted."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(np.asarray(mask, np.uint8), connectivity=8)
    if n < 2:
        return None
    h, w = labels.shape
    c0, r0, c1, r1 = np.clip(np.round(det_cells).astype(int), 0, [w, h, w, h])
    inside = np.bincount(labels[r0:r1, c0:c1].ravel(), minlength=n)
    inside[0] = 0
    k = int(np.argmax(inside))
    fill = stats[k, cv2.CC_STAT_AREA] / float(stats[k, cv2.CC_STAT_WIDTH] * stats[k, cv2.CC_STAT_HEIGHT])
    if inside[k] == 0 or inside[k] < cfg.min_component_frac * inside.sum() or fill < cfg.min_fill:
        return None
    return labels == k


def component_extent(component: np.ndarray, part: np.ndarray, cfg: TightBoxConfig = TightBoxConfig()
                     ) -> np.ndarray:
    """(4,) float64 (left, top, right, bottom) outer cell edges of a non-empty component, in cell
    units, with the bottom edge bounded by its lowest wheel, chassis or bumper cell and the top edge by
    its highest roof or window cell (``part``: the (h, w) part map)."""
    rows, cols = np.flatnonzero(component.any(axis=1)), np.flatnonzero(component.any(axis=0))
    ext = np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], np.float64)
    height = ext[3] - ext[1]
    ground_rows = np.flatnonzero((component & np.isin(part, GROUND_PART_IDS)).any(axis=1))
    if len(ground_rows) and ext[3] - (ground_rows[-1] + 1) > cfg.shadow_frac * height:
        ext[3] = float(ground_rows[-1] + 1)
    top_rows = np.flatnonzero((component & np.isin(part, TOP_PART_IDS)).any(axis=1))
    if len(top_rows) and top_rows[0] - ext[1] > cfg.shadow_frac * height:
        ext[1] = float(top_rows[0])
    return ext


def tight_box(dense: DenseCorrespondence, image_size_wh: tuple[int, int],
              cfg: TightBoxConfig = TightBoxConfig()) -> TightBox:
    """The mask-based box of a dense result where its mask is confident, edge by edge, in an image of
    ``image_size_wh`` (width, height) pixels (the rules in the module docstring)."""
    det = np.asarray(dense.detection.box_xyxy, np.float64)
    size = np.asarray(image_size_wh, np.float64)
    truncated = _at_border(det, size, cfg.border_px)
    none = np.zeros(4, bool)
    mask = np.asarray(dense.mask, bool)
    if int(mask.sum()) < cfg.min_cells:
        return TightBox(det, none, truncated)
    x1, y1, x2, y2 = (float(v) for v in dense.box_xyxy)
    h, w = mask.shape
    cell = np.array([(x2 - x1) / w, (y2 - y1) / h] * 2)
    origin = np.array([x1, y1, x1, y1])
    component = vehicle_component(mask, (det - origin) / cell, cfg)
    if component is None:
        return TightBox(det, none, truncated)
    mbox = origin + component_extent(component, np.asarray(dense.part), cfg) * cell
    dw, dh = det[2] - det[0], det[3] - det[1]
    trusted = np.abs(mbox - det) <= cfg.max_edge_shift_frac * np.array([dw, dh, dw, dh])
    # A mask that runs into the border cuts the vehicle there even where the detector stopped short.
    cut = trusted & _at_border(mbox, size, cfg.border_px)
    truncated |= cut
    from_mask = trusted & ~truncated
    box = np.where(from_mask, mbox, det)
    box = np.where(cut, np.clip(mbox, 0, np.array([size[0] - 1, size[1] - 1] * 2)), box)  # the border itself
    if box[2] - box[0] < 1.0 or box[3] - box[1] < 1.0:
        return TightBox(det, none, truncated)
    return TightBox(box, from_mask, truncated)


def _at_border(box: np.ndarray, size_wh: np.ndarray, border_px: float) -> np.ndarray:
    """(4,) bool: each edge of ``box`` is within ``border_px`` of (or beyond) the image border."""
    return np.array([box[0] <= border_px, box[1] <= border_px,
                     box[2] >= size_wh[0] - 1 - border_px, box[3] >= size_wh[1] - 1 - border_px])


def amodal_box(fit: VehicleFit, cam: CameraIntrinsics) -> np.ndarray | None:
    """(4,) float64 (x1, y1, x2, y2) box of the fitted mesh's projection, image pixels, not clipped to
    the image (x1 < 0 for a car cut by the left border); None when part of the mesh is behind the
    camera (no finite box)."""
    uv, z = project(cam, transform_points(fit.T_cam_from_vehicle, np.asarray(fit.mesh.vertices, np.float64)))
    if not np.all(z > 1e-3):
        return None
    return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])


def truncation(amodal_xyxy: np.ndarray, image_size_wh: tuple[int, int]) -> float:
    """Share of an amodal box's area outside an image of ``image_size_wh`` (width, height) pixels:
    0 for a box inside the image, 1 for one wholly outside (KITTI's ``truncated``, by area)."""
    b = np.asarray(amodal_xyxy, np.float64)
    area = (b[2] - b[0]) * (b[3] - b[1])
    if not np.all(np.isfinite(b)) or area <= 0.0:
        raise ValueError(f"amodal box {b} has no finite positive area")
    w, h = image_size_wh
    inside = max(min(b[2], w - 1) - max(b[0], 0.0), 0.0) * max(min(b[3], h - 1) - max(b[1], 0.0), 0.0)
    return float(np.clip(1.0 - inside / area, 0.0, 1.0))
