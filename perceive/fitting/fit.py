"""Fit pose and shape of the vehicles of one image from their dense correspondences."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perceive.fitting import lm
from perceive.fitting.config import FitConfig
from perceive.fitting.correspondences import from_dense
from perceive.fitting.init_pose import pnp_init
from perceive.fitting.optimize import FitProblem, ShapeSpace, optimize
from perceive.fitting.surface import SurfaceLookup
from perceive.geometry import make_T
from perceive.types import CameraIntrinsics, DenseCorrespondence, VehicleFit


@dataclass(frozen=True)
class FitPrior:
    """An external pose prior for one vehicle (from tracking: the track's predicted pose)."""

    T_cam_from_vehicle: np.ndarray
    """(4, 4) predicted pose, camera frame."""
    sigma_t_m: float = 1.0
    """Std of the predicted position, metres."""


def ground_plane_in_camera(camera_height_m: float, pitch_rad: float = 0.0) -> tuple[np.ndarray, float]:
    """Ground plane (n, d), n . X + d = 0 in the camera frame, for a camera ``camera_height_m`` above
    flat ground and pitched down by ``pitch_rad`` (n points up, i.e. towards camera -y).

    Same convention as :func:`ground_plane_from_pose` of ``static_camera_pose(h, pitch)``: a camera
    pitched down sees the up normal tilted towards it (negative z). (Before, the z sign was flipped,
    so a pitched camera's ground prior tilted the wrong way.)"""
    from perceive.fitting.ground import ground_plane

    # Points on the ground satisfy n . X = -h, since the camera centre is h above the plane.
    return ground_plane(camera_height_m, pitch_rad)


def ground_plane_from_pose(T_world_from_cam: np.ndarray, ground_z: float = 0.0) -> tuple[np.ndarray, float]:
    """Ground plane (n, d) in the camera frame of the world plane z = ground_z (n points up)."""
    R, t = T_world_from_cam[:3, :3], T_world_from_cam[:3, 3]
    # z_w = e_z . (R X_c + t) = ground_z  <=>  (R^T e_z) . X_c + (t_z - ground_z) = 0
    return R[2, :].copy(), float(t[2] - ground_z)


class Fitter:
    """Per-model state (surface lookup, torch shape space); :meth:`fit_frame` is the entry point."""

    def __init__(self, model, cfg: FitConfig = FitConfig()):
        self.model = model
        self.cfg = cfg
        self.lookup = SurfaceLookup(model.template.mesh)
        self.space = ShapeSpace.from_model(model)
        b = model.basis
        self._mean = np.asarray(b.mean_vertices, np.float64)
        self._dirs = np.asarray(b.directions, np.float64) * np.asarray(b.stds, np.float64)[:, None, None]
        self._faces = np.asarray(model.template.mesh.faces, np.int64)

    def _points(self, faces: np.ndarray, bary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) points on the mean shape and (N, 3, r) their derivative by the coefficients."""
        idx = self._faces[faces]  # (N, 3)
        A0 = np.einsum("nk,nkd->nd", bary, self._mean[idx])
        Ad = np.einsum("nk,rnkd->ndr", bary, self._dirs[:, idx]) if len(self._dirs) else np.zeros((len(faces), 3, 0))
        return A0, Ad

    def fit(self, dense: DenseCorrespondence, cam: CameraIntrinsics, ignore: np.ndarray | None = None,
            ground: tuple[np.ndarray, float] | None = None, prior: FitPrior | None = None,
            cfg: FitConfig | None = None) -> VehicleFit | None:
        """Fit one vehicle; None when its correspondences cannot support a pose."""
        cfg = cfg or self.cfg
        corr = from_dense(dense, self.lookup, cfg.max_correspondences)
        if len(corr) < cfg.min_correspondences:
            return None
        vtype = dense.vehicle_type
        r = self.model.num_components
        ti = self.model.type_index(vtype)
        if cfg.use_type_prior:
            s0 = np.asarray(self.model.basis.type_mean_coeffs[ti], np.float64)
            sd = np.asarray(self.model.basis.type_std_coeffs[ti], np.float64)
        else:
            s0, sd = np.zeros(r), np.ones(r)
        A0, Ad = self._points(corr.faces, corr.bary)
        X0 = A0 + Ad @ s0
        b = dense.detection.box_xyxy.astype(np.float64)
        diag = float(np.hypot(b[2] - b[0], b[3] - b[1]))
        position = dense.position_cam if cfg.use_position else None
        if prior is not None and position is None:
            position = prior.T_cam_from_vehicle[:3, 3]
        init = pnp_init(X0, corr.pixels, cam, diag, cfg.ransac_reproj_frac, cfg.ransac_iters, position,
                        prior_T=None if prior is None or not cfg.use_prior_pose else prior.T_cam_from_vehicle,
                        prior_margin=cfg.prior_margin)
        if init is None:
            return None
        R, t, s = init.R, init.t, s0
        terms: dict[str, float] = {"pnp_median_px": init.median_px, "inlier_ratio": float(init.inliers.mean())}
        if cfg.optimize:
            h, w = dense.mask.shape
            centres = dense.cell_centres()
            valid = ((centres[..., 0] >= -0.5) & (centres[..., 0] <= cam.width - 0.5)
                     & (centres[..., 1] >= -0.5) & (centres[..., 1] <= cam.height - 0.5))
            if ignore is not None:
                valid &= ~ignore
            keep = init.inliers if init.inliers.sum() >= cfg.min_correspondences else np.ones(len(corr), bool)
            problem = FitProblem(K=cam.K, pixels=corr.pixels[keep], A0=A0[keep], Ad=Ad[keep],
                                 region=dense.box_xyxy.astype(np.float64), target_parts=dense.part, valid=valid,
                                 box_diag=diag, type_mean=s0, type_std=sd, ground=ground,
                                 prior_T=None if prior is None else prior.T_cam_from_vehicle,
                                 prior_sigma_t=1.0 if prior is None else prior.sigma_t_m)
            R, t, s, final = lm.solve(problem, self.space, cfg, R, t, s0)
            terms.update(final)
            if cfg.use_silhouette and cfg.alternations > 0:
                R, t, s, final = optimize(problem, self.space, cfg, R, t, s)
                terms.update(final)
        vertices = self.model.vertices(s.astype(np.float32))
        score = float(dense.detection.score)
        fit_quality = float(np.exp(-terms.get("Ec", 0.5 * (init.median_px / (0.02 * diag)) ** 2)))
        confidence = float(np.clip(score * (0.5 + 0.5 * terms["inlier_ratio"]) * (0.3 + 0.7 * fit_quality), 0, 1))
        return VehicleFit(T_cam_from_vehicle=make_T(R, t), shape_coeffs=s.astype(np.float32),
                          dimensions_lwh=self.model.dimensions(vertices), vehicle_type=vtype,
                          mesh=self.model.mesh(s.astype(np.float32)), confidence=confidence,
                          residuals=terms, detection=dense.detection)

    def fit_frame(self, denses: list[DenseCorrespondence], cam: CameraIntrinsics,
                  ground: tuple[np.ndarray, float] | None = None,
                  priors: list[FitPrior | None] | None = None) -> list[VehicleFit | None]:
        """Fit every vehicle of an image; cells another vehicle's mask claims are ignored in Es."""
        ignores = occlusion_masks(denses)
        priors = priors or [None] * len(denses)
        return [self.fit(d, cam, ignores[i], ground, priors[i]) for i, d in enumerate(denses)]


def occlusion_masks(denses: list[DenseCorrespondence]) -> list[np.ndarray]:
    """Per vehicle, the (h, w) cells of its grid covered by another vehicle's mask and not its own."""
    out = []
    for i, d in enumerate(denses):
        ign = np.zeros(d.mask.shape, bool)
        centres = d.cell_centres()
        for j, o in enumerate(denses):
            if j == i:
                continue
            x1, y1, x2, y2 = (float(v) for v in o.box_xyxy)
            hh, ww = o.mask.shape
            col = np.floor((centres[..., 0] - x1) / (x2 - x1) * ww).astype(np.int64)
            row = np.floor((centres[..., 1] - y1) / (y2 - y1) * hh).astype(np.int64)
            inside = (col >= 0) & (col < ww) & (row >= 0) & (row < hh)
            hit = np.zeros_like(inside)
            hit[inside] = o.mask[row[inside], col[inside]]
            ign |= hit & ~d.mask
        out.append(ign)
    return out
