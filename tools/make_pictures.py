"""Regenerate the README's pictures of the demo capture from today's code:

- docs/images/demo_preview.png: frame 30 of `permo-capture --demo --preview` (source | render);
- docs/images/demo_bev.png: the demo capture from above (`permo scene plot`);
- docs/images/edit_before_after.jpg: the demo clip's frame 30 over the same frame after
  `permo scene render-over` with the edits below;
- docs/images/captured_scene.png: the clip's frame 30 over the capture rendered in Blender (bpy) in a
  new environment at that frame (skipped, with a message, where bpy is not installed);
- with ``--dashcam``, docs/images/dashcam_before_after.png: a real clip (the Udacity dashcam clip of
  the evaluation data, ``PERMO_TESTDATA``) captured and rendered in Blender in a new environment:
  the undistorted frame, the capture without texture (or the ``--before`` scene, e.g. a capture made
  by an earlier version) and the capture as it is, each cut to the vehicles' box.

    .venv/bin/python tools/make_pictures.py [--work DIR] [--frame 30]
    .venv/bin/python tools/make_pictures.py --dashcam [--before SCENE.usd] [--work DIR] [--frame 20]

`--work` keeps the capture and the intermediate files (default: a temporary folder). The edit ids are
the README's picture edits (docs/usage.md, "Drawing the edit over the video"); they name tracks of the
demo capture, so `permo scene info` on the capture tells whether they still fit.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
IMAGES = REPO / "docs" / "images"
EDIT_MARK = "The picture, from the demo capture"


def run(*argv: str) -> None:
    print("$", " ".join(argv), flush=True)
    subprocess.run(argv, check=True, cwd=REPO)


def picture_edits() -> str:
    """The yaml block that follows the picture's sentence in docs/usage.md: the picture shows what
    the documentation says it shows."""
    text = (REPO / "docs" / "usage.md").read_text()
    after = text[text.index(EDIT_MARK):]
    start = after.index("```yaml\n") + len("```yaml\n")
    return after[start:after.index("```", start)]


def video_frame(path: Path, index: int) -> np.ndarray:
    cap = cv2.VideoCapture(str(path))
    try:
        cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, frame = cap.read()
    finally:
        cap.release()
    if not ok:
        raise SystemExit(f"{path}: no frame {index}")
    return frame


def stack(top: np.ndarray, bottom: np.ndarray) -> np.ndarray:
    """``bottom`` scaled to ``top``'s width, below it."""
    h = round(bottom.shape[0] * top.shape[1] / bottom.shape[1])
    return np.vstack([top, cv2.resize(bottom, (top.shape[1], h), interpolation=cv2.INTER_AREA)])


def write(path: Path, image: np.ndarray) -> None:
    params = [cv2.IMWRITE_JPEG_QUALITY, 90] if path.suffix == ".jpg" else []
    if not cv2.imwrite(str(path), image, params):
        raise SystemExit(f"could not write {path}")
    print("wrote", path.relative_to(REPO), f"{image.shape[1]}x{image.shape[0]}")


def make(work: Path, frame: int) -> None:
    sys.path.insert(0, str(REPO))
    from scenes.capture_run import demo_clip

    clip = demo_clip()
    scene = work / "scene.usd"
    run(str(BIN / "permo-capture"), "--demo", "--out", str(scene), "--preview", str(work / "preview.mp4"),
        "--overwrite", "-q")
    run(str(BIN / "permo"), "scene", "info", str(work / "scene.permo.json"))
    write(IMAGES / "demo_preview.png", video_frame(work / "preview.mp4", frame))
    run(str(BIN / "permo"), "scene", "plot", str(work / "scene.permo.json"), "--out", str(IMAGES / "demo_bev.png"),
        "--size", "700", "--overwrite")

    (work / "edits.yaml").write_text(picture_edits())
    run(str(BIN / "permo"), "scene", "render-over", str(clip), str(work / "scene.permo.json"), "--edits",
        str(work / "edits.yaml"), "--out", str(work / "edited.mp4"), "--overwrite")
    source = video_frame(clip, frame)
    write(IMAGES / "edit_before_after.jpg", stack(source, video_frame(work / "edited.mp4", frame)))

    import importlib.util

    if importlib.util.find_spec("bpy") is None:
        print("bpy is not installed (make blender): captured_scene.png left as it is")
        return
    render = work / "blender.png"
    run(sys.executable, str(REPO / "scenes" / "blender_import.py"), str(scene), "--environment", "--frame",
        str(frame), "--render", str(render), "--resolution", str(source.shape[1]))
    both = stack(source, cv2.imread(str(render)))
    write(IMAGES / "captured_scene.png", cv2.resize(both, (both.shape[1] * 3 // 4, both.shape[0] * 3 // 4),
                                                    interpolation=cv2.INTER_AREA))


def dashcam_clip() -> tuple[Path, Path]:
    """(video, intrinsics) of the dashcam clip in the evaluation data."""
    d = Path(os.environ.get("PERMO_TESTDATA", REPO.parent / "shared" / "testdata")) / "dashcam_udacity"
    video, intr = d / "test_video.mp4", d / "camera_intrinsics.json"
    if not video.is_file() or not intr.is_file():
        raise SystemExit(f"the dashcam clip is not found under {d} (set PERMO_TESTDATA)")
    return video, intr


def capture_frame_and_box(capture: Path, frame: int, pad: int = 40) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """(BGR undistorted frame ``frame`` of the capture's video, (row0, row1, col0, col1) box of the
    captured vehicles there, ``pad`` pixels more on each side)."""
    sys.path.insert(0, str(REPO))
    from core.frames import FrameReader, iter_frames
    from scenes.capture_file import read_capture_file, source_from_file
    from scenes.preview import posed_vehicles, render_instances

    scene = read_capture_file(capture)
    pos = {int(f): i for i, f in enumerate(scene.frame_indices)}
    if frame not in pos:
        raise SystemExit(f"{capture}: frame {frame} was not captured")
    for fr in iter_frames(FrameReader(source_from_file(scene.source, capture.parent), frame), scene.camera):
        inst = render_instances(posed_vehicles(scene, pos[frame]), fr.camera)
        rows, cols = np.nonzero(inst)
        if not len(rows):
            raise SystemExit(f"{capture}: no vehicle in frame {frame}")
        H, W = inst.shape
        box = (max(rows.min() - pad, 0), min(rows.max() + pad + 1, H), max(cols.min() - pad, 0),
               min(cols.max() + pad + 1, W))
        return cv2.cvtColor(np.asarray(fr.image), cv2.COLOR_RGB2BGR), box
    raise SystemExit(f"{capture}: frame {frame} could not be read")


def blender_render(scene: Path, frame: int, width: int, out: Path) -> np.ndarray:
    run(sys.executable, str(REPO / "scenes" / "blender_import.py"), str(scene), "--environment", "--frame",
        str(frame), "--render", str(out), "--resolution", str(width), "--samples", "32")
    return cv2.imread(str(out))


def make_dashcam(work: Path, frame: int, before: Path | None) -> None:
    import importlib.util

    if importlib.util.find_spec("bpy") is None:
        raise SystemExit("bpy is not installed (make blender): the Blender pictures need it")
    video, intr = dashcam_clip()
    after = work / "after" / "scene.usd"
    run(str(BIN / "permo-capture"), str(video), "--intrinsics", str(intr), "--out", str(after), "--overwrite", "-q")
    if before is None:
        before = work / "untextured" / "scene.usd"
        run(str(BIN / "permo-capture"), str(video), "--intrinsics", str(intr), "--out", str(before), "--no-texture",
            "--overwrite", "-q")
    source, (r0, r1, c0, c1) = capture_frame_and_box(work / "after" / "scene.permo.json", frame)
    H, W = source.shape[:2]
    tiles = [source]
    for name, scene in (("before", before), ("after", after)):
        img = blender_render(scene, frame, W, work / f"{name}.png")
        tiles.append(cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA) if img.shape[:2] != (H, W) else img)
    strip = np.vstack([t[r0:r1, c0:c1] for t in tiles])
    scale = 640 / strip.shape[1]
    write(IMAGES / "dashcam_before_after.png", cv2.resize(strip, (640, round(strip.shape[0] * scale)),
                                                          interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_CUBIC))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", type=Path, help="keep the capture and intermediate files here")
    p.add_argument("--frame", type=int, help="the frame shown (default 30, with --dashcam 20)")
    p.add_argument("--dashcam", action="store_true",
                   help="only the dashcam before/after picture (needs the evaluation data and bpy)")
    p.add_argument("--before", type=Path, help="with --dashcam: the 'before' scene (default: a capture without texture)")
    args = p.parse_args()
    if args.before is not None and not (args.dashcam and args.before.is_file()):
        p.error("--before needs --dashcam and an existing scene file")

    def go(work: Path) -> None:
        if args.dashcam:
            make_dashcam(work, 20 if args.frame is None else args.frame, args.before and args.before.resolve())
        else:
            make(work, 30 if args.frame is None else args.frame)

    if args.work:
        args.work.mkdir(parents=True, exist_ok=True)
        go(args.work.resolve())
    else:
        with tempfile.TemporaryDirectory() as tmp:
            go(Path(tmp))


if __name__ == "__main__":
    main()
