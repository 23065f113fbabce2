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

from dataclasses import dataclass

import numpy as np

from core.types import LmTerms
from perceive.fitting.config import FitConfig
from perceive.fitting.optimize import FitProblem, ShapeSpace


def _skew3(v: np.ndarray) -> np.ndarray:
    """(3,) -> (3, 3) cross-product matrix."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` (Rodrigues; scipy's Rotation costs ten times as
    much per call, and LM takes one step per iteration)."""
    th = float(np.sqrt(w @ w))
    Kx = _skew3(w)
    if th < 1e-8:
        return np.eye(3) + Kx + 0.5 * Kx @ Kx
    return np.eye(3) + (np.sin(th) / th) * Kx + ((1.0 - np.cos(th)) / (th * th)) * (Kx @ Kx)


def _soft_ext(vals: np.ndarray, tau: float, sign: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Smooth maximum (sign 1) or minimum (sign -1) of the finite ``vals`` at temperature ``tau``:
    (value, indices of the entries that carry weight, their softmax weights)."""
    x = vals if sign > 0 else -vals
    mx = float(x.max())
    # Entries more than 12 temperatures below the maximum weigh less than 1e-5: left out.
    idx = np.flatnonzero(x >= mx - 12.0 * tau)
    w = np.exp((x[idx] - mx) / tau)
    ssum = float(w.sum())
    return sign * (mx + tau * np.log(ssum)), idx, w / ssum


# Keyed by the tensor's id, each entry holding the tensor itself: the id of a freed tensor can be reused
# by another shape space's (a heavy template's basis after a car's), so an entry counts only while its
# tensor is the one asked about; holding it keeps the id from being reused.
_GRAM: dict[int, tuple[object, np.ndarray]] = {}
_HULL: dict[int, tuple[object, tuple[np.ndarray, np.ndarray]]] = {}


def _hull_arrays(space: ShapeSpace) -> tuple[np.ndarray, np.ndarray]:
    """(Vh, 3) mean hull vertices and their (Vh, 3, R) basis, contiguous, once per shape space
    (each problem of each hypothesis would otherwise gather them again)."""
    key = id(space.basis)
    if key not in _HULL or _HULL[key][0] is not space.basis:
        mean, basis = space.mean.numpy(), space.basis.numpy()
        _HULL[key] = (space.basis, (np.ascontiguousarray(mean[space.hull_index], np.float64),
                                    np.ascontiguousarray(np.transpose(basis[:, space.hull_index], (1, 2, 0)),
                                                         np.float64)))
    return _HULL[key][1]


def _lap_gram(space: ShapeSpace) -> np.ndarray:
    """(r, r) Gram matrix of the Laplacian-applied basis, computed once per shape space."""
    key = id(space.lap_basis)
    if key not in _GRAM or _GRAM[key][0] is not space.lap_basis:
        lap = space.lap_basis.numpy().reshape(space.lap_basis.shape[0], -1)  # (r, 3V)
        _GRAM[key] = (space.lap_basis, lap @ lap.T)
    return _GRAM[key][1]


@dataclass(frozen=True)
class _Reprojection:
    """The correspondence term at one point of the solve."""

    RX: np.ndarray
    """(N, 3) model points rotated into the camera's axes."""
    Xc: np.ndarray
    """(N, 3) model points in the camera frame, metres."""
    z: np.ndarray
    """(N,) their depths, clamped at 1 mm."""
    e: np.ndarray
    """(N, 2) reprojection residuals in units of 2% of the box diagonal."""
    rn: np.ndarray
    """(N,) their norms."""
    ec: float
    """Ec: the mean Huber energy."""
    hub_sum: float
    """The summed Huber energy (the cost's share, before its weight)."""


@dataclass(frozen=True)
class _GroundTerm:
    """The ground prior at one point: ``eh`` height residual (in ground sigmas), ``eu`` (3,) up-axis
    residual, ``nrm`` (3,) the plane's normal, ``gw`` its weight, ``cost`` its weighted share."""

    nrm: np.ndarray
    eh: float
    eu: np.ndarray
    gw: float
    cost: float


@dataclass(frozen=True)
class _SizeTerm:
    """The size prior at one shape: ``extremes`` the smooth (max, min) of the hull along each axis,
    ``es`` (3,) z-scores of length, width, height, ``value`` their squared sum."""

    extremes: list
    es: np.ndarray
    value: float


@dataclass(frozen=True)
class _BoxTerm:
    """The 2D-box term at one point: the hull in the camera (``RXh``, ``Xch`` (Vh, 3), ``zh`` (Vh,)),
    the soft-extreme ``weights`` (4, Vh) (None when no vertex is in front), ``eb`` (4,) edge residuals
    and ``ab`` their magnitudes, ``weighted`` the edge-weighted Huber sum, ``value`` its mean."""

    RXh: np.ndarray
    Xch: np.ndarray
    zh: np.ndarray
    weights: np.ndarray | None
    eb: np.ndarray
    ab: np.ndarray
    weighted: float
    value: float


@dataclass(frozen=True)
class _Point:
    """The cost at one (R, t, s) of the solve, with each term's residuals for its Gauss-Newton system
    (a term that is off is None)."""

    cost: float
    ec: float
    reproj: _Reprojection
    ground: _GroundTerm | None
    prior: np.ndarray | None
    """(3,) the external position prior's residual in its sigmas."""
    size: _SizeTerm | None
    box: _BoxTerm | None


class _Problem:
    def __init__(self, p: FitProblem, space: ShapeSpace, cfg: FitConfig, optimize_shape: bool):
        self.p, self.cfg = p, cfg
        self.n = len(p.pixels)
        self.r = p.Ad.shape[2] if optimize_shape else 0
        self.scale = 0.02 * p.box_diag
        self.wc = cfg.lambda_c / self.n
        self.AdT = np.ascontiguousarray(np.transpose(p.Ad, (0, 2, 1)))  # (N, r, 3)
        self.H_shape = np.zeros((self.r, self.r))
        if self.r:
            # lr * ||L D s||^2 / ||L M0||^2 + lt * mean(((s - mu) / sd)^2), as 0.5 s^T H s - b^T s + c.
            self.H_shape = 2.0 * cfg.lambda_r * _lap_gram(space) / space.lap_norm
            self.sd = np.maximum(p.type_std, 1e-3)
            self.H_shape += 2.0 * cfg.lambda_type / self.r * np.diag(1.0 / self.sd ** 2)
            self.b_shape = 2.0 * cfg.lambda_type / self.r * p.type_mean / self.sd ** 2
        self.size_on = p.size_mean is not None and cfg.lambda_size > 0
        self.box_on = (p.box_xyxy is not None and cfg.lambda_box > 0 and p.box_weights is not None
                       and np.any(np.asarray(p.box_weights) > 0))
        self._hull_key = None
        self._states: dict = {}
        if self.size_on or self.box_on:
            # The extremes along the axes and in the image are hull vertices, so the hull alone gives
            # the dimensions and the projected box (the same points serve both terms).
            self.hm, self.hb = _hull_arrays(space)
        if self.size_on:
            self.size_mean = np.asarray(p.size_mean, np.float64)
            self.size_std = np.asarray(p.size_std, np.float64)
        if self.box_on:
            self.box = np.asarray(p.box_xyxy, np.float64)
            self.box_w = np.asarray(p.box_weights, np.float64)
            # min u, min v, max u, max v: the box edges (x1, y1, x2, y2) as smooth extremes.
            self._box_sign = np.array([-1.0, -1.0, 1.0, 1.0])

    def hull_at(self, s: np.ndarray) -> np.ndarray:
        """(Vh, 3) hull vertices of shape ``s`` in the vehicle frame (cached: they change with s only)."""
        key = s.tobytes()
        if self._hull_key != key:
            self._hull = self.hm + self.hb[:, :, :len(s)] @ s
            self._hull_key = key
            self._size_terms = None
        return self._hull

    def shape_cost(self, s: np.ndarray) -> float:
        if not self.r:
            return 0.0
        mu = self.p.type_mean
        quad = 0.5 * s @ self.H_shape @ s - self.b_shape @ s
        return float(quad + self.cfg.lambda_type / self.r * np.sum((mu / self.sd) ** 2))

    def evaluate(self, R, t, s, jac: bool):
        """Cost, and (with jac) the IRLS-weighted Gauss-Newton system (H, g) in (w, t, s)."""
        # LM evaluates the cost at a trial point and then, once the step is accepted, the system at
        # that same point: the residuals of the last two points are kept so they are not recomputed.
        key = (R.tobytes(), t.tobytes(), s.tobytes())
        st = self._states.get(key)
        if st is None:
            st = self._residuals(R, t, s)
            self._states[key] = st
            if len(self._states) > 2:
                self._states.pop(next(iter(self._states)))
        self.last_ec = st.ec
        if st.size is not None:
            self.last_size = st.size.value
        if st.box is not None:
            self.last_box = st.box.value
        if not jac:
            return st.cost, None, None
        return (st.cost, *self._system(R, t, s, st))

    def _residuals(self, R, t, s) -> _Point:
        """The cost at (R, t, s) and what its Gauss-Newton system needs. The terms are added in one
        fixed order (correspondences and shape, ground, external prior, size, box): the cost is the
        same to the last bit whichever terms are on."""
        reproj = self._reprojection(R, t, s)
        cost = self.wc * reproj.hub_sum + self.shape_cost(s)
        ground = self._ground_term(R, t)
        if ground is not None:
            cost += ground.cost
        ep = None
        if self.p.prior_T is not None:
            ep = (t - self.p.prior_T[:3, 3]) / self.p.prior_sigma_t
            cost += ep @ ep
        size = self._size_term(s) if self.size_on else None
        if size is not None:
            cost += self.cfg.lambda_size * size.value
        box = self._box_term(R, t, s) if self.box_on else None
        if box is not None:
            cost += self.cfg.lambda_box * box.weighted
        return _Point(cost=cost, ec=reproj.ec, reproj=reproj, ground=ground, prior=ep, size=size, box=box)

    def _reprojection(self, R, t, s) -> _Reprojection:
        """The Huber reprojection term of the correspondences at (R, t, s)."""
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
        return _Reprojection(RX=RX, Xc=Xc, z=z, e=e, rn=rn, ec=float(hub.mean()), hub_sum=hub.sum())

    def _ground_term(self, R, t) -> _GroundTerm | None:
        """The ground prior at (R, t): height of the origin over the plane, up axis along its normal."""
        if self.p.ground is None:
            return None
        nrm, dd = self.p.ground
        gw = self.cfg.ground_weight
        eh = (nrm @ t + dd) / self.p.ground_sigma_m
        eu = (R[:, 2] - nrm) / np.sqrt(0.004)
        return _GroundTerm(nrm=nrm, eh=eh, eu=eu, gw=gw, cost=gw * (eh * eh + eu @ eu))

    def _size_term(self, s) -> _SizeTerm:
        """The size prior at shape ``s``: the hull's extents against the prior's mean and spread."""
        # Smooth extremes (log-sum-exp over the hull vertices, 1 cm temperature): a hard max
        # switches vertex between steps and makes LM cycle. They depend on the shape only.
        Vb = self.hull_at(s)
        if self._size_terms is None:
            self._size_terms = [(_soft_ext(Vb[:, k], 0.01, 1.0), _soft_ext(Vb[:, k], 0.01, -1.0)) for k in range(3)]
        size_terms = self._size_terms
        dims = np.array([hi[0] - lo[0] for hi, lo in size_terms])
        es = (dims - self.size_mean) / self.size_std
        return _SizeTerm(extremes=size_terms, es=es, value=float(es @ es))

    def _box_term(self, R, t, s) -> _BoxTerm:
        """The 2D-box term at (R, t, s): the projected hull's smooth extremes against the box edges."""
        K = self.p.K
        RXh = self.hull_at(s) @ R.T
        Xch = RXh + t
        front = Xch[:, 2] > 1e-2
        zh = np.maximum(Xch[:, 2], 1e-3)
        uvh = np.empty((len(zh), 2))
        uvh[:, 0] = K[0, 0] * Xch[:, 0] / zh + K[0, 2]
        uvh[:, 1] = K[1, 1] * Xch[:, 1] / zh + K[1, 2]
        tau = 0.05 * self.scale  # 0.1% of the box diagonal: smooth for LM, biased by a pixel at most
        # The four smooth extremes at once (log-sum-exp of (min u, min v, max u, max v)), over the
        # vertices in front of the camera; weights under e^-12 are dropped as in _soft_ext.
        x = self._box_sign[:, None] * np.concatenate([uvh.T, uvh.T])  # (4, Vh)
        if not front.all():
            x[:, ~front] = -np.inf
        mx = x.max(1)
        if not np.all(np.isfinite(mx)):  # nothing in front: the edges sit on the box (no gradient)
            ext, wts_b = self.box.copy(), None
        else:
            wts_b = np.exp((x - mx[:, None]) / tau)
            wts_b[wts_b < np.exp(-12.0)] = 0.0
            ssum = wts_b.sum(1)
            wts_b /= ssum[:, None]
            ext = self._box_sign * (mx + tau * np.log(ssum))
        eb = (ext - self.box) / self.scale
        db = self.cfg.box_huber_delta
        ab = np.abs(eb)
        hb = np.where(ab <= db, 0.5 * ab * ab, db * (ab - 0.5 * db))
        return _BoxTerm(RXh=RXh, Xch=Xch, zh=zh, weights=wts_b, eb=eb, ab=ab, weighted=float(self.box_w @ hb),
                        value=float(self.box_w @ hb / max(self.box_w.sum(), 1e-9)))

    def _system(self, R, t, s, st: _Point):
        """The IRLS-weighted Gauss-Newton system (H, g) in (w, t, s) at the point of ``st``: the
        correspondence term, then the shape, ground, size, box and external-prior terms added in
        that order (each stage below is a pure function of the residuals in ``st``)."""
        p, K = self.p, self.p.K
        m = 6 + self.r
        AdT = self.AdT[:, :self.r] if self.r else None
        rp = st.reproj
        J = _reprojection_jacobian(K, R, rp.RX, rp.Xc, rp.z, AdT, self.scale)
        H, g = _correspondence_system(J, rp.e, rp.rn, self.cfg.huber_delta, self.wc)
        if self.r:
            H[6:, 6:] += self.H_shape
            g[6:] += self.H_shape @ s - self.b_shape
        if st.ground is not None:
            gt = st.ground
            dH, dg = _ground_system(R, gt.nrm, gt.eh, gt.eu, gt.gw, p.ground_sigma_m, m)
            H += dH
            g += dg
        if self.size_on and self.r:
            ls = self.cfg.lambda_size
            Jd = _size_jacobian(st.size.extremes, self.hb[:, :, :self.r], self.size_std)
            H[6:, 6:] += 2.0 * ls * Jd.T @ Jd
            g[6:] += 2.0 * ls * Jd.T @ st.size.es
        if self.box_on and st.box.weights is not None:
            bx = st.box
            lb, eb, ab, db = self.cfg.lambda_box, bx.eb, bx.ab, self.cfg.box_huber_delta
            wb = self.box_w * np.where(ab <= db, 1.0, db / np.maximum(ab, 1e-12))  # IRLS weights
            hb = self.hb[:, :, :self.r] if self.r else None
            for k, Jr in _box_edge_jacobians(K, R, bx.RXh, bx.Xch, bx.zh, bx.weights, wb, hb, m, self.scale):
                # The Huber cost is 0.5 e^2 near zero, so H = w J J^T and g = w J e.
                H += lb * wb[k] * np.outer(Jr, Jr)
                g += lb * wb[k] * Jr * eb[k]
        if p.prior_T is not None:
            Jp = np.zeros((3, m))
            Jp[:, 3:6] = np.eye(3) / p.prior_sigma_t
            H += 2.0 * Jp.T @ Jp
            g += 2.0 * Jp.T @ st.prior
        return H, g


def _reprojection_jacobian(K: np.ndarray, R: np.ndarray, RX: np.ndarray, Xc: np.ndarray, z: np.ndarray,
                           AdT: np.ndarray | None, scale: float) -> np.ndarray:
    """(N, 2, 6 + r) Jacobian of the scaled reprojection residuals (N, 2) in (w, t, s).

    ``K`` (3, 3); ``R`` (3, 3) the rotation; ``RX`` (N, 3) the rotated points, ``Xc`` (N, 3) in the
    camera frame, ``z`` (N,) their clamped depths; ``AdT`` (N, r, 3) the points' change per shape
    coefficient (None when the shape is fixed, r = 0); ``scale`` the residuals' scale, pixels.
    d(uv)/d(Xc) rows (a0, 0, a2) and (0, b1, b2), chained by hand with d(Xc)/d(w, t, s): left increment
    d(exp(w) R X) = w x RX = -[RX]x w, d/dt = I, d/ds = R Ad.
    """
    r = 0 if AdT is None else AdT.shape[1]
    iz = 1.0 / z
    a0, a2 = K[0, 0] * iz, -K[0, 0] * Xc[:, 0] * iz * iz
    b1, b2 = K[1, 1] * iz, -K[1, 1] * Xc[:, 1] * iz * iz
    v0, v1, v2 = RX[:, 0], RX[:, 1], RX[:, 2]
    J = np.zeros((len(z), 2, 6 + r))
    J[:, 0, 0], J[:, 0, 1], J[:, 0, 2] = a2 * v1, a0 * v2 - a2 * v0, -a0 * v1
    J[:, 1, 0], J[:, 1, 1], J[:, 1, 2] = b2 * v1 - b1 * v2, -b2 * v0, b1 * v0
    J[:, 0, 3], J[:, 0, 5] = a0, a2
    J[:, 1, 4], J[:, 1, 5] = b1, b2
    if r:
        RAd = AdT @ R.T  # (N, r, 3)
        J[:, 0, 6:] = a0[:, None] * RAd[:, :, 0] + a2[:, None] * RAd[:, :, 2]
        J[:, 1, 6:] = b1[:, None] * RAd[:, :, 1] + b2[:, None] * RAd[:, :, 2]
    J /= scale
    return J


def _correspondence_system(J: np.ndarray, e: np.ndarray, rn: np.ndarray, d: float, wc: float
                           ) -> tuple[np.ndarray, np.ndarray]:
    """(H (m, m), g (m,)) of the Huber correspondence term by IRLS: huber(|e|) ~ 0.5 w |e|^2 around the
    current residuals ``e`` (N, 2) of norms ``rn`` (N,), so the gradient is wc sum w J^T e.
    ``J`` (N, 2, m) from :func:`_reprojection_jacobian`; ``d`` the Huber delta; ``wc`` the term's weight."""
    m = J.shape[2]
    wts = np.where(rn <= d, 1.0, d / np.maximum(rn, 1e-12))  # IRLS weights of the Huber loss
    Jf = J.reshape(-1, m)
    Jw = Jf * np.repeat(wts * wc, 2)[:, None]
    return Jw.T @ Jf, Jw.T @ e.ravel()


def _ground_system(R: np.ndarray, nrm: np.ndarray, eh: float, eu: np.ndarray, gw: float, sigma_m: float,
                   m: int) -> tuple[np.ndarray, np.ndarray]:
    """(dH (m, m), dg (m,)) of the ground term: height residual ``eh`` of the vehicle origin above the
    plane of normal ``nrm`` (3,) (std ``sigma_m``) and up-axis residual ``eu`` (3,) of ``R`` (3, 3),
    weighted by ``gw``."""
    Jh = np.zeros(m)
    Jh[3:6] = nrm / sigma_m
    Ju = np.zeros((3, m))
    Ju[:, 0:3] = -_skew3(R[:, 2]) / np.sqrt(0.004)
    return 2.0 * gw * (np.outer(Jh, Jh) + Ju.T @ Ju), 2.0 * gw * (Jh * eh + Ju.T @ eu)


def _size_jacobian(size_terms: list, hb: np.ndarray, size_std: np.ndarray) -> np.ndarray:
    """(3, r) Jacobian of the size residuals (length, width, height over ``size_std`` (3,)) in the
    shape coefficients: each dimension is a smooth maximum minus a smooth minimum over hull vertices
    (``size_terms`` from :func:`_soft_ext` per axis), ``hb`` (Vh, 3, r) the hull's basis."""
    Jd = np.zeros((3, hb.shape[2]))
    for k, (hi, lo) in enumerate(size_terms):
        Jd[k] = hi[2] @ hb[hi[1], k, :] - lo[2] @ hb[lo[1], k, :]
    Jd /= size_std[:, None]
    return Jd


def _box_edge_jacobians(K: np.ndarray, R: np.ndarray, RXh: np.ndarray, Xch: np.ndarray, zh: np.ndarray,
                        wts_b: np.ndarray, wb: np.ndarray, hb: np.ndarray | None, m: int, scale: float
                        ) -> list[tuple[int, np.ndarray]]:
    """[(edge k, Jr (m,))]: the Jacobian of each box edge's scaled residual (min u, min v, max u, max v)
    in (w, t, s), for the edges of positive IRLS weight ``wb`` (4,).

    ``RXh`` (Vh, 3) the rotated hull vertices, ``Xch`` (Vh, 3) in the camera frame, ``zh`` (Vh,) their
    clamped depths; ``wts_b`` (4, Vh) the smooth extremes' softmax weights; ``hb`` (Vh, 3, r) the
    hull's basis (None when the shape is fixed); ``scale`` the residuals' scale, pixels.
    """
    rows = []
    for k in range(4):
        if wb[k] <= 0:
            continue
        idx = np.flatnonzero(wts_b[k])
        sw = wts_b[k, idx]
        a_ = k % 2
        q, Xi, zi = RXh[idx], Xch[idx], zh[idx]  # (P, 3) the vertices that carry the extreme
        ca = K[a_, a_] / zi
        cz = -K[a_, a_] * Xi[:, a_] / zi ** 2
        # d(image coordinate a)/d(Xc) = ca e_a + cz e_z; through -[q]x for w, I for t, R B for s.
        Jp_ = np.zeros((len(idx), m))
        if a_ == 0:
            Jp_[:, 0], Jp_[:, 1], Jp_[:, 2] = cz * q[:, 1], ca * q[:, 2] - cz * q[:, 0], -ca * q[:, 1]
            Jp_[:, 3], Jp_[:, 5] = ca, cz
        else:
            Jp_[:, 0], Jp_[:, 1], Jp_[:, 2] = cz * q[:, 1] - ca * q[:, 2], -cz * q[:, 0], ca * q[:, 0]
            Jp_[:, 4], Jp_[:, 5] = ca, cz
        if hb is not None:
            RB = np.einsum("ij,pjr->pir", R, hb[idx])  # (P, 3, r)
            Jp_[:, 6:] = ca[:, None] * RB[:, a_] + cz[:, None] * RB[:, 2]
        rows.append((k, (sw @ Jp_) / scale))
    return rows


def energy(problem: FitProblem, space: ShapeSpace, cfg: FitConfig, R: np.ndarray, t: np.ndarray,
           s: np.ndarray) -> float:
    """The least-squares cost of ``problem`` at a given pose and shape (as :func:`solve` minimises it)."""
    return float(_Problem(problem, space, cfg, False).evaluate(np.asarray(R, float), np.asarray(t, float),
                                                               np.asarray(s, float), jac=False)[0])


def solve(problem: FitProblem, space: ShapeSpace, cfg: FitConfig, R0: np.ndarray, t0: np.ndarray,
          s0: np.ndarray, optimize_shape: bool = True,
          iterations: int = 30, tolerance: float = 1e-10
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, LmTerms]:
    """Jointly refine (R, t, s) on Ec + Er + type prior (+ ground / external priors).

    Returns the refined pose and shape and the final terms. ``tolerance``: stop once an accepted step lowers the cost
    by less than this fraction (loose for quick hypothesis refinement)."""
    pr = _Problem(problem, space, cfg, optimize_shape and len(s0) > 0)
    R, t, s = np.asarray(R0, float), np.asarray(t0, float).copy(), np.asarray(s0, float).copy()
    lam = 1e-3
    cost, H, g = pr.evaluate(R, t, s, jac=True)
    # Converged: the cost stopped falling (relative change below 1e-4 on the last accepted step, or
    # no step lowers it any more). Running out of iterations while still descending is not.
    converged = False
    for _ in range(iterations):
        A = H + lam * np.diag(np.maximum(np.diag(H), 1e-9))
        try:
            step = -np.linalg.solve(A, g)
        except np.linalg.LinAlgError:
            break
        R_new = _exp_so3(step[:3]) @ R
        t_new = t + step[3:6]
        s_new = s + step[6:] if pr.r else s
        new_cost, _, _ = pr.evaluate(R_new, t_new, s_new, jac=False)
        if new_cost < cost:
            rel = (cost - new_cost) / max(cost, 1e-12)
            R, t, s, cost = R_new, t_new, s_new, new_cost
            lam = max(lam / 3.0, 1e-9)
            converged = rel < 1e-4
            if rel < tolerance:
                break
            cost, H, g = pr.evaluate(R, t, s, jac=True)
        else:
            lam *= 4.0
            if lam > 1e8:
                converged = True
                break
    pr.evaluate(R, t, s, jac=False)
    converged = converged and bool(np.isfinite(cost)) and bool(np.all(np.isfinite(t)))
    return R, t, s, LmTerms(ec=pr.last_ec, cost=float(cost), converged=converged,
                            esize=pr.last_size if pr.size_on else None, ebox=pr.last_box if pr.box_on else None)
