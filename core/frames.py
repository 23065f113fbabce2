"""Streaming frame input: a video file, a folder of images, or one image.

Frames are decoded one at a time, so memory stays flat however long the video. Selection is
``start`` (first source index), ``stride`` (keep every k-th) and ``max_frames`` (stop after n kept).

Bad frames mid-stream are reported with their index and skipped (an unreadable image in a folder, a
frame whose size differs from the first) or end the stream cleanly (a video that stops decoding
before its announced end): the frames read so far stay valid.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from core.camera import DEFAULT_HFOV_DEG, Undistorter, intrinsics_from_fov, load_intrinsics_file
from core.errors import InputError
from core.log import get_logger
from core.types import CameraIntrinsics, Frame

# Decoding problems are reported as one InputError; OpenCV's own warnings would add lines of their own
# (where OpenCV was imported before OPENCV_LOG_LEVEL could be set).
cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)

log = get_logger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
DEFAULT_FOLDER_FPS = 10.0
"""Frame rate assumed for a folder of images or a single image (KITTI's rate)."""
MAX_FPS = 1000.0
"""Largest frame rate ``--fps`` accepts, frames per second (high-speed cameras; a larger number is a typo)."""


def check_fps(fps: float | None) -> None:
    """Refuse an ``--fps`` override that is not a finite rate in (0, MAX_FPS] (None: no override)."""
    if fps is not None and not (math.isfinite(fps) and 0.0 < fps <= MAX_FPS):
        raise InputError(f"--fps must be a frame rate in (0, {MAX_FPS:g}] frames per second, got {fps}")


@dataclass(frozen=True)
class SourceInfo:
    """What is known about an input before decoding it all."""

    path: str
    """The input path as given."""
    kind: str
    """'video', 'folder' or 'image'."""
    fps: float
    """Frames per second (from the container for video, DEFAULT_FOLDER_FPS otherwise)."""
    width: int
    """Width of the first frame, pixels."""
    height: int
    """Height of the first frame, pixels."""
    frame_count: int
    """Frames in the source (the container's count for video, which may be approximate)."""
    source_fps: float | None = None
    """The container's rate (DEFAULT_FOLDER_FPS for images) where the caller overrode it with ``fps``;
    None where ``fps`` is the source's own."""

    def selected_count(self, start: int, stride: int, max_frames: int | None) -> int:
        """How many frames the selection will yield at most (for progress bars)."""
        n = max(0, -(-(self.frame_count - start) // stride))
        return n if max_frames is None else min(n, max_frames)


def _read_png_rgb(data: bytes) -> np.ndarray | None:
    """8-bit PNGs through Pillow: OpenCV's libpng prints warnings (bad iCCP profiles, common in
    phone and web images) straight to stderr, which no log level silences."""
    import io

    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as im:
            if im.mode not in ("1", "L", "LA", "P", "PA", "RGB", "RGBA"):
                return None  # 16-bit and float PNGs: OpenCV scales them to 8 bits properly
            return np.asarray(im.convert("RGB"))
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError):
        return None


def _read_image_rgb(path: Path) -> np.ndarray | None:
    data = np.fromfile(str(path), dtype=np.uint8)
    if not data.size:
        return None
    if data[:8].tobytes() == b"\x89PNG\r\n\x1a\n":
        rgb = _read_png_rgb(data.tobytes())
        if rgb is not None:
            return rgb
    img = cv2.imdecode(data, cv2.IMREAD_COLOR)
    return None if img is None else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def undecodable_image(path: Path) -> str:
    """Why an image file could not be read as 8-bit RGB, for the message: a float or otherwise unusual
    sample format that OpenCV can open but not convert, a damaged (truncated) file, or no image at all."""
    data = np.fromfile(str(path), dtype=np.uint8)
    if not data.size:
        return f"image {path} is empty"
    raw = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if raw is not None and raw.dtype not in (np.uint8, np.uint16):
        return (f"image {path} holds {raw.dtype} samples; give 8- or 16-bit images (convert it, e.g. "
                "scaled to 0-255 as 8-bit PNG)")
    known = (b"\x89PNG", b"\xff\xd8\xff", b"II*\x00", b"MM\x00*", b"BM")
    if any(data[:len(m)].tobytes() == m for m in known):
        return f"image {path} is damaged (truncated or corrupt) and cannot be decoded"
    return f"image {path} cannot be decoded; is it an image file?"


def _looks_like_text(path: Path) -> bool:
    """True for a file whose first 4 KiB are UTF-8 text without NUL bytes. FFmpeg opens text files
    as 'tty' videos (ANSI art), so a calib or JSON file given as the input would otherwise "decode";
    every real container (mp4, avi, mkv, ts, webm) has NUL bytes or binary data in its first block."""
    with open(path, "rb") as f:
        head = f.read(4096)
    if b"\0" in head:
        return False
    try:
        head.decode("utf-8")
    except UnicodeDecodeError as e:
        # A multi-byte character cut at the 4 KiB boundary is still text.
        return e.start >= len(head) - 3
    return True


class FrameReader:
    """Opens and validates an input, then yields ``(index, time_s, rgb)`` lazily.

    Validation happens in the constructor (the path exists, is readable, decodes, is not empty), so a
    command can fail with a clear message before it writes anything.
    """

    def __init__(self, path: str | os.PathLike, start: int = 0, stride: int = 1, max_frames: int | None = None,
                 folder_fps: float = DEFAULT_FOLDER_FPS, fps: float | None = None):
        """``fps``: the frame rate to time the frames with, overriding the container's (for a clip whose
        metadata is wrong) or ``folder_fps``; None keeps the source's."""
        check_fps(fps)
        if start < 0:
            raise InputError(f"--start must be >= 0, got {start}")
        if stride < 1:
            raise InputError(f"--stride must be >= 1, got {stride}")
        if max_frames is not None and max_frames < 1:
            raise InputError(f"--max-frames must be >= 1, got {max_frames}")
        self.path = Path(path)
        self.start, self.stride, self.max_frames = start, stride, max_frames
        p = self.path
        if not p.exists():
            raise InputError(f"input {p} does not exist")
        if not os.access(p, os.R_OK):
            raise InputError(f"input {p} is not readable (check its permissions)")
        if p.is_dir():
            self._files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
            if not self._files:
                raise InputError(f"folder {p} holds no images ({', '.join(IMAGE_SUFFIXES)})")
            first = _read_image_rgb(self._files[0])
            if first is None:
                raise InputError(undecodable_image(self._files[0]))
            self.info = SourceInfo(str(p), "folder", folder_fps, first.shape[1], first.shape[0], len(self._files))
        elif p.suffix.lower() in IMAGE_SUFFIXES:
            first = _read_image_rgb(p)
            if first is None:
                raise InputError(undecodable_image(p))
            self._files = [p]
            self.info = SourceInfo(str(p), "image", folder_fps, first.shape[1], first.shape[0], 1)
        else:
            if p.stat().st_size == 0:
                raise InputError(f"video {p} is empty (0 bytes)")
            if _looks_like_text(p):
                raise InputError(f"{p} is a text file, not a video or image (a calib or intrinsics file "
                                 "goes to --intrinsics)")
            cap = cv2.VideoCapture(str(p))
            if not cap.isOpened():
                raise InputError(f"{p} is not a video OpenCV can open (mp4, avi, mkv) nor an image")
            ok, first = cap.read()
            count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            container_fps = float(cap.get(cv2.CAP_PROP_FPS))
            cap.release()
            if not ok or first is None:
                if count <= 0:
                    raise InputError(f"video {p} has no frames")
                raise InputError(f"video {p}: the first frame cannot be decoded")
            self._files = None
            container_fps = container_fps if np.isfinite(container_fps) and container_fps > 0 else 25.0
            self.info = SourceInfo(str(p), "video", container_fps, first.shape[1], first.shape[0], max(count, 1))
        if fps is not None and fps != self.info.fps:
            self.info = dataclasses.replace(self.info, fps=float(fps), source_fps=self.info.fps)
        if start >= self.info.frame_count:
            raise InputError(f"--start {start} is past the end of {p} ({self.info.frame_count} frames)")

    def __len__(self) -> int:
        return self.info.selected_count(self.start, self.stride, self.max_frames)

    def _selected(self, index: int) -> bool:
        return index >= self.start and (index - self.start) % self.stride == 0

    def __iter__(self) -> Iterator[tuple[int, float, np.ndarray]]:
        fps = self.info.fps
        kept = 0
        if self._files is not None:
            for index in range(self.start, len(self._files), self.stride):
                if self.max_frames is not None and kept >= self.max_frames:
                    return
                img = _read_image_rgb(self._files[index])
                if img is None:
                    log.warning("frame %d (%s) cannot be decoded; skipped", index, self._files[index].name)
                    continue
                kept += 1
                yield index, index / fps, img
            return
        cap = cv2.VideoCapture(str(self.path))
        try:
            index = 0
            while self.max_frames is None or kept < self.max_frames:
                if not self._selected(index):
                    # grab() demuxes without decoding to RGB: skipping frames stays cheap.
                    if not cap.grab():
                        break
                    index += 1
                    continue
                ok, bgr = cap.read()
                if not ok or bgr is None:
                    if index < self.info.frame_count - 1:
                        log.warning("frame %d of %s cannot be decoded; the stream ends here", index, self.path.name)
                    break
                kept += 1
                yield index, index / fps, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                index += 1
        finally:
            cap.release()


def resolve_intrinsics(width: int, height: int, intrinsics: str | os.PathLike | None = None,
                       fov_deg: float | None = None) -> tuple[CameraIntrinsics, bool]:
    """Intrinsics for images of (width, height): from a file, from ``fov_deg``, or assumed.

    Returns the intrinsics and whether they were assumed (the caller then says what it assumed).
    A file whose image size differs from the frames is rescaled when the aspect ratio agrees.
    """
    if intrinsics is not None and fov_deg is not None:
        raise InputError("give either --intrinsics or --fov, not both")
    if intrinsics is not None:
        return intrinsics_for_frames(load_intrinsics_file(intrinsics, image_size=(width, height)), width, height,
                                     f"intrinsics {intrinsics}"), False
    if fov_deg is not None:
        return intrinsics_from_fov(width, height, fov_deg), False
    return intrinsics_from_fov(width, height, DEFAULT_HFOV_DEG), True


def intrinsics_for_frames(cam: CameraIntrinsics, width: int, height: int, origin: str) -> CameraIntrinsics:
    """``cam`` for frames of (width, height): as it is where the sizes agree or the frames are the
    encoder's padding of an odd size, rescaled where the aspect ratio agrees; InputError naming
    ``origin`` otherwise."""
    if (cam.width, cam.height) == (width, height):
        return cam
    if _padded_by_encoder(cam, width, height):
        # H.264 (yuv420p) needs even sizes, so an encoder pads an odd image by one black row or
        # column at the bottom or right: the pixels keep their coordinates and K holds as it is.
        log.info("the input is %dx%d, %s are for %dx%d: taken as encoder padding at the bottom/right, "
                 "intrinsics used unchanged", width, height, origin, cam.width, cam.height)
        return replace(cam, width=width, height=height)
    if abs(cam.width / cam.height - width / height) > 0.01:
        raise InputError(f"{origin} are for {cam.width}x{cam.height} images but the input is {width}x{height}")
    from core.camera import scaled

    return scaled(cam, width, height)


def _padded_by_encoder(cam: CameraIntrinsics, width: int, height: int) -> bool:
    """Whether (width, height) is ``cam``'s odd size rounded up to even, as video encoders pad."""
    pad_w, pad_h = width - cam.width, height - cam.height
    return (pad_w, pad_h) != (0, 0) and pad_w in (0, 1) and pad_h in (0, 1) and \
        (pad_w == 0 or cam.width % 2 == 1) and (pad_h == 0 or cam.height % 2 == 1)


def iter_frames(reader: FrameReader, cam: CameraIntrinsics) -> Iterator[Frame]:
    """Frames with intrinsics attached, undistorted when ``cam`` has distortion.

    A frame whose size differs from ``cam`` is reported with its index and skipped.
    """
    undistort = Undistorter(cam) if cam.dist is not None else None
    out_cam = undistort.target if undistort else cam
    for index, t, rgb in reader:
        if rgb.shape[1] != cam.width or rgb.shape[0] != cam.height:
            log.warning("frame %d is %dx%d, not %dx%d like the others; skipped", index, rgb.shape[1],
                        rgb.shape[0], cam.width, cam.height)
            continue
        yield Frame(index=index, time_s=t, image=undistort(rgb) if undistort else rgb, camera=out_cam)


THUMBNAIL_SIZE = 8
"""Side of a frame's content fingerprint, pixels (:func:`frame_thumbnail`)."""
THUMBNAIL_TOLERANCE = 12.0
"""Mean absolute difference of two thumbnails (grey levels) below which they show the same frame: a
re-encoded or re-decoded copy differs by a few levels, another clip of the same size by tens."""


def frame_thumbnail(rgb: np.ndarray) -> list[float]:
    """The frame as THUMBNAIL_SIZE x THUMBNAIL_SIZE mean grey levels (0-255, row-major): a fingerprint
    of its content that survives re-encoding."""
    grey = cv2.cvtColor(np.ascontiguousarray(rgb, np.uint8), cv2.COLOR_RGB2GRAY)
    small = cv2.resize(grey, (THUMBNAIL_SIZE, THUMBNAIL_SIZE), interpolation=cv2.INTER_AREA)
    return [round(float(v), 1) for v in small.reshape(-1)]


def _frame_at(path: str | os.PathLike, index: int) -> np.ndarray | None:
    try:
        return next(iter(FrameReader(path, index, 1, 1)))[2]
    except (InputError, StopIteration):
        return None


def source_signature(path: str | os.PathLike, first_index: int) -> dict:
    """What tells a capture's source video from another: the container's frame count and the thumbnail
    of the first captured frame (``first_index``); the capture file keeps it as ``source_check``."""
    info = FrameReader(path, 0, 1, 1).info
    rgb = _frame_at(path, first_index)
    return {"frame_count": int(info.frame_count), "frame": int(first_index),
            "thumbnail": None if rgb is None else frame_thumbnail(rgb)}


def check_source(path: str | os.PathLike, last_index: int, signature: dict | None, what: str) -> None:
    """InputError unless ``path`` can be the source of a capture that used frames up to ``last_index``
    and recorded ``signature`` (:func:`source_signature`; None: frame count only)."""
    info = FrameReader(path, 0, 1, 1).info
    if info.frame_count <= last_index:
        raise InputError(f"{path} has {info.frame_count} frames but {what} uses frames up to {last_index}: "
                         "not its source video; pass the video it was captured from")
    if not signature:
        return
    if signature.get("frame_count") and int(signature["frame_count"]) != info.frame_count:
        raise InputError(f"{path} has {info.frame_count} frames, the video {what} was made from had "
                         f"{signature['frame_count']}: not its source video; pass the video it was captured from")
    thumb = signature.get("thumbnail")
    rgb = _frame_at(path, int(signature.get("frame", 0)))
    if thumb and rgb is not None:
        diff = float(np.mean(np.abs(np.asarray(frame_thumbnail(rgb)) - np.asarray(thumb, np.float64))))
        if diff > THUMBNAIL_TOLERANCE:
            raise InputError(f"{path}: frame {signature.get('frame', 0)} does not show what {what} was made "
                             f"from (mean difference {diff:.0f} grey levels): not its source video; pass the "
                             "video it was captured from")

