"""Joint pose and shape optimisation: E = lc Ec + ls Es + lr Er (paper eq. 3-6), plus priors.

* Ec: Huber-robust dense reprojection of the 2D/3D correspondences, residuals in units of 2% of the
  box diagonal.
* Es: part-level silhouette; squared difference of the observed part map (one-hot) and the soft
  part image of the posed mesh (:mod:`perceive.fitting.soft_raster`), on the cells that are neither
  outside the image nor covered by another vehicle. Scaled by 3, which makes a 2%-of-diagonal shift
  cost about 1 for a typical vehicle.
* Er: smoothness, ``sum_i ||L M0(v_i) - L M(v_i)||^2`` with the uniform Laplacian L (the paper's
  "geometric gradient"), relative to ``sum ||L M0||^2`` (PCA shapes are smooth, so this is a weak
  guard against extreme coefficients; the type prior is the main shape prior).
* Type prior: Mahalanobis distance of s to the predicted type's mean, and optional ground-plane and
  external (tracking) pose priors.

The paper alternates a rigid 6-DoF step and a shape step (Bouaziz et al. 2013); each step here is a
few L-BFGS iterations in float64. Rotation is parametrised as a left increment exp([w]x) R0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import torch

from core.types import NUM_PART_CLASSES, EnergyTerms, GroundPlane
from perceive.fitting.config import FitConfig
from perceive.fitting.soft_raster import soft_part_image


@dataclass(frozen=True)
class ShapeSpace:
    """The deformable model as torch-ready arrays (built once per model)."""

    mean: torch.Tensor
    """(V, 3) float64 mean vertices."""
    basis: torch.Tensor
    """(r, V, 3) float64 directions scaled by their standard deviations (so s is in sigmas)."""
    faces: torch.Tensor
    """(F, 3) int64."""
    face_class: torch.Tensor
    """(F,) int64 part class 1..18."""
    lap_basis: torch.Tensor
    """(r, V, 3) float64 L applied to each scaled direction."""
    lap_norm: float
    """sum ||L M0||^2 (normalises Er)."""
    box_index: np.ndarray
    """(Vb,) int64 vertices of the 3D box (door mirrors excluded): the model's length, width, height."""
    hull_index: np.ndarray
    """(Vh,) int64 box vertices on the convex hull of the mean shape or of any shape +-2 sigma along one
    component: the only vertices that can be extreme in a projection (the 2D-box term)."""

    @staticmethod
    def from_model(model) -> ShapeSpace:
        b = model.basis
        mean = np.asarray(b.mean_vertices, np.float64)
        dirs = np.asarray(b.directions, np.float64) * np.asarray(b.stds, np.float64)[:, None, None]
        faces = np.asarray(model.template.mesh.faces, np.int64)
        V = len(mean)
        i = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2], faces[:, 1], faces[:, 2], faces[:, 0]])
        j = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0], faces[:, 0], faces[:, 1], faces[:, 2]])
        A = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(V, V)).tocsr()
        A.data[:] = 1.0
        deg = np.asarray(A.sum(1)).ravel()
        L = sp.eye(V) - sp.diags(1.0 / np.maximum(deg, 1)) @ A
        lap_basis = np.stack([L @ d for d in dirs]) if len(dirs) else np.zeros((0, V, 3))
        lap_norm = float(((L @ mean) ** 2).sum())
        box_index = np.flatnonzero(np.asarray(model.template.box_vertex_mask, bool)).astype(np.int64)
        return ShapeSpace(mean=torch.from_numpy(mean), basis=torch.from_numpy(dirs),
                          faces=torch.from_numpy(faces),
                          face_class=torch.from_numpy(np.asarray(model.template.mesh.face_part, np.int64) + 1),
                          lap_basis=torch.from_numpy(lap_basis), lap_norm=max(lap_norm, 1e-12),
                          box_index=box_index, hull_index=_hull_vertices(mean, dirs, box_index))

    def vertices(self, s: torch.Tensor) -> torch.Tensor:
        return self.mean + torch.einsum("r,rvd->vd", s, self.basis)


@dataclass(frozen=True)
class FitProblem:
    """Everything the energy needs about one vehicle in one image."""

    K: np.ndarray
    """(3, 3) intrinsics."""
    pixels: np.ndarray
    """(N, 2) correspondence pixels."""
    A0: np.ndarray
    """(N, 3) correspondence points on the mean shape (vehicle frame)."""
    Ad: np.ndarray
    """(N, 3, r) their change per shape coefficient."""
    region: np.ndarray
    """(4,) image region of the silhouette grid (x1, y1, x2, y2)."""
    target_parts: np.ndarray
    """(h, w) observed part classes 0..18 on the grid."""
    valid: np.ndarray
    """(h, w) bool cells that count in Es."""
    box_diag: float
    """Detection box diagonal, pixels."""
    type_mean: np.ndarray
    """(r,) prior mean coefficients."""
    type_std: np.ndarray
    """(r,) prior standard deviations."""
    ground: GroundPlane | None = None
    """Ground plane in the camera frame (n, d) with n . X + d = 0 and n pointing up, or None."""
    prior_T: np.ndarray | None = None
    """(4, 4) external pose prior camera <- vehicle (tracking), or None."""
    prior_sigma_t: float = 1.0
    """Std of the external position prior, metres."""
    ground_sigma_m: float = 0.1
    """Std of the vehicle's bottom centre from the ground plane, metres: the plane's own error grows
    with distance (a degree of pitch is 0.5 m at 30 m), so the fit sets it per vehicle."""
    size_mean: np.ndarray | None = None
    """(3,) metric size prior: mean length, width, height (metres), or None for no size prior."""
    size_std: np.ndarray | None = None
    """(3,) its standard deviations, metres."""
    box_xyxy: np.ndarray | None = None
    """(4,) the vehicle's tight 2D box (x1, y1, x2, y2) for the box-consistency term, or None."""
    box_weights: np.ndarray | None = None
    """(4,) reliability of its left, top, right, bottom edge (0: truncated or untrusted)."""


def _hull_vertices(mean: np.ndarray, dirs: np.ndarray, box_index: np.ndarray) -> np.ndarray:
    from scipy.spatial import ConvexHull

    # The leading components change the outline most; the others move the hull by millimetres.
    keep = set()
    shapes = [mean] + [mean + sign * 2.0 * d for d in dirs[:3] for sign in (-1.0, 1.0)]
    for v in shapes:
        keep.update(box_index[ConvexHull(v[box_index]).vertices].tolist())
    return np.array(sorted(keep), np.int64)


def dimensions_of(vertices: torch.Tensor, box_index: np.ndarray) -> torch.Tensor:
    """(3,) length, width, height of the box of (V, 3) vertices (differentiable; the extreme vertices
    carry the gradient)."""
    v = vertices[torch.from_numpy(box_index)]
    return v.max(0).values - v.min(0).values


def _so3_exp(w: torch.Tensor) -> torch.Tensor:
    theta = torch.sqrt((w * w).sum() + 1e-18)
    k = w / theta
    Kx = torch.zeros(3, 3, dtype=w.dtype)
    Kx = Kx.index_put((torch.tensor([0, 0, 1, 1, 2, 2]), torch.tensor([1, 2, 0, 2, 0, 1])),
                      torch.stack([-k[2], k[1], k[2], -k[0], -k[1], k[0]]))
    return torch.eye(3, dtype=w.dtype) + torch.sin(theta) * Kx + (1 - torch.cos(theta)) * (Kx @ Kx)


class Energy:
    """E(w, t, s) for one problem; terms are returned separately for reporting."""

    def __init__(self, problem: FitProblem, space: ShapeSpace, cfg: FitConfig):
        self.p = problem
        self.space = space
        self.cfg = cfg
        self.K = torch.from_numpy(problem.K.astype(np.float64))
        self.px = torch.from_numpy(problem.pixels.astype(np.float64))
        self.A0 = torch.from_numpy(problem.A0.astype(np.float64))
        self.Ad = torch.from_numpy(problem.Ad.astype(np.float64))
        parts, valid = problem.target_parts, problem.valid
        step = max(1, parts.shape[0] // cfg.silhouette_grid)
        fine_h, fine_w = parts.shape
        parts, valid = parts[step // 2::step, step // 2::step], valid[step // 2::step, step // 2::step]
        h, w = parts.shape
        self.h, self.w = h, w
        onehot = np.zeros((h * w, NUM_PART_CLASSES))
        onehot[np.arange(h * w), parts.ravel().astype(np.int64)] = 1.0
        self.target = torch.from_numpy(onehot)
        self.valid = torch.from_numpy(valid.ravel())
        self.n_valid = max(int(problem.valid.sum()), 1)
        self.ec_scale = 0.02 * problem.box_diag
        x1, y1, x2, y2 = (float(v) for v in problem.region)
        # Coarse cell i samples fine cell step*i + step//2; map coordinates put that sample at i + 0.5.
        self.map_scale = torch.tensor([fine_w / (x2 - x1) / step, fine_h / (y2 - y1) / step], dtype=torch.float64)
        self.map_origin = torch.tensor([x1, y1], dtype=torch.float64)
        self.map_offset = 0.5 - (step // 2 + 0.5) / step
        self.type_mean = torch.from_numpy(problem.type_mean.astype(np.float64))
        self.type_std = torch.from_numpy(np.maximum(problem.type_std, 1e-3).astype(np.float64))
        self.front = None  # faces facing the camera, chosen at the start of each step

    def _project(self, Xc: torch.Tensor) -> torch.Tensor:
        z = Xc[:, 2].clamp(min=1e-3)
        return torch.stack([self.K[0, 0] * Xc[:, 0] / z + self.K[0, 2], self.K[1, 1] * Xc[:, 1] / z + self.K[1, 2]], 1)

    def choose_front_faces(self, R: torch.Tensor, t: torch.Tensor, s: torch.Tensor) -> None:
        with torch.no_grad():
            V = self.space.vertices(s) @ R.T + t
            tri = V[self.space.faces]
            n = torch.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=1)
            # Keep faces whose outward normal points towards the camera (the camera is at the origin).
            self.front = torch.nonzero((n * tri.mean(1)).sum(1) < 0).ravel()

    def terms(self, R: torch.Tensor, t: torch.Tensor, s: torch.Tensor) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        X = self.A0 + torch.einsum("ndr,r->nd", self.Ad, s)
        res = (self._project(X @ R.T + t) - self.px) / self.ec_scale
        r = torch.sqrt((res * res).sum(1) + 1e-12)
        dlt = cfg.huber_delta
        ec = torch.where(r <= dlt, 0.5 * r * r, dlt * (r - 0.5 * dlt)).mean()
        out = {"Ec": ec}
        if cfg.lambda_s > 0:
            V = self.space.vertices(s) @ R.T + t
            faces = self.space.faces[self.front]
            tri = V[faces]
            px = self._project(tri.reshape(-1, 3)).reshape(-1, 3, 2)
            tri_map = (px - self.map_origin) * self.map_scale + self.map_offset
            img = soft_part_image(tri_map, tri[:, :, 2].mean(1), self.space.face_class[self.front],
                                  NUM_PART_CLASSES, self.h, self.w, cfg.sigma_px, cfg.gamma)
            diff = ((img - self.target) ** 2).sum(1)
            out["Es"] = 3.0 * diff[self.valid].sum() / self.n_valid
        else:
            out["Es"] = torch.zeros((), dtype=torch.float64)
        if len(s):
            lap = torch.einsum("r,rvd->vd", s, self.space.lap_basis)
            out["Er"] = (lap * lap).sum() / self.space.lap_norm
            out["Etype"] = (((s - self.type_mean) / self.type_std) ** 2).mean()
        else:
            out["Er"] = out["Etype"] = torch.zeros((), dtype=torch.float64)
        eg = torch.zeros((), dtype=torch.float64)
        if self.p.ground is not None:
            n = torch.from_numpy(np.asarray(self.p.ground[0], np.float64))
            d = float(self.p.ground[1])
            eg = ((n @ t + d) / self.p.ground_sigma_m) ** 2 + (1.0 - (R[:, 2] @ n)) / 0.002
        if self.p.prior_T is not None:
            pt = torch.from_numpy(self.p.prior_T[:3, 3].astype(np.float64))
            eg = eg + (((t - pt) / self.p.prior_sigma_t) ** 2).sum()
        out["Eprior"] = eg
        esize = torch.zeros((), dtype=torch.float64)
        if self.p.size_mean is not None and cfg.lambda_size > 0:
            dims = dimensions_of(self.space.vertices(s), self.space.box_index)
            z = (dims - torch.from_numpy(np.asarray(self.p.size_mean, np.float64))) / torch.from_numpy(
                np.asarray(self.p.size_std, np.float64))
            esize = (z * z).sum()
        out["Esize"] = esize
        out["E"] = (cfg.lambda_c * out["Ec"] + cfg.lambda_s * out["Es"] + cfg.lambda_r * out["Er"]
                    + cfg.lambda_type * out["Etype"] + cfg.ground_weight * eg + cfg.lambda_size * esize)
        return out


def _lbfgs(params: list[torch.Tensor], closure, iters: int) -> None:
    opt = torch.optim.LBFGS(params, lr=1.0, max_iter=iters, max_eval=int(iters * 1.5) + 1, history_size=10,
                            line_search_fn="strong_wolfe",
                            tolerance_grad=1e-9, tolerance_change=1e-12)

    def step():
        opt.zero_grad()
        e = closure()
        e.backward()
        return e

    opt.step(step)


def optimize(problem: FitProblem, space: ShapeSpace, cfg: FitConfig, R0: np.ndarray, t0: np.ndarray,
             s0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, EnergyTerms]:
    """Alternate rigid and shape steps from (R0, t0, s0); returns (R, t, s, the final energy terms)."""
    energy = Energy(problem, space, cfg)
    R_base = torch.from_numpy(np.asarray(R0, np.float64))
    w = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    t = torch.tensor(np.asarray(t0, np.float64), requires_grad=True)
    s = torch.tensor(np.asarray(s0, np.float64), requires_grad=True)

    def rot():
        return _so3_exp(w) @ R_base

    for _ in range(cfg.alternations):
        energy.choose_front_faces(rot().detach(), t.detach(), s.detach())
        _lbfgs([w, t], lambda: energy.terms(rot(), t, s.detach())["E"], cfg.lbfgs_iters)
        if len(s0):
            energy.choose_front_faces(rot().detach(), t.detach(), s.detach())
            _lbfgs([s], lambda: energy.terms(rot().detach(), t.detach(), s)["E"], cfg.lbfgs_iters)
    with torch.no_grad():
        R = rot()
        final = energy_terms({k: float(v) for k, v in energy.terms(R, t, s).items()})
    return R.numpy(), t.detach().numpy(), s.detach().numpy(), final


def energy_terms(terms: dict[str, float]) -> EnergyTerms:
    """The typed record of :meth:`Energy.terms`' values (by their names there)."""
    return EnergyTerms(ec=terms["Ec"], es=terms["Es"], er=terms["Er"], etype=terms["Etype"], eprior=terms["Eprior"],
                       esize=terms["Esize"], e=terms["E"])


def evaluate_terms(problem: FitProblem, space: ShapeSpace, cfg: FitConfig, R: np.ndarray, t: np.ndarray,
                   s: np.ndarray) -> EnergyTerms:
    """The energy terms at a given pose and shape (for reporting)."""
    energy = Energy(problem, space, cfg)
    Rt, tt, st = (torch.from_numpy(np.asarray(a, np.float64)) for a in (R, t, s))
    energy.choose_front_faces(Rt, tt, st)
    with torch.no_grad():
        return energy_terms({k: float(v) for k, v in energy.terms(Rt, tt, st).items()})
