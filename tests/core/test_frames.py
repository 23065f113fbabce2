"""Streaming frame input: videos, folders, single images, selection and bad frames."""

from __future__ import annotations

import resource

import cv2
import numpy as np
import pytest

from core.errors import InputError
from core.frames import FrameReader, iter_frames, resolve_intrinsics
from core.types import CameraIntrinsics


def write_video(path, n, size=(64, 48), fps=10.0):
    """A tiny mp4 whose frame i has a bright bar at column 2*i (so frames can be identified)."""
    w, h = size
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    assert vw.isOpened()
    for i in range(n):
        img = np.zeros((h, w, 3), np.uint8)
        img[16:, (2 * i) % w] = 255
        img[:16, :16] = (0, 0, 255)  # red in BGR: checks the RGB conversion
        vw.write(img)
    vw.release()
    return path


def bar_column(rgb):
    return int(np.argmax(rgb[h_mid(rgb), :, 1]))


def h_mid(rgb):
    return rgb.shape[0] // 2


def test_video_selection(tmp_path):
    path = write_video(tmp_path / "clip.mp4", 20)
    reader = FrameReader(path, start=3, stride=4, max_frames=3)
    assert reader.info.kind == "video" and reader.info.frame_count == 20 and reader.info.fps == 10
    assert len(reader) == 3
    frames = list(reader)
    assert [f[0] for f in frames] == [3, 7, 11]
    assert [f[1] for f in frames] == pytest.approx([0.3, 0.7, 1.1])
    assert [bar_column(f[2]) for f in frames] == [6, 14, 22]
    # RGB inside the code: the corner pixel written as BGR red reads back red.
    assert frames[0][2][4, 4, 0] > 200 and frames[0][2][4, 4, 2] < 60
    assert len(list(FrameReader(path))) == 20


def test_fps_overrides_the_container_rate(tmp_path):
    path = write_video(tmp_path / "clip.mp4", 6, fps=20.0)
    reader = FrameReader(path, stride=2, fps=2.0)
    assert reader.info.fps == 2.0 and reader.info.source_fps == 20.0
    assert [f[1] for f in reader] == pytest.approx([0.0, 1.0, 2.0])
    assert FrameReader(path).info.source_fps is None
    assert [f[1] for f in FrameReader(tmp_path / "clip.mp4", max_frames=2)] == pytest.approx([0.0, 0.05])
    for bad in (0.0, -5.0, float("nan"), float("inf"), 5000.0):
        with pytest.raises(InputError, match="--fps"):
            FrameReader(path, fps=bad)


def test_folder_and_image(tmp_path):
    for i in range(5):
        img = np.full((30, 40, 3), i * 40, np.uint8)
        cv2.imwrite(str(tmp_path / f"{i:06d}.png"), img)
    (tmp_path / "notes.txt").write_text("ignored")
    frames = list(FrameReader(tmp_path, stride=2))
    assert [f[0] for f in frames] == [0, 2, 4] and frames[2][2][0, 0, 0] == 160
    single = list(FrameReader(tmp_path / "000003.png"))
    assert len(single) == 1 and single[0][2].shape == (30, 40, 3)


def test_bad_frames_in_folder_are_skipped(tmp_path, caplog):
    for i in range(4):
        cv2.imwrite(str(tmp_path / f"{i:06d}.png"), np.zeros((30, 40, 3), np.uint8))
    (tmp_path / "000001.png").write_bytes(b"not a png")
    cv2.imwrite(str(tmp_path / "000002.png"), np.zeros((60, 40, 3), np.uint8))
    reader = FrameReader(tmp_path)
    cam = CameraIntrinsics(fx=40, fy=40, cx=19.5, cy=14.5, width=40, height=30)
    import logging

    logging.getLogger("permo").propagate = True
    with caplog.at_level("WARNING", logger="permo"):
        frames = list(iter_frames(reader, cam))
    assert [f.index for f in frames] == [0, 3]
    text = caplog.text
    assert "frame 1" in text and "cannot be decoded" in text
    assert "frame 2 is 40x60" in text


def test_frames_carry_camera_and_are_read_only(tmp_path):
    path = write_video(tmp_path / "clip.mp4", 3)
    reader = FrameReader(path)
    cam, assumed = resolve_intrinsics(reader.info.width, reader.info.height)
    assert assumed and cam.hfov_deg == pytest.approx(60.0)
    frame = next(iter_frames(reader, cam))
    assert frame.camera == cam
    with pytest.raises(ValueError):
        frame.image[0, 0, 0] = 1


def test_undistorted_frames_have_no_distortion(tmp_path):
    path = write_video(tmp_path / "clip.mp4", 2)
    cam = CameraIntrinsics(fx=50, fy=50, cx=31.5, cy=23.5, width=64, height=48, dist=(-0.2, 0, 0, 0, 0))
    frames = list(iter_frames(FrameReader(path), cam))
    assert len(frames) == 2 and frames[0].camera.dist is None


@pytest.mark.parametrize("kind", ["missing", "text", "empty", "empty_folder", "bad_image", "bad_args"])
def test_bad_inputs(tmp_path, kind):
    if kind == "missing":
        path, msg = tmp_path / "missing.mp4", "does not exist"
    elif kind == "text":
        path, msg = tmp_path / "fake.mp4", "not a video"
        path.write_text("hello, I am not a video\n" * 100)
    elif kind == "empty":
        path, msg = tmp_path / "empty.mp4", "empty"
        path.write_bytes(b"")
    elif kind == "empty_folder":
        path, msg = tmp_path, "no images"
    elif kind == "bad_image":
        path, msg = tmp_path / "x.jpg", "cannot be decoded"
        path.write_bytes(b"\xff\xd8 garbage")
    else:
        path = write_video(tmp_path / "ok.mp4", 2)
        with pytest.raises(InputError, match="--stride"):
            FrameReader(path, stride=0)
        with pytest.raises(InputError, match="past the end"):
            FrameReader(path, start=5)
        return
    with pytest.raises(InputError, match=msg):
        FrameReader(path)


def test_intrinsics_size_mismatch(tmp_path):
    p = tmp_path / "cam.json"
    p.write_text('{"fx": 100, "fy": 100, "cx": 50, "cy": 50, "width": 100, "height": 100}')
    with pytest.raises(InputError, match="are for 100x100"):
        resolve_intrinsics(200, 100, p)
    cam, _ = resolve_intrinsics(200, 200, p)  # same aspect: rescaled
    assert cam.fx == pytest.approx(200)
    with pytest.raises(InputError, match="not both"):
        resolve_intrinsics(100, 100, p, 60.0)


def test_encoder_padding_keeps_the_intrinsics(tmp_path):
    """A 1242x375 calibration on the 1242x376 frames an H.264 encoder makes of it: same K, no fy rescale."""
    p = tmp_path / "cam.json"
    p.write_text('{"fx": 721.5, "fy": 721.5, "cx": 609.6, "cy": 172.9, "width": 1242, "height": 375}')
    cam, assumed = resolve_intrinsics(1242, 376, p)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (721.5, 721.5, 609.6, 172.9) and not assumed
    assert (cam.width, cam.height) == (1242, 376)
    # An even calibration one row short is not encoder padding: it is rescaled like any same-aspect size.
    p.write_text('{"fx": 100, "fy": 100, "cx": 50, "cy": 50, "width": 100, "height": 100}')
    assert resolve_intrinsics(100, 101, p)[0].fy == pytest.approx(101)


@pytest.mark.slow
def test_memory_stays_flat_over_a_long_video(tmp_path):
    # 600 frames of 640x480 would hold about 550 MB if frames were kept; streaming keeps a few.
    path = write_video(tmp_path / "long.mp4", 600, size=(640, 480), fps=30)
    reader = FrameReader(path)
    it = iter(reader)
    for _ in range(50):
        next(it)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    n = 50 + sum(1 for _ in it)
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert n == 600
    assert grown_mb < 60, f"peak memory grew by {grown_mb:.0f} MB while streaming"


@pytest.mark.external
def test_real_dashcam_clip(testdata):
    reader = FrameReader(testdata / "dashcam_udacity" / "test_video.mp4", stride=10)
    assert (reader.info.width, reader.info.height) == (1280, 720)
    assert [f[0] for f in reader] == [0, 10, 20, 30]
