"""PCA shape basis over vehicles that share the template topology (paper eq. 2).

    M(s) = M0 + sum_k s_k * sigma_k * p_k

``M0`` the mean vertices, ``p_k`` orthonormal principal directions (flattened (V*3,) vectors),
``sigma_k`` the standard deviation of the training shapes along ``p_k`` (metres), ``s_k`` the
coefficient in units of standard deviations. ``r`` is the smallest number of components whose
cumulative explained variance reaches the requested fraction (0.98 by default).

Basis files are ``.npz`` (numpy arrays only, loaded with ``allow_pickle=False``) with the keys
listed in :data:`BASIS_KEYS`; they are written atomically.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from core.errors import InputError
from core.fsio import atomic_path
from core.types import VEHICLE_TYPES, _freeze_fields

BASIS_FORMAT = "permo-shape-basis/1"
"""File-format tag stored in every basis file; bump when keys or meanings change."""

BASIS_KEYS = ("format", "version", "mean_vertices", "directions", "stds", "explained_variance_ratio",
              "type_mean_coeffs", "type_std_coeffs", "type_dims_mean", "type_dims_std", "info_json")


class BasisFileError(InputError):
    """A basis file that cannot be used (missing, corrupt, wrong shapes, other template)."""


@dataclass(frozen=True)
class ShapeBasis:
    """Mean shape, principal directions and per-type priors of the deformable vehicle model."""

    mean_vertices: np.ndarray
    """(V, 3) float32 mean shape M0, vehicle frame, metres."""
    directions: np.ndarray
    """(r, V, 3) float32 principal directions p_k; orthonormal when flattened to (r, 3V)."""
    stds: np.ndarray
    """(r,) float32 standard deviation sigma_k along each direction, metres."""
    explained_variance_ratio: np.ndarray
    """(r,) float32 fraction of the training-set shape variance along each direction."""
    type_mean_coeffs: np.ndarray
    """(7, r) float32 mean coefficients s (units of sigma) of the training shapes per VEHICLE_TYPES
    entry (zeros for a type without training shapes)."""
    type_std_coeffs: np.ndarray
    """(7, r) float32 standard deviation of s per type (ones for a type without training shapes)."""
    type_dims_mean: np.ndarray
    """(7, 3) float32 mean length, width, height per type, metres."""
    type_dims_std: np.ndarray
    """(7, 3) float32 standard deviation of length, width, height per type, metres."""
    version: str
    """Basis version tag, e.g. 'vehicle_model_v1'."""
    info: dict = field(default_factory=dict, compare=False)
    """Provenance (builder, seed, sample counts, hold-out errors, template fingerprint); JSON-able."""

    def __post_init__(self) -> None:
        _freeze_fields(self, {"mean_vertices": np.float32, "directions": np.float32, "stds": np.float32,
                              "explained_variance_ratio": np.float32, "type_mean_coeffs": np.float32,
                              "type_std_coeffs": np.float32, "type_dims_mean": np.float32,
                              "type_dims_std": np.float32})
        v = self.mean_vertices.shape[0]
        r = self.stds.shape[0]
        t = len(VEHICLE_TYPES)
        expect = {"mean_vertices": (v, 3), "directions": (r, v, 3), "stds": (r,),
                  "explained_variance_ratio": (r,), "type_mean_coeffs": (t, r), "type_std_coeffs": (t, r),
                  "type_dims_mean": (t, 3), "type_dims_std": (t, 3)}
        for name, shape in expect.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"ShapeBasis.{name} has shape {getattr(self, name).shape}, expected {shape}")

    @property
    def num_components(self) -> int:
        return int(self.stds.shape[0])

    @property
    def num_vertices(self) -> int:
        return int(self.mean_vertices.shape[0])

    def vertices(self, coeffs: np.ndarray) -> np.ndarray:
        """M(s): (..., r) coefficients (units of sigma; fewer than r are zero-padded) -> (..., V, 3)."""
        s = np.asarray(coeffs, dtype=np.float64)
        r = self.num_components
        if s.shape[-1] > r:
            raise ValueError(f"{s.shape[-1]} coefficients given, the basis has {r}")
        if s.shape[-1] < r:
            s = np.concatenate([s, np.zeros(s.shape[:-1] + (r - s.shape[-1],))], axis=-1)
        d = np.tensordot(s * self.stds.astype(np.float64), self.directions.astype(np.float64), axes=(-1, 0))
        return (self.mean_vertices.astype(np.float64) + d).astype(np.float32)

    def project(self, vertices: np.ndarray) -> np.ndarray:
        """Least-squares coefficients (units of sigma) of (..., V, 3) shapes with the template topology."""
        x = np.asarray(vertices, np.float64) - self.mean_vertices.astype(np.float64)
        flat = x.reshape(x.shape[:-2] + (-1,))
        dirs = self.directions.reshape(self.num_components, -1).astype(np.float64)
        return (flat @ dirs.T) / self.stds.astype(np.float64)


def build_basis(vertex_sets: np.ndarray, types: list[str], variance: float = 0.98,
                version: str = "custom", max_components: int | None = None,
                info: dict | None = None, box_vertex_mask: np.ndarray | None = None) -> ShapeBasis:
    """PCA over N shapes that share one topology.

    ``vertex_sets``: (N, V, 3) vertices, vehicle frame, metres. ``types``: N entries of
    VEHICLE_TYPES. ``variance``: the fraction of the total variance the kept components must
    explain (r is the smallest that reaches it, capped by ``max_components`` and N - 1).
    ``box_vertex_mask``: (V,) bool vertices that define the per-type box dimensions (default all;
    the template's mask leaves the door mirrors out).
    """
    X = np.asarray(vertex_sets, dtype=np.float64)
    if X.ndim != 3 or X.shape[2] != 3:
        raise ValueError(f"vertex_sets must be (N, V, 3), got {X.shape}")
    n, v, _ = X.shape
    if len(types) != n:
        raise ValueError(f"{len(types)} types for {n} shapes")
    bad = sorted({t for t in types if t not in VEHICLE_TYPES})
    if bad:
        raise ValueError(f"unknown vehicle types {bad}; expected some of {VEHICLE_TYPES}")
    if n < 3:
        raise ValueError("need at least 3 shapes for a basis")
    if not 0 < variance <= 1:
        raise ValueError("variance must be in (0, 1]")
    flat = X.reshape(n, -1)
    mean = flat.mean(0)
    centred = flat - mean
    # Eigen-decomposition of the small (N, N) Gram matrix instead of an SVD of the (N, 3V) data
    # (same directions, far cheaper for N << 3V): X X^T = U S^2 U^T, directions = S^-1 U^T X.
    gram = centred @ centred.T
    ev, U = np.linalg.eigh(gram)
    order = np.argsort(ev)[::-1]
    ev = np.clip(ev[order], 0.0, None)
    U = U[:, order]
    keep = ev > ev[0] * 1e-12
    sv = np.sqrt(ev[keep])
    vt = (U[:, keep] / sv).T @ centred
    var = sv ** 2 / (n - 1)
    total = var.sum()
    ratio = var / total if total > 0 else np.zeros_like(var)
    cum = np.cumsum(ratio)
    r = int(np.searchsorted(cum, variance - 1e-12) + 1)
    r = min(r, n - 1, len(sv))
    if max_components is not None:
        r = min(r, int(max_components))
    dirs = vt[:r]
    # Sign convention so a rebuild is reproducible: the largest-magnitude entry is positive.
    sign = np.sign(dirs[np.arange(r), np.argmax(np.abs(dirs), axis=1)])
    dirs = dirs * sign[:, None]
    stds = np.sqrt(var[:r])
    coeffs = (centred @ dirs.T) / stds
    t_mean = np.zeros((len(VEHICLE_TYPES), r))
    t_std = np.ones((len(VEHICLE_TYPES), r))
    d_mean = np.zeros((len(VEHICLE_TYPES), 3))
    d_std = np.zeros((len(VEHICLE_TYPES), 3))
    box = X if box_vertex_mask is None else X[:, np.asarray(box_vertex_mask, bool)]
    dims = box.max(1) - box.min(1)
    types_arr = np.asarray(types)
    for ti, t in enumerate(VEHICLE_TYPES):
        sel = types_arr == t
        if sel.any():
            t_mean[ti] = coeffs[sel].mean(0)
            t_std[ti] = coeffs[sel].std(0) if sel.sum() > 1 else 1.0
            d_mean[ti] = dims[sel].mean(0)
            d_std[ti] = dims[sel].std(0)
    meta = dict(info or {})
    meta.setdefault("num_shapes", n)
    meta.setdefault("variance_target", variance)
    meta["cumulative_explained_variance"] = float(cum[r - 1])
    meta["type_counts"] = {t: int((types_arr == t).sum()) for t in VEHICLE_TYPES}
    return ShapeBasis(
        mean_vertices=mean.reshape(v, 3), directions=dirs.reshape(r, v, 3), stds=stds,
        explained_variance_ratio=ratio[:r], type_mean_coeffs=t_mean, type_std_coeffs=t_std,
        type_dims_mean=d_mean, type_dims_std=d_std, version=version, info=meta)


def reconstruction_errors(basis: ShapeBasis, vertex_sets: np.ndarray) -> np.ndarray:
    """(N, V) per-vertex distance (metres) between shapes and their projection on the basis."""
    X = np.asarray(vertex_sets, dtype=np.float64)
    rec = basis.vertices(basis.project(X)).astype(np.float64)
    return np.linalg.norm(rec - X, axis=-1)


def save_basis(path: str | os.PathLike, basis: ShapeBasis) -> None:
    """Write ``basis`` to an .npz file atomically (float32, compressed)."""
    arrays = {
        "format": np.array(BASIS_FORMAT), "version": np.array(basis.version),
        "mean_vertices": basis.mean_vertices, "directions": basis.directions, "stds": basis.stds,
        "explained_variance_ratio": basis.explained_variance_ratio,
        "type_mean_coeffs": basis.type_mean_coeffs, "type_std_coeffs": basis.type_std_coeffs,
        "type_dims_mean": basis.type_dims_mean, "type_dims_std": basis.type_dims_std,
        "info_json": np.array(json.dumps(basis.info, sort_keys=True)),
    }
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)


def load_basis(path: str | os.PathLike) -> ShapeBasis:
    """Read a basis .npz written by :func:`save_basis`; BasisFileError if it is unusable."""
    p = os.fspath(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            missing = [k for k in BASIS_KEYS if k not in z.files]
            if missing:
                raise BasisFileError(f"basis file {p} lacks {', '.join(missing)}; rebuild it "
                                     "with `permo template build-basis`")
            data = {k: z[k] for k in BASIS_KEYS}
    except FileNotFoundError:
        raise BasisFileError(f"basis file {p} not found") from None
    except BasisFileError:
        raise
    except (OSError, ValueError, EOFError, KeyError) as e:
        raise BasisFileError(f"basis file {p} is not a readable .npz ({e}); rebuild it with "
                             "`permo template build-basis`") from None
    fmt = str(data["format"])
    if fmt != BASIS_FORMAT:
        raise BasisFileError(f"basis file {p} has format {fmt!r}, expected {BASIS_FORMAT!r}")
    try:
        info = json.loads(str(data["info_json"]))
        basis = ShapeBasis(
            mean_vertices=data["mean_vertices"], directions=data["directions"], stds=data["stds"],
            explained_variance_ratio=data["explained_variance_ratio"],
            type_mean_coeffs=data["type_mean_coeffs"], type_std_coeffs=data["type_std_coeffs"],
            type_dims_mean=data["type_dims_mean"], type_dims_std=data["type_dims_std"],
            version=str(data["version"]), info=info)
    except (ValueError, TypeError) as e:
        raise BasisFileError(f"basis file {p} is inconsistent: {e}") from None
    for name in ("mean_vertices", "directions", "stds"):
        if not np.all(np.isfinite(getattr(basis, name))):
            raise BasisFileError(f"basis file {p} has non-finite values in {name}")
    if np.any(basis.stds <= 0):
        raise BasisFileError(f"basis file {p} has non-positive standard deviations")
    return basis
