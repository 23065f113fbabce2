"""--preview: the source frame beside the scene rendered from the captured camera, as H.264."""

from __future__ import annotations

import subprocess

import imageio_ffmpeg
import numpy as np
import pytest

from core.errors import InputError
from core.types import Frame
from scenes.preview import preview_frame, render_frame, track_colour, write_preview


def _frames(scene, value=40):
    img = np.full((scene.camera.height, scene.camera.width, 3), value, np.uint8)
    return [Frame(index=int(f), time_s=f / scene.fps, image=img, camera=scene.camera) for f in scene.frame_indices]


def test_render_covers_each_vehicle_where_it_projects(moving_scene):
    cam = moving_scene.camera
    i = 10
    img, mask, posed = render_frame(moving_scene, i, cam)
    assert len(posed) == 3 and mask.any()
    for t, T in posed:
        # the projected box centre of each vehicle is covered by the rendered mask
        c = T[:3, :3] @ np.asarray(t.mesh.vertices, np.float64).mean(0) + T[:3, 3]
        u, v = cam.fx * c[0] / c[2] + cam.cx, cam.fy * c[1] / c[2] + cam.cy
        assert mask[round(v), round(u)], t.track_id
    # the untextured van is drawn in its track colour (shaded by part), the others from their atlas
    van = next(k for k, (t, _) in enumerate(posed) if t.texture is None)
    hue = np.asarray(track_colour(posed[van][0].track_id), float)
    t, T = posed[van]
    c = T[:3, :3] @ np.asarray(t.mesh.vertices, np.float64).mean(0) + T[:3, 3]
    px = img[round(cam.fy * c[1] / c[2] + cam.cy), round(cam.fx * c[0] / c[2] + cam.cx)].astype(float)
    ratio = px / np.maximum(hue, 1)
    assert np.ptp(ratio[hue > 30]) < 0.05  # a scaled copy of the track colour


def test_preview_frame_is_source_beside_scene(moving_scene):
    frames = _frames(moving_scene)
    out = preview_frame(moving_scene, 10, frames[10].image, moving_scene.camera)
    H, W = moving_scene.camera.height, moving_scene.camera.width
    assert out.shape == (H, 2 * W, 3)
    left, right = out[:, :W], out[:, W:]
    _, mask, _ = render_frame(moving_scene, 10, moving_scene.camera)
    # blended over the vehicles, the video frame unchanged far from them (below the title)
    assert np.abs(left[mask].astype(int) - 40).mean() > 10
    far = ~mask
    far[:40] = False
    far[np.nonzero(mask)[0].min() - 30:np.nonzero(mask)[0].max() + 30] = False
    assert np.all(left[far] == 40)
    assert not np.array_equal(right, left)


def test_preview_video_is_h264_one_frame_per_source_frame(tmp_path, moving_scene):
    out = write_preview(tmp_path / "p.mp4", moving_scene, _frames(moving_scene))
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    n = sum(1 for _ in reader)
    assert n == len(moving_scene.frame_indices)
    assert meta["size"] == (2 * moving_scene.camera.width, moving_scene.camera.height)
    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(out)], check=False,
                           capture_output=True, text=True)
    assert "h264" in probe.stderr and "yuv420p" in probe.stderr
    with pytest.raises(InputError, match="exists"):
        write_preview(out, moving_scene, _frames(moving_scene))
    with pytest.raises(InputError, match=".mp4"):
        write_preview(tmp_path / "p.avi", moving_scene, _frames(moving_scene))


def test_scene_preview_command_from_a_capture_file(tmp_path, moving_scene):
    import os
    import sys
    from pathlib import Path

    import cv2

    from scenes.capture_file import write_capture_file

    write_capture_file(tmp_path / "s.permo.json", moving_scene, tmp_path / "s_assets", write_assets=True)
    cam = moving_scene.camera
    vw = cv2.VideoWriter(str(tmp_path / "v.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), moving_scene.fps, cam.size)
    for _ in range(int(moving_scene.frame_indices[-1]) + 1):
        vw.write(np.full((cam.height, cam.width, 3), 50, np.uint8))
    vw.release()
    permo = str(Path(sys.executable).parent / "permo")
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    r = subprocess.run([permo, "scene", "preview", "s.permo.json", "--video", "v.mp4", "--out", "p.mp4"], check=False,
                       cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    frames = imageio_ffmpeg.read_frames(str(tmp_path / "p.mp4"))
    next(frames)
    assert sum(1 for _ in frames) == len(moving_scene.frame_indices)
    small = cv2.VideoWriter(str(tmp_path / "w.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (64, 48))
    small.write(np.zeros((48, 64, 3), np.uint8))
    small.release()
    r = subprocess.run([permo, "scene", "preview", "s.permo.json", "--video", "w.mp4", "--out", "q.mp4"], check=False,
                       cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 2 and "not its source video" in r.stderr and not (tmp_path / "q.mp4").exists()


def test_preview_refuses_a_shorter_or_another_clip_of_the_same_size(tmp_path, moving_scene):
    """The capture file keeps the source's frame count and its first frame's thumbnail: a shorter clip of
    the same size, or another clip of the same length, is refused; the source itself is accepted."""
    import cv2

    from core.frames import check_source, source_signature

    cam, n = moving_scene.camera, int(moving_scene.frame_indices[-1]) + 1
    rng = np.random.default_rng(0)

    def clip(name, frames, seed_image):
        vw = cv2.VideoWriter(str(tmp_path / name), cv2.VideoWriter_fourcc(*"mp4v"), moving_scene.fps, cam.size)
        for _ in range(frames):
            vw.write(seed_image)
        vw.release()
        return tmp_path / name

    scene_img = cv2.resize(rng.integers(0, 255, (6, 8, 3), dtype=np.uint8), cam.size, interpolation=cv2.INTER_NEAREST)
    source = clip("source.mp4", n, scene_img)
    signature = source_signature(source, 0)
    assert signature["frame_count"] == n and len(signature["thumbnail"]) == 64
    check_source(source, n - 1, signature, "the capture")
    with pytest.raises(InputError, match=f"has {n - 5} frames but the capture uses frames up to {n - 1}"):
        check_source(clip("short.mp4", n - 5, scene_img), n - 1, signature, "the capture")
    with pytest.raises(InputError, match="does not show what the capture was made from"):
        check_source(clip("other.mp4", n, 255 - scene_img), n - 1, signature, "the capture")
