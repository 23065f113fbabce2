"""Real part labels: class mapping, polygon rasterising, merged scoring, the partial-label loss, the encoder."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from core.errors import InputError
from core.types import PART_NAMES
from perceive.network.config import PRESETS
from perceive.network.outputs import RawDenseOutput
from training.data import REAL_BACKGROUND, build_real_bank, make_real_batch
from training.losses import merged_membership, partial_label_loss
from training.real_parts import (
    MERGED_CLASSES,
    SOURCE_TO_MERGED,
    confusion,
    iter_real_parts,
    part_to_merged_lut,
    read_split,
    scores,
    split_stems,
)

CATS = ["_background_", "back_bumper", "back_glass", "back_left_door", "back_left_light", "back_right_door",
        "back_right_light", "front_bumper", "front_glass", "front_left_door", "front_left_light", "front_right_door",
        "front_right_light", "hood", "left_mirror", "right_mirror", "tailgate", "trunk", "wheel"]


def write_fixture(tmp_path, images: dict[str, list[tuple[str, list[float]]]], size=(64, 80)):
    """A tiny Car Parts-style COCO file: per image, (class name, flat polygon) pairs."""
    import cv2

    (tmp_path / "JPEGImages").mkdir()
    coco = {"images": [], "annotations": [], "categories": [{"id": i + 1, "name": n} for i, n in enumerate(CATS)]}
    aid = 1
    for iid, (name, polys) in enumerate(images.items(), start=1):
        h, w = size
        img = np.full((h, w, 3), 90, np.uint8)
        cv2.imwrite(str(tmp_path / "JPEGImages" / f"{name}.jpg"), img)
        coco["images"].append({"id": iid, "file_name": f"{name}.jpg", "width": w, "height": h})
        for cls, poly in polys:
            coco["annotations"].append({"id": aid, "image_id": iid, "category_id": CATS.index(cls) + 1,
                                        "segmentation": [poly], "iscrowd": 0})
            aid += 1
    path = tmp_path / "annotations.json"
    path.write_text(json.dumps(coco))
    return path


def rect(x1, y1, x2, y2):
    return [x1, y1, x2, y1, x2, y2, x1, y2]


def test_every_source_class_maps_and_members_are_parts():
    assert set(SOURCE_TO_MERGED) == set(CATS[1:])
    assert set(SOURCE_TO_MERGED.values()) == set(MERGED_CLASSES)
    lut = part_to_merged_lut()
    # Every wheel counts as "wheel"; roof and fenders are no merged class.
    for w in ("wheel_front_left", "wheel_front_right", "wheel_rear_left", "wheel_rear_right"):
        assert MERGED_CLASSES[lut[PART_NAMES.index(w) + 1] - 1] == "wheel"
    for p in ("roof", "left_front_fender", "chassis"):
        assert lut[PART_NAMES.index(p) + 1] == 0
    assert lut[PART_NAMES.index("left_doors") + 1] == MERGED_CLASSES.index("left_doors") + 1


def test_rasterise_merges_classes_and_box(tmp_path):
    ann = write_fixture(tmp_path, {"a": [("front_bumper", rect(10, 40, 50, 50)), ("front_left_light", rect(10, 30, 20, 40)),
                                         ("wheel", rect(60, 40, 70, 60))]})
    (s,) = list(iter_real_parts(ann, tmp_path / "JPEGImages", min_labelled_px=1))
    ff = MERGED_CLASSES.index("front_face") + 1
    assert (s.labels == ff).sum() == 40 * 10 + 10 * 10
    assert (s.labels == MERGED_CLASSES.index("wheel") + 1).sum() == 10 * 20
    np.testing.assert_array_equal(s.box_xyxy, [10, 30, 70, 60])


def test_scores_known_ious():
    gt = np.zeros((10, 10), np.uint8)
    gt[:, :5] = 1  # front_face on the left half
    gt[:, 5:] = 2  # hood on the right half
    pred = np.zeros_like(gt)
    pred[:, :6] = 1  # one column of hood predicted as front_face
    pred[:, 6:] = 2
    s = scores(confusion(pred, gt))
    assert s["per_class"]["front_face"] == pytest.approx(100 * 50 / 60)
    assert s["per_class"]["hood"] == pytest.approx(100 * 40 / 50)
    assert s["per_class"]["wheel"] is None  # absent from the labels: not averaged
    assert s["miou"] == pytest.approx((100 * 50 / 60 + 100 * 40 / 50) / 2)
    assert s["pixel_accuracy"] == pytest.approx(90.0)
    # Unannotated pixels never count, whatever is predicted there.
    gt2 = gt.copy()
    gt2[:, 5] = 0
    assert scores(confusion(pred, gt2))["per_class"]["hood"] == pytest.approx(100.0)


def test_eval_real_parts_on_fixture(tmp_path, capsys):
    """The command's pipeline with a head that paints exact (and then shifted) parts gives the expected IoUs."""
    from permo_cli.evaluation.real_parts import evaluate

    ann = write_fixture(tmp_path, {"a": [("hood", rect(10, 10, 30, 30)), ("back_glass", rect(40, 10, 60, 30))]})
    samples = list(iter_real_parts(ann, tmp_path / "JPEGImages", min_labelled_px=1))
    hood, rear = PART_NAMES.index("hood") + 1, PART_NAMES.index("rear_windshield") + 1
    roof = PART_NAMES.index("roof") + 1

    def exact(image, box):
        p = np.zeros(image.shape[:2], np.uint8)
        p[10:30, 10:30], p[10:30, 40:60] = hood, rear
        return p

    r = evaluate(samples, exact)
    assert r["miou"] == pytest.approx(100.0) and r["images"] == 1

    def shifted(image, box):  # hood 5 px to the right; the rear window's left quarter called roof
        p = np.zeros(image.shape[:2], np.uint8)
        p[10:30, 15:35], p[10:30, 40:45], p[10:30, 45:60] = hood, roof, rear
        return p

    r = evaluate(samples, shifted)
    # The 5 px of hood beyond the label fall on unannotated pixels: not counted against it.
    assert r["per_class"]["hood"] == pytest.approx(75.0)
    assert r["per_class"]["rear_windshield"] == pytest.approx(75.0)
    assert r["pixel_accuracy"] == pytest.approx(100 * (300 + 300) / 800)


def test_split_is_fixed_and_disjoint(tmp_path):
    stems = [f"train{i}" for i in range(20)]
    a, b = split_stems(stems, 5, seed=13), split_stems(list(reversed(stems)), 5, seed=13)
    assert a == b and len(a[1]) == 5 and not set(a[0]) & set(a[1])
    (tmp_path / "s.json").write_text(json.dumps({"train": a[0], "val": a[1]}))
    assert read_split(tmp_path / "s.json")["val"] == a[1]
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(InputError):
        read_split(tmp_path / "bad.json")


def test_shipped_split_covers_the_training_set(testdata):
    from training.real_parts import DEFAULT_SPLIT

    split = read_split(DEFAULT_SPLIT)
    assert len(split["val"]) == 60 and len(split["train"]) == 340 and not set(split["train"]) & set(split["val"])
    names = {p.stem for p in (testdata / "car_parts" / "trainingset" / "JPEGImages").glob("*.jpg")}
    assert set(split["train"]) | set(split["val"]) <= names


def test_partial_label_loss_merged_and_ignored():
    mem = merged_membership(19)
    n, m = 1, 4
    logits = torch.zeros(n, 19, m, m)
    wheels = [PART_NAMES.index(w) + 1 for w in PART_NAMES if w.startswith("wheel")]
    labels = torch.zeros(n, m, m, dtype=torch.long)
    labels[0, 0, 0] = MERGED_CLASSES.index("wheel") + 1
    out = RawDenseOutput(mask_logits=torch.zeros(n, m, m), part_logits=logits.requires_grad_(),
                         uv=torch.zeros(n, 18, 2, m, m), type_logits=torch.zeros(n, 7))
    terms = partial_label_loss(out, labels, mem)
    # Uniform over 19 classes: P(any of 4 wheels) = 4/19.
    assert float(terms["real_part"]) == pytest.approx(-np.log(4 / 19), rel=1e-5)
    terms["real_part"].backward()
    g = out.part_logits.grad[0, :, 0, 0]
    assert torch.isfinite(out.part_logits.grad).all()
    assert (g[wheels] < 0).all() and (g[[c for c in range(19) if c not in wheels]] > 0).all()
    assert float(out.part_logits.grad[0, :, 1:, :].abs().sum()) == 0.0  # unknown pixels give no gradient
    # Background pixels push the mask down and the background class up.
    labels[0, 0, 0] = REAL_BACKGROUND
    assert float(partial_label_loss(out, labels, mem)["real_part"]) == pytest.approx(np.log(19), rel=1e-5)


def test_real_bank_crops_and_labels(tmp_path):
    ann = write_fixture(tmp_path, {"a": [("hood", rect(20, 20, 60, 44))]}, size=(64, 80))
    samples = list(iter_real_parts(ann, tmp_path / "JPEGImages", min_labelled_px=1))
    net, _cfg = PRESETS["tiny-lite0"]
    bank = build_real_bank(samples, net)
    crops, labels = make_real_batch(bank, torch.tensor([0]), net, None, None)
    assert crops.shape == (1, 3, net.crop_size, net.crop_size) and labels.shape == (1, net.out_size, net.out_size)
    hood = MERGED_CLASSES.index("hood") + 1
    assert (labels == hood).any() and (labels == REAL_BACKGROUND).any()
    # The centre of the crop is the centre of the car's box: hood.
    assert int(labels[0, net.out_size // 2, net.out_size // 2]) == hood


def test_pretrained_encoder_loads_imagenet_weights():
    from perceive.network.backbone import load_pretrained_lite0
    from perceive.network.model import PretrainedDenseNet, make_dense_net

    net, _ = PRESETS["tiny-lite0"]
    model = make_dense_net(net)
    assert isinstance(model, PretrainedDenseNet)
    before = model.encoder._blocks[4]._project_conv.weight.clone()
    keys = load_pretrained_lite0(model.encoder)
    assert "_blocks.10._project_conv.weight" in keys and not torch.equal(before, model.encoder._blocks[4]._project_conv.weight)
    out = model.eval()(torch.rand(2, 3, net.crop_size, net.crop_size))
    assert out.part_logits.shape == (2, 19, net.out_size, net.out_size) and out.type_logits.shape == (2, 7)


def test_train_with_real_parts_freezes_and_saves(tmp_path):
    """A tiny run with real crops: frozen blocks stay as loaded, the metafile names the real data and backbone."""
    from perceive.network.backbone import load_pretrained_lite0
    from perceive.network.model import make_dense_net
    from perceive.network.weights import load_weights
    from tests.perceive.network.test_dense_network import RECTS, toy_image
    from training.data import build_bank
    from training.train import train

    net, cfg = PRESETS["tiny-lite0"]
    ann = write_fixture(tmp_path, {"a": [("hood", rect(20, 20, 60, 44))], "b": [("wheel", rect(10, 30, 30, 50))]})
    real = build_real_bank(list(iter_real_parts(ann, tmp_path / "JPEGImages", min_labelled_px=1)), net)
    bank = build_bank([toy_image(s) for s in range(3)], net, RECTS, cfg.min_visible_px)
    val = train(bank, bank, net, cfg, tmp_path / "run", real_bank=real, real_val_bank=real)
    assert "real_miou" in val
    model, meta = load_weights(tmp_path / "run" / "model.pt")
    ref = make_dense_net(net)
    load_pretrained_lite0(ref.encoder)
    for k in ("_conv_stem.weight", "_blocks.2._depthwise_conv.weight", "_blocks.2._bn1.running_mean"):
        assert torch.equal(model.encoder.state_dict()[k], ref.encoder.state_dict()[k]), k
    assert not torch.equal(model.encoder.state_dict()["_blocks.9._project_conv.weight"],
                           ref.encoder.state_dict()["_blocks.9._project_conv.weight"])
    assert meta["pretrained_encoder"]["licence"] == "Apache-2.0" and meta["real_train_crops"] == 2


@pytest.mark.external
@pytest.mark.slow
def test_shipped_head_on_car_parts_validation(testdata, tmp_path, capsys):
    """The shipped weights on the 60 held-out real photos: the issue's target is merged mIoU 60
    (dense_v3, trained on synthetic data only, scored 11.2 here)."""
    from permo_cli.main import permo_main
    from training.real_parts import DEFAULT_SPLIT

    root = testdata / "car_parts" / "trainingset"
    pred = tmp_path / "pred"
    assert permo_main(["eval", "real-parts", "--annotations", str(root / "annotations.json"), "--split",
                       str(DEFAULT_SPLIT), "--save-pred", str(pred), "--json", "-q"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["images"] == 60 and r["boxes"] == "gt"
    assert r["miou"] >= 60.0, r
    assert all(v is not None and v > 40.0 for v in r["per_class"].values()), r["per_class"]
    import cv2

    first = min(read_split(DEFAULT_SPLIT)["val"])
    saved = cv2.imread(str(pred / f"{first}.png"), cv2.IMREAD_UNCHANGED)
    assert saved.dtype == np.uint8 and saved.shape == (512, 512) and saved.max() <= 18 and saved.max() > 0
