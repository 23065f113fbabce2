"""Learned initial 3D position (paper §6.5): a keypoint-graph feature of the dense mapping -> MLP.

The paper associates the pixels of a detected vehicle with keypoints of the 3D template through
their predicted part and UV, and regresses (x, y, z) from that graph. Here the template carries
``NUM_ANCHORS`` anchors spread evenly over its surface (farthest-point sampling of the mean-shape
vertices); every valid dense cell is tied to the anchor nearest to its template point, and each
anchor contributes (presence, mean image position relative to the vehicle's centroid). Image
positions are in normalised camera coordinates ((u - cx) / fx, (v - cy) / fy) and relative
positions are divided by the vehicle's image spread, so the feature does not change with
distance; the network predicts

* ``log z + log spread``: the depth up to the apparent size, which is what the anchors' layout
  tells (a vehicle seen end-on is narrower than one seen broadside at the same depth);
* the offset of the vehicle origin's projection from the centroid, in units of the spread.

Both are inverted exactly to a camera-frame position. Inputs are standardised with statistics
stored in the weights file, which loads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from core.errors import InputError
from core.types import VEHICLE_TYPES, CameraIntrinsics, DenseCorrespondence

FORMAT = "permo-position/1"
DEFAULT_POSITION_WEIGHTS = Path(__file__).resolve().parents[1] / "data" / "position_v3.pt"
"""Regressor shipped with the package (``permo train-position`` on the shipped dense head's outputs,
dense_v5; position_v2.pt belongs to dense_v4)."""
NUM_ANCHORS = 48
MAX_POINTS = 1500


@dataclass(frozen=True)
class PositionNetConfig:
    """Architecture of :class:`PositionNet`."""

    num_anchors: int = NUM_ANCHORS
    """Anchors on the template surface (feature graph nodes)."""
    hidden: int = 128
    """Width of the two hidden layers."""

    @property
    def num_features(self) -> int:
        # 3 per anchor + centroid (2) + log spread + mask box relative to centroid (4) + types.
        return 3 * self.num_anchors + 2 + 1 + 4 + len(VEHICLE_TYPES)


def anchor_points(vertices: np.ndarray, k: int = NUM_ANCHORS) -> np.ndarray:
    """(k, 3) farthest-point sample of (V, 3) vertices, deterministic (starts at the vertex nearest the centroid)."""
    v = np.asarray(vertices, np.float64)
    idx = [int(np.argmin(np.linalg.norm(v - v.mean(0), axis=1)))]
    d = np.linalg.norm(v - v[idx[0]], axis=1)
    for _ in range(k - 1):
        idx.append(int(np.argmax(d)))
        d = np.minimum(d, np.linalg.norm(v - v[idx[-1]], axis=1))
    return v[idx]


class PositionFeaturizer:
    """Dense result + camera -> feature vector, and the inverse of the regression target."""

    def __init__(self, mesh, mean_vertices: np.ndarray, cfg: PositionNetConfig = PositionNetConfig(), lookup=None):
        from perceive.fitting.surface import SurfaceLookup

        self.cfg = cfg
        self.lookup = lookup if lookup is not None else SurfaceLookup(mesh)
        self.mean_vertices = np.asarray(mean_vertices, np.float64)
        self.anchors = anchor_points(self.mean_vertices, cfg.num_anchors)

    def features(self, dense: DenseCorrespondence, cam: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray] | None:
        """((F,) float32 features, (3,) float64 [centroid_x, centroid_y, spread]) or None (too few cells)."""
        from perceive.fitting.correspondences import from_dense

        corr = from_dense(dense, self.lookup, MAX_POINTS)
        if len(corr) < 8:
            return None
        xn = np.stack([(corr.pixels[:, 0] - cam.cx) / cam.fx, (corr.pixels[:, 1] - cam.cy) / cam.fy], axis=1)
        centroid = xn.mean(0)
        spread = float(np.sqrt(((xn - centroid) ** 2).sum(1).mean()))
        if spread <= 0:
            return None
        rel = (xn - centroid) / spread
        pts = self.lookup.points(self.mean_vertices, corr.faces, corr.bary)
        nearest = np.argmin(((pts[:, None, :] - self.anchors[None]) ** 2).sum(-1), axis=1)
        k = self.cfg.num_anchors
        count = np.bincount(nearest, minlength=k).astype(np.float64)
        sums = np.stack([np.bincount(nearest, rel[:, i], minlength=k) for i in range(2)], axis=1)
        mean = np.where(count[:, None] > 0, sums / np.maximum(count, 1)[:, None], 0.0)
        present = np.minimum(count / (len(corr) / k), 3.0)  # density relative to uniform, capped
        box = np.array([rel[:, 0].min(), rel[:, 1].min(), rel[:, 0].max(), rel[:, 1].max()])
        f = np.concatenate([np.stack([present, mean[:, 0], mean[:, 1]], axis=1).ravel(), centroid,
                            [np.log(spread)], box, dense.type_probs.astype(np.float64)])
        return f.astype(np.float32), np.array([centroid[0], centroid[1], spread])

    @staticmethod
    def target(position_cam: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """(3,) regression target of a camera-frame position given the feature's [cx, cy, spread]."""
        x, y, z = (float(v) for v in position_cam)
        return np.array([np.log(z) + np.log(ref[2]), (x / z - ref[0]) / ref[2], (y / z - ref[1]) / ref[2]])

    @staticmethod
    def position(target: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`target`: (3,) camera-frame position, metres."""
        z = float(np.exp(target[0]) / ref[2])
        return np.array([(ref[0] + target[1] * ref[2]) * z, (ref[1] + target[2] * ref[2]) * z, z])


class PositionNet(nn.Module):
    """Standardised features -> (log-depth term, x offset, y offset)."""

    def __init__(self, cfg: PositionNetConfig = PositionNetConfig()):
        super().__init__()
        self.cfg = cfg
        n, h = cfg.num_features, cfg.hidden
        self.register_buffer("mu", torch.zeros(n))
        self.register_buffer("sigma", torch.ones(n))
        self.mlp = nn.Sequential(nn.Linear(n, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, 3))

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        return self.mlp((f - self.mu) / self.sigma)


def fit_position_net(features: np.ndarray, targets: np.ndarray, cfg: PositionNetConfig = PositionNetConfig(),
                     epochs: int = 400, lr: float = 2e-3, weight_decay: float = 1e-3, seed: int = 0,
                     batch_size: int = 256) -> PositionNet:
    """Train with the L1 loss (the paper's) on (N, F) features and (N, 3) targets."""
    torch.manual_seed(seed)
    net = PositionNet(cfg)
    x = torch.from_numpy(np.asarray(features, np.float32))
    y = torch.from_numpy(np.asarray(targets, np.float32))
    net.mu.copy_(x.mean(0))
    net.sigma.copy_(x.std(0).clamp(min=1e-3))
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        order = torch.randperm(len(x), generator=gen)
        for s in range(0, len(x), batch_size):
            idx = order[s:s + batch_size]
            loss = torch.nn.functional.l1_loss(net(x[idx]), y[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        sched.step()
    return net.eval()


def save_position_net(path: str | Path, net: PositionNet, meta: dict) -> None:
    from perceive.network.weights import save_payload

    save_payload(path, FORMAT, asdict(net.cfg), net.state_dict(), {**meta, "config": asdict(net.cfg)})


def load_position_net(path: str | Path) -> tuple[PositionNet, dict]:
    """Load safely (weights_only); InputError for a missing, corrupt or foreign file."""
    from perceive.network.weights import load_payload

    payload, meta = load_payload(path, FORMAT, "position-regressor")
    try:
        net = PositionNet(PositionNetConfig(**json.loads(payload["config"])))
        net.load_state_dict(payload["state_dict"])
    except (KeyError, TypeError, RuntimeError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: weights do not fit the position network ({str(e).splitlines()[0][:120]})") from None
    return net.eval(), meta


class LearnedPosition:
    """Loaded regressor + featurizer: ``predict(dense, cam)`` -> (3,) camera-frame position or None."""

    def __init__(self, path: str | Path | None, mesh, mean_vertices: np.ndarray, lookup=None):
        path = DEFAULT_POSITION_WEIGHTS if path is None else path
        self.net, self.meta = load_position_net(path)
        self.path = Path(path)
        self.featurizer = PositionFeaturizer(mesh, mean_vertices, self.net.cfg, lookup)

    def predict_many(self, dense: list[DenseCorrespondence], cam: CameraIntrinsics) -> list[np.ndarray | None]:
        feats = [self.featurizer.features(d, cam) for d in dense]
        ok = [i for i, f in enumerate(feats) if f is not None]
        out: list[np.ndarray | None] = [None] * len(dense)
        if not ok:
            return out
        with torch.no_grad():
            t = self.net(torch.from_numpy(np.stack([feats[i][0] for i in ok]))).numpy().astype(np.float64)
        for j, i in enumerate(ok):
            out[i] = PositionFeaturizer.position(t[j], feats[i][1])
        return out
