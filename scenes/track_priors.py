"""The tracker's prediction as the fitting's initial pose (tracking -> perception feedback).

Before a frame is fitted, every confirmed track is predicted to the frame's time and moved into the
predicted camera frame; its 3D box (the track's last fitted dimensions) is projected into the image,
and detections are matched to the projected boxes by IoU (Hungarian). A matched detection is fitted
with the track's pose as a :class:`perceive.fitting.fit.FitPrior`, so the fit starts from the track's
position and heading instead of a fresh PnP guess (which may come out turned by 180 degrees).

This lives in ``scenes`` because it joins ``tracking`` (the prediction) and ``perceive`` (the fit);
``perceive`` must not import ``tracking``.
"""

from __future__ import annotations

import numpy as np

from core.geometry import box_iou, invert_T
from core.types import CameraIntrinsics
from perceive.fitting.fit import FitPrior
from scenes.scene_math import gated_matches


def box_corners(dims_lwh: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a vehicle's 3D box in its own frame (origin at the bottom centre, x forward)."""
    L, W, H = (float(v) for v in dims_lwh)
    xs, ys, zs = np.meshgrid([-L / 2, L / 2], [-W / 2, W / 2], [0.0, H], indexing="ij")
    return np.stack([xs.ravel(), ys.ravel(), zs.ravel()], 1)


def projected_box(T_cam_from_vehicle: np.ndarray, dims_lwh: np.ndarray, cam: CameraIntrinsics
                  ) -> np.ndarray | None:
    """(4,) image box (x1, y1, x2, y2) of a posed 3D box, clipped to the image; None when the box is
    not wholly in front of the camera or falls outside the image."""
    P = box_corners(dims_lwh) @ T_cam_from_vehicle[:3, :3].T + T_cam_from_vehicle[:3, 3]
    if np.any(P[:, 2] < 0.3):
        return None
    u = cam.fx * P[:, 0] / P[:, 2] + cam.cx
    v = cam.fy * P[:, 1] / P[:, 2] + cam.cy
    b = np.array([max(u.min(), 0.0), max(v.min(), 0.0), min(u.max(), cam.width), min(v.max(), cam.height)])
    return b if b[2] > b[0] + 1 and b[3] > b[1] + 1 else None


def predicted_camera_pose(poses: list[np.ndarray]) -> np.ndarray | None:
    """The camera pose expected at the next frame: constant velocity from the last two poses (the
    ego-motion of the new frame is only known after its vehicles are masked out)."""
    if not poses:
        return None
    if len(poses) == 1:
        return np.asarray(poses[-1], np.float64)
    step = invert_T(poses[-2]) @ poses[-1]
    return poses[-1] @ step


def match_priors(pred_T_cam_from_vehicle: list[np.ndarray], dims_lwh: list[np.ndarray], sigmas_m: list[float],
                 det_boxes: list[np.ndarray], cam: CameraIntrinsics, min_iou: float = 0.3
                 ) -> list[FitPrior | None]:
    """One prior (or None) per detection: the predicted track whose projected box overlaps it most
    (one-to-one, IoU at least ``min_iou``)."""
    out: list[FitPrior | None] = [None] * len(det_boxes)
    boxes = [projected_box(T, d, cam) for T, d in zip(pred_T_cam_from_vehicle, dims_lwh)]
    tracks = [k for k, b in enumerate(boxes) if b is not None]
    if not tracks or not det_boxes:
        return out
    iou = box_iou(np.stack([boxes[k] for k in tracks]), np.asarray(det_boxes, np.float64))
    for r, c in gated_matches(-iou, iou >= min_iou):
        k = tracks[r]
        out[c] = FitPrior(T_cam_from_vehicle=np.asarray(pred_T_cam_from_vehicle[k], np.float64),
                          sigma_t_m=float(sigmas_m[k]))
    return out
