"""Robust Levenberg-Marquardt on the correspondence terms: Ec, Er, the type prior and pose priors.

Ec, Er and the priors are sums of squares with simple analytic Jacobians, so pose and shape are
first solved jointly by a small Levenberg-Marquardt loop (Huber by iteratively reweighted least
squares). The torch alternation with the silhouette term (:mod:`perceive.fitting.optimize`) then
starts from a pose that already explains the correspondences, which is where its soft rasteriser
gives useful gradients.

The cost is the weighted energy of :class:`perceive.fitting.optimize.Energy` without Es:
``lc Ec + lr Er + lt Etype (+ ground, external priors)``. Er and the type prior are quadratic in
the coefficients, so they enter the normal equations as constant matrices.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from perceive.fitting.config import FitConfig
from perceive.fitting.optimize import FitProblem, ShapeSpace


def _skew(v: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 3, 3) cross-product matrices."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], 1), np.stack([v[:, 2], z, -v[:, 0]], 1),
                     np.stack([-v[:, 1], v[:, 0], z], 1)], 1)


class _Problem:
    def __init__(self, p: FitProblem, space: ShapeSpace, cfg: FitConfig, optimise_shape: bool):
        self.p, self.cfg = p, cfg
        self.n = len(p.pixels)
        self.r = p.Ad.shape[2] if optimise_shape else 0
        self.scale = 0.02 * p.box_diag
        self.wc = cfg.lambda_c / self.n
        lap = space.lap_basis.numpy().reshape(space.lap_basis.shape[0], -1)  # (r, 3V)
        self.H_shape = np.zeros((self.r, self.r))
        if self.r:
            # lr * ||L D s||^2 / ||L M0||^2 + lt * mean(((s - mu) / sd)^2), as 0.5 s^T H s - b^T s + c.
            self.H_shape = 2.0 * cfg.lambda_r * (lap @ lap.T) / space.lap_norm
            self.sd = np.maximum(p.type_std, 1e-3)
            self.H_shape += 2.0 * cfg.lambda_type / self.r * np.diag(1.0 / self.sd ** 2)
            self.b_shape = 2.0 * cfg.lambda_type / self.r * p.type_mean / self.sd ** 2

    def shape_cost(self, s: np.ndarray) -> float:
        if not self.r:
            return 0.0
        mu = self.p.type_mean
        quad = 0.5 * s @ self.H_shape @ s - self.b_shape @ s
        return float(quad + self.cfg.lambda_type / self.r * np.sum((mu / self.sd) ** 2))

    def evaluate(self, R, t, s, jac: bool):
        """Cost, and (with jac) the IRLS-weighted Gauss-Newton system (H, g) in (w, t, s)."""
        p, K = self.p, self.p.K
        X = p.A0 + p.Ad @ s
        RX = X @ R.T
        Xc = RX + t
        z = np.maximum(Xc[:, 2], 1e-3)
        uv = np.stack([K[0, 0] * Xc[:, 0] / z + K[0, 2], K[1, 1] * Xc[:, 1] / z + K[1, 2]], 1)
        e = (uv - p.pixels) / self.scale  # (N, 2)
        rn = np.sqrt((e * e).sum(1))
        d = self.cfg.huber_delta
        hub = np.where(rn <= d, 0.5 * rn * rn, d * (rn - 0.5 * d))
        self.last_ec = float(hub.mean())
        cost = self.wc * hub.sum() + self.shape_cost(s)
        ground = p.ground
        if ground is not None:
            nrm, dd = ground
            gw = self.cfg.ground_weight
            eh = (nrm @ t + dd) / 0.1
            eu = (R[:, 2] - nrm) / np.sqrt(0.004)
            cost += gw * (eh * eh + eu @ eu)
        if p.prior_T is not None:
            ep = (t - p.prior_T[:3, 3]) / p.prior_sigma_t
            cost += ep @ ep
        if not jac:
            return cost, None, None
        m = 6 + self.r
        # d(uv)/d(Xc): (N, 2, 3)
        J_uv = np.zeros((self.n, 2, 3))
        J_uv[:, 0, 0] = K[0, 0] / z
        J_uv[:, 0, 2] = -K[0, 0] * Xc[:, 0] / z ** 2
        J_uv[:, 1, 1] = K[1, 1] / z
        J_uv[:, 1, 2] = -K[1, 1] * Xc[:, 1] / z ** 2
        J_x = np.zeros((self.n, 3, m))
        J_x[:, :, 0:3] = -_skew(RX)  # left increment: d(exp(w) R X) = w x RX
        J_x[:, :, 3:6] = np.eye(3)
        if self.r:
            J_x[:, :, 6:] = np.einsum("ij,njr->nir", R, p.Ad[:, :, :self.r])
        J = np.einsum("nab,nbm->nam", J_uv, J_x) / self.scale  # (N, 2, m)
        wts = np.where(rn <= d, 1.0, d / np.maximum(rn, 1e-12))  # IRLS weights of the Huber loss
        # IRLS: huber(|e|) ~ 0.5 w |e|^2 around the current e, so the gradient is wc sum w J^T e.
        Jw = J * (wts * self.wc)[:, None, None]
        H = np.einsum("nam,nak->mk", Jw, J)
        g = np.einsum("nam,na->m", Jw, e)
        if self.r:
            H[6:, 6:] += self.H_shape
            g[6:] += self.H_shape @ s - self.b_shape
        if ground is not None:
            Jh = np.zeros(m)
            Jh[3:6] = nrm / 0.1
            Ju = np.zeros((3, m))
            Ju[:, 0:3] = -_skew(R[:, 2][None])[0] / np.sqrt(0.004)
            H += 2.0 * gw * (np.outer(Jh, Jh) + Ju.T @ Ju)
            g += 2.0 * gw * (Jh * eh + Ju.T @ eu)
        if p.prior_T is not None:
            Jp = np.zeros((3, m))
            Jp[:, 3:6] = np.eye(3) / p.prior_sigma_t
            H += 2.0 * Jp.T @ Jp
            g += 2.0 * Jp.T @ ep
        return cost, H, g


def solve(problem: FitProblem, space: ShapeSpace, cfg: FitConfig, R0: np.ndarray, t0: np.ndarray,
          s0: np.ndarray, optimise_shape: bool = True,
          iterations: int = 30) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, float]]:
    """Jointly refine (R, t, s) on Ec + Er + type prior (+ ground / external priors).

    Returns the refined pose and shape and the final {'Ec', 'E_lm'} (Ec unweighted, E_lm the cost)."""
    pr = _Problem(problem, space, cfg, optimise_shape and len(s0) > 0)
    R, t, s = np.asarray(R0, float), np.asarray(t0, float).copy(), np.asarray(s0, float).copy()
    lam = 1e-3
    cost, H, g = pr.evaluate(R, t, s, jac=True)
    for _ in range(iterations):
        A = H + lam * np.diag(np.maximum(np.diag(H), 1e-9))
        try:
            step = -np.linalg.solve(A, g)
        except np.linalg.LinAlgError:
            break
        R_new = Rotation.from_rotvec(step[:3]).as_matrix() @ R
        t_new = t + step[3:6]
        s_new = s + step[6:] if pr.r else s
        new_cost, _, _ = pr.evaluate(R_new, t_new, s_new, jac=False)
        if new_cost < cost:
            done = cost - new_cost < 1e-10 * max(cost, 1e-12)
            R, t, s, cost = R_new, t_new, s_new, new_cost
            lam = max(lam / 3.0, 1e-9)
            if done:
                break
            cost, H, g = pr.evaluate(R, t, s, jac=True)
        else:
            lam *= 4.0
            if lam > 1e8:
                break
    pr.evaluate(R, t, s, jac=False)
    return R, t, s, {"Ec": pr.last_ec, "E_lm": float(cost)}
