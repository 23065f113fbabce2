"""Regenerate the README's pictures of the demo capture from today's code:

- docs/images/demo_preview.png: frame 30 of `permo-capture --demo --preview` (source | render);
- docs/images/demo_bev.png: the demo capture from above (`permo scene plot`);
- docs/images/edit_before_after.jpg: the demo clip's frame 30 over the same frame after
  `permo scene render-over` with the edits below;
- docs/images/captured_scene.png: the clip's frame 30 over the capture rendered in Blender (bpy) in a
  new environment at that frame (skipped, with a message, where bpy is not installed).

    .venv/bin/python tools/make_pictures.py [--work DIR] [--frame 30]

`--work` keeps the capture and the intermediate files (default: a temporary folder). The edit ids are
the README's picture edits (docs/usage.md, "Drawing the edit over the video"); they name tracks of the
demo capture, so `permo scene info` on the capture tells whether they still fit.
"""

from __future__ import annotations

import argparse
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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", type=Path, help="keep the capture and intermediate files here")
    p.add_argument("--frame", type=int, default=30, help="the frame shown (default 30)")
    args = p.parse_args()
    if args.work:
        args.work.mkdir(parents=True, exist_ok=True)
        make(args.work.resolve(), args.frame)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            make(Path(tmp), args.frame)


if __name__ == "__main__":
    main()
