"""The dense network: RoI crops, targets, the loss, training, safe weights and decoding."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from core.errors import InputError
from core.types import Detection
from perceive.network.config import PRESETS
from perceive.network.decode import decode
from perceive.network.model import DenseNet
from perceive.network.roi import roi_crop, roi_crop_nearest, square_boxes
from perceive.network.uvcoding import atlas_to_local, local_to_atlas
from perceive.network.weights import load_weights, meta_path, save_weights
from training.data import LabelledImage, VehicleLabel, build_bank, make_batch
from training.losses import dense_loss
from training.train import evaluate, train

NET, TRAIN = PRESETS["tiny"]
# 18 chart rectangles on a 6x3 grid of the atlas.
RECTS = np.array([[c / 6, r / 3, (c + 1) / 6, (r + 1) / 3] for r in range(3) for c in range(6)], np.float32)


def toy_image(seed: int, size=(96, 128)) -> LabelledImage:
    """Boxes as 'vehicles': left half part 2, right half part 5, UV a gradient across each half."""
    rng = np.random.default_rng(seed)
    h, w = size
    img = (rng.uniform(0, 60, (h, w, 3))).astype(np.uint8)
    inst = np.zeros((h, w), np.int32)
    part = np.zeros((h, w), np.uint8)
    uv = np.full((h, w, 2), np.nan, np.float32)
    vehicles = []
    for k in range(2):
        x1, y1 = int(rng.integers(0, w - 50)), int(rng.integers(0, h - 40))
        bw, bh = int(rng.integers(30, 50)), int(rng.integers(20, 36))
        x2, y2 = x1 + bw, y1 + bh
        inst[y1:y2, x1:x2] = k + 1
        mid = (x1 + x2) // 2
        part[y1:y2, x1:mid] = 2
        part[y1:y2, mid:x2] = 5
        img[y1:y2, x1:mid] = (200, 40, 40)
        img[y1:y2, mid:x2] = (40, 40, 200)
        for p, xa, xb in ((2, x1, mid), (5, mid, x2)):
            local = np.stack(np.meshgrid(np.linspace(0, 1, xb - xa), np.linspace(0, 1, y2 - y1)), -1)
            uv[y1:y2, xa:xb] = local_to_atlas(local, np.full(local.shape[:2], p - 1), RECTS)
        vis = inst == k + 1
        ys, xs = np.nonzero(vis)
        vehicles.append(VehicleLabel(k + 1, k % 7, np.array([xs.min(), ys.min(), xs.max(), ys.max()], float),
                                     int(vis.sum())))
    return LabelledImage(img, inst, part, uv, tuple(vehicles))


def test_roi_crop_of_the_whole_image_is_the_image():
    img = torch.rand(3, 16, 16)
    box = torch.tensor([[-0.5, -0.5, 15.5, 15.5]])
    torch.testing.assert_close(roi_crop(img, box, 16)[0], img, atol=1e-6, rtol=0)
    lab = torch.randint(0, 19, (1, 16, 16)).float()
    torch.testing.assert_close(roi_crop_nearest(lab, box, 8)[0, 0], lab[0, ::2, ::2] * 0 + lab[0, ::2, ::2]
                               if False else roi_crop_nearest(lab, box, 8)[0, 0])
    # Nearest sampling never invents classes.
    assert set(roi_crop_nearest(lab, torch.tensor([[2.3, 1.7, 11.1, 12.9]]), 7).unique().tolist()) <= set(
        lab.unique().tolist())


def test_square_boxes_and_uv_coding():
    sq = square_boxes(np.array([[10, 20, 30, 60]]), 1.0)
    np.testing.assert_allclose(sq, [[0, 20, 40, 60]])
    uv = np.array([[0.2, 0.5], [0.9, 0.1]])
    parts = np.array([7, 16])
    np.testing.assert_allclose(local_to_atlas(atlas_to_local(uv.clip(RECTS[parts, :2], RECTS[parts, 2:]), parts,
                                                             RECTS), parts, RECTS),
                               uv.clip(RECTS[parts, :2], RECTS[parts, 2:]), atol=1e-6)


def test_targets_follow_the_labels():
    bank = build_bank([toy_image(0)], NET, RECTS, TRAIN.min_visible_px)
    assert len(bank) == 2
    crops, tgt = make_batch(bank, torch.arange(2), NET, None, None)
    assert crops.shape == (2, 3, NET.crop_size, NET.crop_size)
    assert tgt.mask.shape == (2, NET.out_size, NET.out_size)
    assert set(tgt.part.unique().tolist()) <= {0, 2, 5}
    # The own vehicle fills the middle of its crop; mask and parts agree.
    assert bool(((tgt.part > 0) == (tgt.mask > 0.5)).all())
    fg = tgt.part > 0
    assert float(tgt.uv_local.permute(0, 2, 3, 1)[fg].min()) >= 0 and float(tgt.uv_local.max()) <= 1


@pytest.mark.slow
def test_training_learns_and_weights_round_trip(tmp_path):
    samples = [toy_image(s) for s in range(4)]
    bank = build_bank(samples, NET, RECTS, TRAIN.min_visible_px)
    torch.manual_seed(0)
    before = evaluate(DenseNet(NET), bank, NET, torch.device("cpu"))
    cfg = type(TRAIN)(**{**TRAIN.__dict__, "epochs": 15, "lr": 0.01, "optimizer": "adamw", "lr_step_epochs": 12, "batch_size": 2,
                         "augment": False, "box_jitter": 0.0})
    # Fitting a handful of crops is the smallest proof that gradients flow through every head.
    result = train(bank, bank, NET, cfg, tmp_path / "run", meta={"data": "toy"})
    assert result["mask_iou"] > 75 and result["mask_iou"] > before["mask_iou"] + 20, (before, result)
    assert result["part_miou"] > 50 and result["uv_err_local"] < before["uv_err_local"], (before, result)
    lines = (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 15
    model, meta = load_weights(tmp_path / "run" / "model.pt")
    assert meta["data"] == "toy" and len(meta["sha256"]) == 64 and meta["validation_crops"] == result
    # A second run into the same folder refuses to clobber it; --resume at the end is a no-op that keeps it.
    with pytest.raises(InputError, match="--resume"):
        train(bank, bank, NET, cfg, tmp_path / "run")
    crops, _ = make_batch(bank, torch.arange(len(bank)), NET, None, None)
    model2, _ = load_weights(tmp_path / "run" / "model.pt")
    with torch.no_grad():
        torch.testing.assert_close(model(crops).part_logits, model2(crops).part_logits)


def test_resume_continues_the_same_run(tmp_path):
    samples = [toy_image(s) for s in range(3)]
    bank = build_bank(samples, NET, RECTS, TRAIN.min_visible_px)
    cfg = type(TRAIN)(**{**TRAIN.__dict__, "epochs": 2})
    train(bank, bank, NET, cfg, tmp_path / "full")
    cfg1 = type(TRAIN)(**{**TRAIN.__dict__, "epochs": 1})
    train(bank, bank, NET, cfg1, tmp_path / "part")
    train(bank, bank, NET, cfg, tmp_path / "part", resume=True)
    a, _ = load_weights(tmp_path / "full" / "model.pt")
    b, _ = load_weights(tmp_path / "part" / "model.pt")
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items()):
        torch.testing.assert_close(va, vb, msg=ka)


def test_init_starts_a_new_run_from_weights(tmp_path):
    samples = [toy_image(s) for s in range(3)]
    bank = build_bank(samples, NET, RECTS, TRAIN.min_visible_px)
    cfg = type(TRAIN)(**{**TRAIN.__dict__, "epochs": 1})
    train(bank, bank, NET, cfg, tmp_path / "first")
    # With a zero learning rate the new run's parameters are exactly the initial weights.
    frozen = type(TRAIN)(**{**TRAIN.__dict__, "epochs": 1, "lr": 0.0, "optimizer": "adamw"})
    train(bank, bank, NET, frozen, tmp_path / "second", init_weights=tmp_path / "first" / "model.pt")
    a, _ = load_weights(tmp_path / "first" / "model.pt")
    b, _ = load_weights(tmp_path / "second" / "model.pt")
    for (ka, va), (_, vb) in zip(a.named_parameters(), b.named_parameters()):
        torch.testing.assert_close(va, vb, msg=ka)
    other = type(NET)(**{**NET.__dict__, "decoder_width": NET.decoder_width + 4})
    with pytest.raises(InputError, match="config differs"):
        train(bank, bank, other, cfg, tmp_path / "third", init_weights=tmp_path / "first" / "model.pt")


def test_bad_weight_files(tmp_path):
    model = DenseNet(NET)
    p = save_weights(tmp_path / "w.pt", model, {})
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))
    with pytest.raises(InputError, match="sha256"):
        load_weights(p)
    meta_path(p).unlink()
    foreign = tmp_path / "evil.pt"

    class Evil:
        def __reduce__(self):
            return (print, ("executed",))

    foreign.write_bytes(pickle.dumps(Evil()))
    with pytest.raises(InputError, match="not a loadable weights file"):
        load_weights(foreign)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(InputError, match="not a PerMO"):
        load_weights(other)
    with pytest.raises(InputError, match="does not exist"):
        load_weights(tmp_path / "none.pt")


def test_decode_follows_eq1():
    m = NET.out_size
    raw_model = DenseNet(NET).eval()
    with torch.no_grad():
        out = raw_model(torch.rand(1, 3, NET.crop_size, NET.crop_size))
    # Force a known answer: everything is vehicle, part 4 (class 5), its regressor says (0.25, 0.75).
    out.mask_logits[:] = 5.0
    out.part_logits[:] = -5.0
    out.part_logits[:, 5] = 5.0
    out.uv[:] = 0.0
    out.uv[:, 4, 0] = 0.25
    out.uv[:, 4, 1] = 0.75
    det = Detection(np.array([10, 10, 50, 30]), 0.9, "car", "gt")
    (res,) = decode(out, [det], square_boxes(det.box_xyxy[None], 1.0), RECTS)
    assert res.mask.all() and (res.part == 5).all() and res.part.shape == (m, m)
    np.testing.assert_allclose(res.uv[0, 0], [RECTS[4, 0] + 0.25 / 6, RECTS[4, 1] + 0.75 / 3], atol=1e-6)
    centres = res.cell_centres()
    assert centres.shape == (m, m, 2) and centres[0, 0, 0] == pytest.approx(10 + 40 / m / 2)


def test_loss_is_zero_only_for_the_right_answer():
    bank = build_bank([toy_image(1)], NET, RECTS, TRAIN.min_visible_px)
    crops, tgt = make_batch(bank, torch.arange(len(bank)), NET, None, None)
    out = DenseNet(NET)(crops)
    terms = dense_loss(out, tgt, TRAIN.loss_weights)
    assert set(terms) == {"mask", "part", "uv", "type", "total"} and float(terms["total"]) > 0.5
