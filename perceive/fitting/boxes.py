"""Tight 2D boxes from instance masks, and how much each edge can be trusted.

A detector box (SSD) is often loose: IoU 0.40-0.49 with the labelled box of a car it found. The
dense head's instance mask follows the car much more closely, so where the mask is confident the
reported box is the box of the mask. Confident means: the mask is one solid blob (its largest
connected component holds nearly all of it and fills a good share of its own box) and it agrees with
the detector about where the car is (each mask edge within a margin of the detector's edge). An edge
where the detector box touches the image border is truncated: the car continues outside, so the
detector's edge (the border) is kept there and that edge carries no weight in the fit's box term.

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
from core.types import CameraIntrinsics, DenseCorrespondence, VehicleFit


@dataclass(frozen=True)
class TightBoxConfig:
    """When a mask's box replaces the detector's box."""

    min_component_frac: float = 0.85
    """The largest connected component must hold this share of the mask's cells."""
    min_fill: float = 0.35
    """... and fill this share of its own box (a ragged or hollow mask is not trusted)."""
    max_edge_shift_frac: float = 0.1
    """A mask edge farther than this fraction of the detector box's size (width for left/right,
    height for top/bottom) from the detector's edge is not trusted: the detector's edge is kept."""
    border_px: float = 2.0
    """A detector edge this close to the image border is a truncated edge."""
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


def tight_box(dense: DenseCorrespondence, image_size_wh: tuple[int, int],
              cfg: TightBoxConfig = TightBoxConfig()) -> TightBox:
    """The mask-based box of a dense result where its mask is confident, edge by edge, in an image of
    ``image_size_wh`` (width, height) pixels."""
    det = np.asarray(dense.detection.box_xyxy, np.float64)
    size = np.asarray(image_size_wh, np.float64)
    truncated = np.array([det[0] <= cfg.border_px, det[1] <= cfg.border_px,
                          det[2] >= size[0] - 1 - cfg.border_px, det[3] >= size[1] - 1 - cfg.border_px])
    none = np.zeros(4, bool)
    mask = np.asarray(dense.mask, bool)
    if int(mask.sum()) < cfg.min_cells:
        return TightBox(det, none, truncated)
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n < 2:
        return TightBox(det, none, truncated)
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    area = int(stats[k, cv2.CC_STAT_AREA])
    c0, r0 = int(stats[k, cv2.CC_STAT_LEFT]), int(stats[k, cv2.CC_STAT_TOP])
    cw, rh = int(stats[k, cv2.CC_STAT_WIDTH]), int(stats[k, cv2.CC_STAT_HEIGHT])
    if area < cfg.min_component_frac * mask.sum() or area < cfg.min_fill * cw * rh:
        return TightBox(det, none, truncated)
    # A cell is on when its centre is on the vehicle, so the edge lies at the outer side of the
    # last cell that is on (half a cell beyond its centre, on average).
    x1, y1, x2, y2 = (float(v) for v in dense.box_xyxy)
    h, w = mask.shape
    sx, sy = (x2 - x1) / w, (y2 - y1) / h
    mbox = np.array([x1 + c0 * sx, y1 + r0 * sy, x1 + (c0 + cw) * sx, y1 + (r0 + rh) * sy])
    mbox = np.clip(mbox, [0, 0, 0, 0], [size[0] - 1, size[1] - 1, size[0] - 1, size[1] - 1])
    dw, dh = det[2] - det[0], det[3] - det[1]
    tol = cfg.max_edge_shift_frac * np.array([dw, dh, dw, dh])
    from_mask = (np.abs(mbox - det) <= tol) & ~truncated
    box = np.where(from_mask, mbox, det)
    if box[2] - box[0] < 1.0 or box[3] - box[1] < 1.0:
        return TightBox(det, none, truncated)
    return TightBox(box, from_mask, truncated)


def amodal_box(fit: VehicleFit, cam: CameraIntrinsics) -> np.ndarray | None:
    """(4,) float64 (x1, y1, x2, y2) box of the fitted mesh's projection, image pixels, not clipped to
    the image (x1 < 0 for a car cut by the left border); None when part of the mesh is behind the
    camera (no finite box)."""
    uv, z = project(cam, transform_points(fit.T_cam_from_vehicle, np.asarray(fit.mesh.vertices, np.float64)))
    if not np.all(z > 1e-3):
        return None
    return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
