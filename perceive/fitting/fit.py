"""Fit pose and shape of the vehicles of one image from their dense correspondences."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from core.geometry import make_T
from core.types import (
    CameraIntrinsics,
    DenseCorrespondence,
    FitDiagnostics,
    GroundPlane,
    SurfaceSamples,
    VehicleFit,
    YawChoice,
)
from perceive.fitting import lm
from perceive.fitting.boxes import TightBox, tight_box
from perceive.fitting.config import FitConfig
from perceive.fitting.correspondences import from_dense, surface_samples
from perceive.fitting.init_pose import pnp_init
from perceive.fitting.optimize import FitProblem, ShapeSpace, optimize
from perceive.fitting.size_priors import SizePrior, size_prior_from_probs
from perceive.fitting.surface import SurfaceLookup


@dataclass(frozen=True)
class FitPrior:
    """An external pose prior for one vehicle (from tracking: the track's predicted pose)."""

    T_cam_from_vehicle: np.ndarray
    """(4, 4) predicted pose, camera frame."""
    sigma_t_m: float = 1.0
    """Std of the predicted position, metres."""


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
        tri = self._mean[self._faces]
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self._face_normals = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)

    def _points(self, faces: np.ndarray, bary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) points on the mean shape and (N, 3, r) their derivative by the coefficients."""
        idx = self._faces[faces]  # (N, 3)
        A0 = np.einsum("nk,nkd->nd", bary, self._mean[idx])
        Ad = np.einsum("nk,rnkd->ndr", bary, self._dirs[:, idx]) if len(self._dirs) else np.zeros((len(faces), 3, 0))
        return A0, Ad

    def fit(self, dense: DenseCorrespondence, cam: CameraIntrinsics, ignore: np.ndarray | None = None,
            ground: GroundPlane | None = None, prior: FitPrior | None = None,
            cfg: FitConfig | None = None) -> VehicleFit | None:
        """Fit one vehicle; None when its correspondences cannot support a pose."""
        cfg = cfg or self.cfg
        corr = from_dense(dense, self.lookup, cfg.max_correspondences)
        if len(corr) < cfg.min_correspondences:
            return None
        vtype = dense.vehicle_type
        ti = self.model.type_index(vtype)
        if cfg.use_type_prior:
            s0 = np.asarray(self.model.basis.type_mean_coeffs[ti], np.float64)
            sd = np.asarray(self.model.basis.type_std_coeffs[ti], np.float64)
        else:
            s0, sd = np.zeros(self.model.num_components), np.ones(self.model.num_components)
        A0, Ad = self._points(corr.faces, corr.bary)
        X0 = A0 + Ad @ s0
        b = dense.detection.box_xyxy.astype(np.float64)
        diag = float(np.hypot(b[2] - b[0], b[3] - b[1]))
        tb = tight_box(dense, (cam.width, cam.height)) if cfg.tight_boxes else None
        size = self._size_prior(dense, cfg)
        position = dense.position_cam if cfg.use_position else None
        if prior is not None and position is None:
            position = prior.T_cam_from_vehicle[:3, 3]
        init = pnp_init(X0, corr.pixels, cam, diag, cfg.ransac_reproj_frac, cfg.ransac_iters, position,
                        prior_T=None if prior is None or not cfg.use_prior_pose else prior.T_cam_from_vehicle,
                        prior_margin=cfg.prior_margin)
        if init is None:
            return None
        R, t, s = init.R, init.t, s0
        diag_fit = FitDiagnostics(pnp_median_px=init.median_px, inlier_ratio=float(init.inliers.mean()))
        if cfg.optimize:
            centres = dense.cell_centres()
            valid = ((centres[..., 0] >= -0.5) & (centres[..., 0] <= cam.width - 0.5)
                     & (centres[..., 1] >= -0.5) & (centres[..., 1] <= cam.height - 0.5))
            if ignore is not None:
                valid &= ~ignore

            def problem_on(sel: np.ndarray, light: bool = False) -> FitProblem:
                return FitProblem(K=cam.K, pixels=corr.pixels[sel], A0=A0[sel], Ad=Ad[sel],
                                  region=dense.box_xyxy.astype(np.float64), target_parts=dense.part, valid=valid,
                                  box_diag=diag, type_mean=s0, type_std=sd, ground=ground,
                                  prior_T=None if prior is None else prior.T_cam_from_vehicle,
                                  prior_sigma_t=1.0 if prior is None else prior.sigma_t_m,
                                  ground_sigma_m=float(np.hypot(cfg.ground_sigma_m,
                                                                cfg.ground_pitch_sigma_rad * max(init.t[2], 0.0))),
                                  size_mean=None if size is None or light else size.mean_lwh,
                                  size_std=None if size is None or light else size.std_lwh,
                                  box_xyxy=None if tb is None or light else tb.box_xyxy,
                                  box_weights=None if tb is None else box_edge_weights(tb, ignore, dense))

            keep = init.inliers if init.inliers.sum() >= cfg.min_correspondences else np.ones(len(corr), bool)
            # A track's pose prior already says which way the vehicle faces; without one, noisy part
            # maps can flip or turn PnP, so the turned poses compete.
            # ... unless PnP already explains nearly every correspondence with a consistent layout.
            clear = (init.inliers.mean() >= cfg.hypothesis_skip_inliers
                     and self._backfacing(corr.faces, X0, init.R, init.t) <= 0.05)
            if cfg.yaw_hypotheses and prior is None and not clear:
                R, t, s, keep, yaw = self._best_hypothesis(corr, A0, Ad, problem_on, cfg, R, t, s0, ground, diag, cam)
                diag_fit = dataclasses.replace(diag_fit, yaw=yaw)
            problem = problem_on(keep)
            R, t, s, final = lm.solve(problem, self.space, cfg, R, t, s, tolerance=1e-6)
            diag_fit = dataclasses.replace(diag_fit, lm=final,
                                           layout_inconsistency=self._backfacing(corr.faces, A0 + Ad @ s, R, t))
            if cfg.use_silhouette and cfg.alternations > 0:
                R, t, s, energy = optimize(problem, self.space, cfg, R, t, s)
                diag_fit = dataclasses.replace(diag_fit, silhouette=energy)
        vertices = self.model.vertices(s.astype(np.float32))
        samples = self._samples(corr, keep if cfg.optimize else init.inliers, vertices, cfg)
        detection = dense.detection
        if tb is not None:
            detection = dataclasses.replace(detection, box_xyxy=tb.box_xyxy.astype(np.float32))
        dims = self.model.dimensions(vertices)
        confidence = fit_confidence(float(dense.detection.score), diag_fit, init.median_px, diag,
                                    box_iou=projected_box_iou(vertices, R, t, cam, tb.box_xyxy if tb is not None else b),
                                    size_z2=None if size is None else size.mahalanobis2(dims), cfg=cfg)
        return VehicleFit(T_cam_from_vehicle=make_T(R, t), shape_coeffs=s.astype(np.float32),
                          dimensions_lwh=dims, vehicle_type=vtype,
                          mesh=self.model.mesh(s.astype(np.float32)), confidence=confidence,
                          residuals=diag_fit, detection=detection, samples=samples)

    def _samples(self, corr, used: np.ndarray, vertices: np.ndarray, cfg: FitConfig) -> SurfaceSamples | None:
        """``cfg.evidence_points`` of the correspondences the fit was solved on, for the track-level refit."""
        if cfg.evidence_points <= 0 or not used.any():
            return None
        return surface_samples(corr, used, vertices, self._faces, cfg.evidence_points)

    def _size_prior(self, dense: DenseCorrespondence, cfg: FitConfig) -> SizePrior | None:
        if cfg.size_source is None:
            return None
        return size_prior_from_probs(dense.type_probs, cfg.size_source, self.model)

    def _backfacing(self, faces: np.ndarray, X: np.ndarray, R: np.ndarray, t: np.ndarray) -> float:
        """Share of correspondences whose surface point faces away from the camera under pose (R, t):
        a panel can only be seen from its own side (a front bumper only from the front half)."""
        n = self._face_normals[faces] @ R.T
        return float(np.mean(np.einsum("nd,nd->n", n, X @ R.T + t) > 0.0))

    def _best_hypothesis(self, corr, A0, Ad, problem_on, cfg: FitConfig, R0, t0, s0, ground, diag, cam):
        """The best of the PnP pose and its turns by 180 and +-90 degrees about the vehicle's up axis,
        each refined by a few Levenberg-Marquardt iterations on a fixed subsample of correspondences and
        scored by its energy plus ``lambda_layout`` times its part-layout inconsistency. Returns the
        chosen (R, t, s), the correspondences to refine it on (those within 3 RANSAC thresholds of its
        pose) and diagnostics."""
        n = len(corr)
        sub = np.ones(n, bool)
        if n > cfg.hypothesis_points:
            sub = np.zeros(n, bool)
            sub[np.random.default_rng(1).choice(n, cfg.hypothesis_points, replace=False)] = True
        # Each turn is refined on the correspondences and the ground alone (cheap), then scored by
        # the full energy (with the size prior and the box term) at its refined pose.
        sub_problem, full_problem = problem_on(sub, light=True), problem_on(sub)
        R0 = np.asarray(R0, np.float64)
        if ground is not None:
            R0 = _level(R0, np.asarray(ground[0], np.float64))
        best = None
        scores = []
        for k, ang in enumerate((0.0, np.pi, 0.5 * np.pi, -0.5 * np.pi)):
            Rk = R0 @ _rot_z(ang)
            # Rigid only (the shape follows in the full solve of the winner): a quarter of the cost.
            Rh, th, sh, _ = lm.solve(sub_problem, self.space, cfg, Rk, t0, s0, optimize_shape=False,
                                       iterations=cfg.hypothesis_iterations, tolerance=1e-3)
            if not np.all(np.isfinite(th)) or th[2] <= 0:
                scores.append(np.inf)
                continue
            layout = self._backfacing(corr.faces[sub], A0[sub] + Ad[sub] @ sh, Rh, th)
            score = lm.energy(full_problem, self.space, cfg, Rh, th, sh) + cfg.lambda_layout * layout
            if k > 0:
                # A turn must beat PnP's own pose clearly: on real part maps near-ties are noise.
                score += cfg.hypothesis_margin
            scores.append(score)
            if best is None or score < best[0]:
                best = (score, k, Rh, th, sh)
        if best is None:
            return R0, t0, s0, np.ones(n, bool), YawChoice(turn=-1)
        _, k, R, t, s = best
        X = A0 + Ad @ s
        Xc = X @ R.T + t
        z = np.maximum(Xc[:, 2], 1e-6)
        uv = np.stack([cam.fx * Xc[:, 0] / z + cam.cx, cam.fy * Xc[:, 1] / z + cam.cy], 1)
        keep = np.linalg.norm(uv - corr.pixels, axis=1) <= 3.0 * max(1.0, cfg.ransac_reproj_frac * diag)
        if keep.sum() < cfg.min_correspondences:
            keep = np.ones(n, bool)
        finite = [v for v in scores if np.isfinite(v)]
        ranked = sorted(finite)
        margin = float(ranked[1] - ranked[0]) if len(ranked) > 1 else 0.0
        return R, t, s, keep, YawChoice(turn=k, margin=margin)

    def fit_frame(self, denses: list[DenseCorrespondence], cam: CameraIntrinsics,
                  ground: GroundPlane | None = None,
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


def _rot_z(a: float) -> np.ndarray:
    c, s_ = np.cos(a), np.sin(a)
    return np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])


def _level(R: np.ndarray, up: np.ndarray) -> np.ndarray:
    """R turned by the smallest rotation that takes its up axis (column 2) onto ``up``: a vehicle
    standing on the ground, heading kept."""
    z = R[:, 2]
    v = np.cross(z, up)
    c = float(np.clip(z @ up, -1.0, 1.0))
    sn = float(np.linalg.norm(v))
    if sn < 1e-9:
        return R if c > 0 else R @ np.diag([1.0, -1.0, -1.0])
    k = v / sn
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    Rm = np.eye(3) + sn * Kx + (1 - c) * (Kx @ Kx)
    return Rm @ R


def box_edge_weights(tb: TightBox, ignore: np.ndarray | None, dense: DenseCorrespondence) -> np.ndarray:
    """(4,) weight of each tight-box edge in the box term: 0 at truncated edges, lower for detector
    edges, and 0 where another vehicle's mask covers the cells just outside the edge (the vehicle is
    occluded there, so its projection may extend beyond the box)."""
    w = tb.edge_weights()
    if ignore is None or not ignore.any():
        return w
    x1, y1, x2, y2 = (float(v) for v in dense.box_xyxy)
    h, wd = ignore.shape
    col = np.clip(((tb.box_xyxy[[0, 2]] - x1) / max(x2 - x1, 1e-9) * wd).astype(int), 0, wd - 1)
    row = np.clip(((tb.box_xyxy[[1, 3]] - y1) / max(y2 - y1, 1e-9) * h).astype(int), 0, h - 1)
    r0, r1, c0, c1 = row[0], row[1], col[0], col[1]
    strips = [ignore[r0:r1 + 1, max(c0 - 2, 0):c0 + 1], ignore[max(r0 - 2, 0):r0 + 1, c0:c1 + 1],
              ignore[r0:r1 + 1, c1:c1 + 3], ignore[r1:r1 + 3, c0:c1 + 1]]
    occluded = np.array([st.size > 0 and st.mean() > 0.2 for st in strips])
    return np.where(occluded, 0.0, w)


def projected_box_iou(vertices: np.ndarray, R: np.ndarray, t: np.ndarray, cam: CameraIntrinsics,
                      box_xyxy: np.ndarray) -> float:
    """IoU of the 2D box of the posed mesh's projection (clipped to the image) with ``box_xyxy``."""
    Xc = np.asarray(vertices, np.float64) @ R.T + t
    Xc = Xc[Xc[:, 2] > 1e-3]
    if len(Xc) == 0:
        return 0.0
    u = cam.fx * Xc[:, 0] / Xc[:, 2] + cam.cx
    v = cam.fy * Xc[:, 1] / Xc[:, 2] + cam.cy
    p = np.array([np.clip(u.min(), 0, cam.width), np.clip(v.min(), 0, cam.height),
                  np.clip(u.max(), 0, cam.width), np.clip(v.max(), 0, cam.height)])
    b = np.asarray(box_xyxy, np.float64)
    iw = max(0.0, min(p[2], b[2]) - max(p[0], b[0]))
    ih = max(0.0, min(p[3], b[3]) - max(p[1], b[1]))
    inter = iw * ih
    union = (p[2] - p[0]) * (p[3] - p[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def fit_confidence(det_score: float, terms: FitDiagnostics, pnp_median_px: float, diag: float,
                   box_iou: float, size_z2: float | None, cfg: FitConfig) -> float:
    """Confidence in [0, 1] that ranks vehicles for AP: the detector's score times the fit's quality,
    i.e. how well the correspondences are explained (Ec, inlier share), how well the projected model
    fills the tight box, and how close its size is to real vehicles'."""
    ec = terms.ec if terms.ec is not None else 0.5 * (pnp_median_px / (0.02 * diag)) ** 2
    quality = np.exp(-0.5 * ec) * (0.5 + 0.5 * terms.inlier_ratio)
    quality *= 0.2 + 0.8 * box_iou
    if size_z2 is not None:
        quality *= np.exp(-0.25 * size_z2)
    if cfg.score_mode == "detector":
        return float(np.clip(det_score, 0, 1))
    if cfg.score_mode == "legacy":
        fit_quality = float(np.exp(-ec))
        return float(np.clip(det_score * (0.5 + 0.5 * terms.inlier_ratio) * (0.3 + 0.7 * fit_quality), 0, 1))
    return float(np.clip(np.sqrt(max(det_score, 0.0)) * quality, 0, 1))
