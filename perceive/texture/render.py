"""Unlit re-rendering of a textured vehicle from any viewpoint (for the debug figure and the
novel-view metrics): exact triangle-id rasterisation, then the atlas sampled at each pixel's UV."""

from __future__ import annotations

import numpy as np

from core.geometry import make_T
from core.types import CameraIntrinsics, VehicleMesh
from perceive.texture.visible import bilinear


def render_atlas(mesh: VehicleMesh, T_cam_from_vehicle: np.ndarray, cam: CameraIntrinsics, atlas: np.ndarray,
                 background: int = 255) -> tuple[np.ndarray, np.ndarray]:
    """((H, W, 3) uint8 image, (H, W) bool vehicle mask) of ``mesh`` textured with ``atlas``."""
    from perceive.render.scene import RenderVehicle, SceneGeometry

    geo = SceneGeometry(cam, [RenderVehicle(mesh, T_cam_from_vehicle)])
    hits = geo.hits(geo.rasterize())
    lab = geo.labels(hits)
    m = lab.instance > 0
    img = np.full((cam.height, cam.width, 3), background, np.uint8)
    uv = lab.uv[m].astype(np.float64)
    S = atlas.shape[0]
    img[m] = np.clip(np.round(bilinear(atlas, uv[:, 0] * S - 0.5, uv[:, 1] * S - 0.5)), 0, 255).astype(np.uint8)
    return img, m


def orbit_pose(mesh: VehicleMesh, azimuth_deg: float, elevation_deg: float = 15.0, distance_m: float | None = None
               ) -> np.ndarray:
    """T_cam_from_vehicle of a camera looking at the vehicle's box centre from ``azimuth_deg``
    (0 = in front of the car, 90 = on its left), ``elevation_deg`` above the horizon."""
    v = np.asarray(mesh.vertices, np.float64)
    lo, hi = v.min(0), v.max(0)
    ctr = (lo + hi) / 2
    d = distance_m or 1.6 * float(np.linalg.norm(hi - lo))
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    eye = ctr + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    z = ctr - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_v_from_c = np.stack([x, y, z], axis=1)  # camera axes in the vehicle frame
    T_v_from_c = make_T(R_v_from_c, eye)
    return np.linalg.inv(T_v_from_c)


def orbit_camera(size: int = 256, hfov_deg: float = 40.0) -> CameraIntrinsics:
    f = size / (2 * np.tan(np.radians(hfov_deg) / 2))
    return CameraIntrinsics(fx=f, fy=f, cx=(size - 1) / 2, cy=(size - 1) / 2, width=size, height=size)
