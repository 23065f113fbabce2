"""Initial 3D position of a detected vehicle (paper §6.5, method C's prior).

The geometric estimate places the vehicle so that its type's mean height spans the dense mask's
vertical extent at the mask's lowest row (the ground contact), looking along the ray through the
mask's bottom centre. It needs no training, is exact for an unoccluded vehicle of the mean height,
and degrades gracefully with truncation (the mask, not the box, is used).
"""

from __future__ import annotations

import numpy as np

from core.types import CameraIntrinsics, DenseCorrespondence


def geometric_position(dense: DenseCorrespondence, cam: CameraIntrinsics, mean_height_m: float,
                       camera_height_m: float | None = None) -> np.ndarray | None:
    """(3,) camera-frame position of the vehicle-frame origin (bottom centre), or None without a mask.

    With ``camera_height_m`` the depth comes from the ground plane (the mask's bottom row is on the
    ground), otherwise from the apparent height of the mask.
    """
    if not dense.mask.any():
        return None
    centres = dense.cell_centres()
    vs = centres[..., 1][dense.mask]
    us = centres[..., 0][dense.mask]
    v_bottom, v_top = float(vs.max()), float(vs.min())
    u_mid = float(np.median(us))
    z = None
    if camera_height_m is not None and v_bottom - cam.cy > 2.0:
        z = cam.fy * camera_height_m / (v_bottom - cam.cy)
    if z is None:
        h_px = max(v_bottom - v_top, 1.0)
        z = cam.fy * mean_height_m / h_px
    # The bottom-centre of the box is about half a vehicle width behind the visible bottom edge; the
    # fit corrects the rest.
    x = (u_mid - cam.cx) / cam.fx * z
    y = (v_bottom - cam.cy) / cam.fy * z
    return np.array([x, y, z + 1.0])
