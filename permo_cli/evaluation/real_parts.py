"""``permo eval real-parts``: part maps of the dense head on real photos with part polygons.

Scored on the 9 merged classes of :mod:`training.real_parts` (front_face, hood,
front_windshield, rear_windshield, trunk, rear_face, left_doors, right_doors, wheel; a prediction of
any of the four wheels counts as wheel), over the annotated pixels only: unannotated car pixels
(roof, fenders, quarters) are unknown, so predicting e.g. "roof" there is neither right nor wrong,
while predicting it on an annotated door is wrong. Per-class IoU, their mean (``miou``, percent)
and pixel accuracy.

Boxes: ``gt`` is the tight box of all the car's polygons (padded by the network as in training),
``detector`` the configured detector's vehicle boxes (all of them are painted, larger boxes first).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from core.errors import InputError
from perceive.detect import DEFAULT_DETECTOR, DETECTOR_NAMES
from permo_cli.common import add_verbosity_args
from permo_cli.report import emit


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("real-parts", help="merged-class part IoU of the dense head on real photos with part polygons",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--annotations", required=True, metavar="COCO_JSON",
                   help="COCO polygons of the Car Parts classes (e.g. car_parts/trainingset/annotations.json)")
    p.add_argument("--images", metavar="DIR", help="the photos (default: JPEGImages/ beside --annotations)")
    p.add_argument("--split", metavar="JSON", help="score only the 'val' list of this split file "
                                                  "(e.g. perceive/data/car_parts_split.json); default: every image")
    p.add_argument("--boxes", choices=("gt", "detector"), default="gt", help="where the dense head's boxes come from")
    p.add_argument("--detector", default=DEFAULT_DETECTOR, choices=DETECTOR_NAMES, help="detector for --boxes detector")
    p.add_argument("--weights", metavar="PT", help="dense-network weights (default: shipped)")
    p.add_argument("--viz", metavar="DIR", help="write side-by-side pictures (labels | prediction) here")
    p.add_argument("--save-pred", metavar="DIR",
                   help="write DIR/<stem>.png per image: uint8 predicted part id at full size "
                        "(0 background, 1..18 = PART_NAMES index + 1)")
    p.add_argument("--max-images", type=int, help="score at most this many images")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    add_verbosity_args(p)
    p.set_defaults(func=run)


def paint_parts(dense: list, height: int, width: int) -> np.ndarray:
    """(height, width) uint8 part class map painted from dense results (earlier ones keep overlaps)."""
    from core.types import CameraIntrinsics
    from perceive.dense_maps import part_map_from_dense

    # part_map_from_dense only reads the image size from the camera.
    cam = CameraIntrinsics(fx=1.0, fy=1.0, cx=width / 2, cy=height / 2, width=width, height=height)
    return part_map_from_dense(dense, cam)


def evaluate(samples: Iterable, predict: Callable[[np.ndarray, np.ndarray], np.ndarray],
             on_image: Callable | None = None) -> dict:
    """Score ``predict(image, gt_box) -> (H, W) uint8 part map`` on RealPartsImage samples.

    ``on_image(sample, part_map)`` is called per image (for pictures and saved predictions)."""
    from training.real_parts import confusion, part_to_merged_lut, scores

    lut = part_to_merged_lut()
    conf = None
    n = 0
    for s in samples:
        part = predict(s.image, s.box_xyxy)
        if part.shape != s.labels.shape:
            raise ValueError(f"prediction of {s.stem} is {part.shape}, labels are {s.labels.shape}")
        c = confusion(lut[part], s.labels)
        conf = c if conf is None else conf + c
        n += 1
        if on_image is not None:
            on_image(s, part)
    if conf is None:
        raise InputError("no annotated image to score")
    return {**scores(conf), "images": n}


def side_by_side(sample, part: np.ndarray) -> np.ndarray:
    """RGB picture: the photo with its merged labels | the photo with the predicted parts."""
    import cv2

    from perceive.viz import part_palette
    from training.real_parts import MERGED_MEMBERS

    pal = part_palette()
    # Show labels in the colour of their first member part, so both halves share one palette.
    gt_parts = np.zeros_like(sample.labels)
    for k, members in enumerate(MERGED_MEMBERS):
        gt_parts[sample.labels == k + 1] = members[0]
    halves = []
    for lab in (gt_parts, part):
        img = sample.image.copy()
        m = lab > 0
        img[m] = (0.4 * img[m] + 0.6 * pal[lab[m]]).astype(np.uint8)
        halves.append(img)
    out = np.concatenate(halves, axis=1)
    cv2.putText(out, "labels", (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
    cv2.putText(out, "prediction", (sample.image.shape[1] + 6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
    return out


def run(args: argparse.Namespace) -> int:
    import cv2

    from core.types import Detection
    from training.real_parts import iter_real_parts, load_annotations, read_split

    ann = Path(args.annotations)
    images = Path(args.images) if args.images else ann.parent / "JPEGImages"
    if not ann.is_file():
        raise InputError(f"--annotations {ann}: no such file")
    if not images.is_dir():
        raise InputError(f"--images {images}: no such folder")
    load_annotations(ann)  # fails early and in one line on a file that is not COCO
    stems = set(read_split(args.split)["val"]) if args.split else None
    out_dirs = [Path(d) for d in (args.viz, args.save_pred) if d]
    for d in out_dirs:
        d.mkdir(parents=True, exist_ok=True)

    from perceive.network.infer import DenseHead
    from perceive.vehicle_model import load_default_model

    head = DenseHead(args.weights, "cpu", load_default_model().template.mesh)
    detector = None
    if args.boxes == "detector":
        from perceive.detect import make_detector

        detector = make_detector(args.detector, "default")

    def predict(image: np.ndarray, box: np.ndarray) -> np.ndarray:
        if detector is None:
            dets = [Detection(box.astype(np.float64), 1.0, "car", "gt")]
        else:
            dets = sorted(detector.detect(image), key=lambda d: -float(np.prod(d.box_xyxy[2:] - d.box_xyxy[:2])))
        return paint_parts(head.predict(image, dets), *image.shape[:2])

    def on_image(sample, part):
        from core.fsio import atomic_path
        from perceive.viz import write_png

        if args.save_pred:
            _ok, buf = cv2.imencode(".png", part)
            with atomic_path(Path(args.save_pred) / f"{sample.stem}.png") as tmp:
                tmp.write_bytes(buf.tobytes())
        if args.viz:
            write_png(Path(args.viz) / f"{sample.stem}.png", side_by_side(sample, part))

    samples = iter_real_parts(ann, images, stems)
    if args.max_images:
        samples = (s for i, s in zip(range(args.max_images), samples))
    from core.log import progress

    res = evaluate(progress(samples, desc="eval real-parts", unit="img"), predict, on_image)
    res = {"miou": res["miou"], "per_class": res["per_class"], "pixel_accuracy": res["pixel_accuracy"],
           "images": res["images"], "boxes": args.boxes, "weights": str(head.path),
           "split": str(args.split) if args.split else None}
    def text(_report, _args) -> None:
        print(f"merged part mIoU {res['miou']:.1f}, pixel accuracy {res['pixel_accuracy']:.1f}% "
              f"over {res['images']} images ({args.boxes} boxes)")
        for k, v in res["per_class"].items():
            print(f"  {k:18s} {'-' if v is None else f'{v:5.1f}'}")

    emit(res, args, text)
    return 0
