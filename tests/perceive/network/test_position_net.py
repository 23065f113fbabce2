"""The learned initial-position regressor: features, target coding, training, safe weights, CLI."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from core.errors import InputError
from core.types import CameraIntrinsics, Detection
from perceive.network.position_net import (
    PositionFeaturizer,
    PositionNet,
    anchor_points,
    fit_position_net,
    load_position_net,
    save_position_net,
)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from synth.dataset import GenConfig, camera_rig, generate_dataset

    out = tmp_path_factory.mktemp("pos") / "data"
    generate_dataset(out, 3, GenConfig(rig=camera_rig("kitti"), seed=21, min_vehicles=2, max_vehicles=4), workers=1)
    return out


@pytest.fixture(scope="module")
def model():
    from perceive.vehicle_model import load_default_model

    return load_default_model()


def _oracle_dense(dataset, stem="000000"):
    from benchmarks.network.oracle import dense_from_labels
    from training.synth_data import read_sample

    meta = json.loads((dataset / "labels" / f"{stem}.json").read_text())
    s = read_sample(dataset, stem)
    v = max(meta["vehicles"], key=lambda v: v.get("visible_px", 0))
    det = Detection(np.asarray(v["box2d_visible_xyxy"], np.float64), 1.0, "car", "gt")
    c = meta["camera"]
    cam = CameraIntrinsics(fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"], width=c["width"], height=c["height"])
    return dense_from_labels(s.instance, s.part, s.uv, int(v["instance_id"]), det, v["type"]), cam, v


def test_target_coding_inverts_exactly():
    ref = np.array([0.12, 0.05, 0.04])
    for p in ([2.0, 1.5, 12.0], [-8.0, 1.6, 45.0]):
        np.testing.assert_allclose(PositionFeaturizer.position(PositionFeaturizer.target(np.array(p), ref), ref), p,
                                   rtol=1e-12)


def test_anchors_cover_the_template(model):
    v = np.asarray(model.basis.mean_vertices)
    a = anchor_points(v, 48)
    np.testing.assert_array_equal(a, anchor_points(v, 48))
    assert len(np.unique(a, axis=0)) == 48
    # Every vertex lies within a vehicle-scale fraction of some anchor (even coverage, not a cluster).
    d = np.min(np.linalg.norm(v[:, None] - a[None], axis=2), axis=1)
    assert d.max() < 0.25 * np.ptp(v, axis=0).max()


def test_features_do_not_change_with_apparent_size(dataset, model):
    """Shrinking the image region about the principal point (the vehicle twice as far, to first order)
    leaves the layout part of the feature and the depth target's size-free term unchanged."""
    dense, cam, v = _oracle_dense(dataset)
    fz = PositionFeaturizer(model.template.mesh, model.basis.mean_vertices)
    f1, r1 = fz.features(dense, cam)
    c = np.array([cam.cx, cam.cy, cam.cx, cam.cy])
    far = dataclasses.replace(dense, box_xyxy=((dense.box_xyxy - c) * 0.5 + c).astype(np.float32))
    f2, r2 = fz.features(far, cam)
    k = fz.cfg.num_anchors
    np.testing.assert_allclose(f1[: 3 * k], f2[: 3 * k], atol=1e-4)
    np.testing.assert_allclose(r2[2], 0.5 * r1[2], rtol=1e-5)
    t = np.asarray(v["T_cam_from_vehicle"])[:3, 3]
    assert PositionFeaturizer.target(t, r1)[0] == pytest.approx(PositionFeaturizer.target(2 * t, r2)[0], abs=1e-5)


def test_training_fits_a_known_function():
    rng = np.random.default_rng(0)
    n_feat = PositionNet().cfg.num_features
    x = rng.normal(size=(1500, n_feat)).astype(np.float32)
    y = np.stack([x[:, 0] - 0.5 * x[:, 3], np.tanh(x[:, 1]), 0.2 * x[:, 2] ** 2], 1).astype(np.float32)
    net = fit_position_net(x[:1200], y[:1200], epochs=60)
    with torch.no_grad():
        err = (net(torch.from_numpy(x[1200:])) - torch.from_numpy(y[1200:])).abs().mean().item()
    # Well under the error of predicting the mean (1.0 on this scale) on held-out rows.
    assert err < 0.5 * np.abs(y[1200:] - y[:1200].mean(0)).mean()


def test_weights_round_trip_and_bad_files(tmp_path):
    net = PositionNet()
    path = tmp_path / "p.pt"
    save_position_net(path, net, {"note": "test"})
    loaded, meta = load_position_net(path)
    assert meta["note"] == "test" and meta["format"] == "permo-position/1"
    f = torch.randn(4, net.cfg.num_features)
    torch.testing.assert_close(loaded(f), net(f))
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(InputError, match="sha256"):
        load_position_net(path)
    (tmp_path / "p.meta.json").unlink()
    with pytest.raises(InputError, match="not a loadable"):
        load_position_net(path)
    other = tmp_path / "o.pt"
    torch.save({"format": "something-else"}, other)
    with pytest.raises(InputError, match="not a PerMO position"):
        load_position_net(other)
    with pytest.raises(InputError, match="does not exist"):
        load_position_net(tmp_path / "missing.pt")


@pytest.mark.slow
def test_train_position_cli_writes_loadable_weights(dataset, tmp_path):
    from permo_cli.main import permo_main

    out = tmp_path / "pos.pt"
    assert permo_main(["train-position", "--data", str(dataset), "--out", str(out), "--epochs", "20",
                       "--threads", "1", "-q"]) == 0
    _, meta = load_position_net(out)
    val = meta["validation"]
    assert val["learned"]["n"] == val["geometric"]["n"] > 0
    assert np.isfinite(val["learned"]["median_m"])
    assert meta["data"]["train_vehicles"] > 0


def test_shipped_regressor_loads_and_beats_the_geometric_estimate():
    from perceive.network.position_net import DEFAULT_POSITION_WEIGHTS

    _, meta = load_position_net(DEFAULT_POSITION_WEIGHTS)
    val = meta["validation"]
    # The reason it is the default (measured on the held-out seed-200 split when it was trained).
    assert val["learned"]["median_m"] < val["geometric"]["median_m"]
    assert val["learned"]["n"] >= 500
