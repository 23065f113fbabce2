"""Every frame and every visible vehicle counts: calibration frames and truncated vehicles are in the
scene, and one capture writes several outputs, its capture file and a preview (synthetic clip, gt boxes)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.cli_probe import BIN

CALIBRATION_FRAMES = 4


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip

    out = tmp_path_factory.mktemp("clip")
    # seed 4: a car cut by the left border 6-7 m away in frames 0-1, one cut by the right border at 23 m
    make_clip(out, VideoConfig(camera_rig("kitti"), seed=4, frames=8, fps=10.0, ego_motion=False), workers=1)
    return out


@pytest.fixture(scope="module")
def captured(clip):
    from core.frames import FrameReader, resolve_intrinsics
    from perceive.config import CameraConfig, PerceiveConfig
    from perceive.detect import GtBoxes
    from scenes.capture import CaptureConfig, capture

    reader = FrameReader(clip / "video.mp4", 0, 1, None)
    cam, _ = resolve_intrinsics(reader.info.width, reader.info.height, clip / "tracking" / "calib" / "0000.txt", None)
    cfg = CaptureConfig(perceive=PerceiveConfig(detect=GtBoxes(), texture=False),
                        camera=CameraConfig(height_m=None, pitch_rad=None), camera_motion="static",
                        calibration_frames=CALIBRATION_FRAMES)
    return capture(reader, cam, cfg, labels=str(clip / "label_2")), cam


def labels(clip: Path, frame: int) -> list[tuple[float, np.ndarray, float]]:
    """(truncation, box, depth m) of every label of a frame."""
    rows = [line.split() for line in (clip / "label_2" / f"{frame:06d}.txt").read_text().splitlines() if line]
    return [(float(r[1]), np.array(r[4:8], float), float(r[13])) for r in rows]


def scene_boxes(scene, i, cam) -> tuple[np.ndarray, list[bool]]:
    from scenes.preview import posed_vehicles
    from scenes.quality import projected_box

    boxes, observed = [], []
    for t, T in posed_vehicles(scene, i):
        b = projected_box(t.mesh, T, cam)
        if b is not None:
            boxes.append(b)
            observed.append(bool(t.observed[np.searchsorted(t.frame_indices, scene.frame_indices[i])]))
    return np.asarray(boxes).reshape(-1, 4), observed


@pytest.mark.slow
def test_calibration_frames_are_in_the_scene(captured, clip):
    res, cam = captured
    assert res.camera_ground["height_source"] == "estimated"
    # At least the configured frames; more where the estimate's spread is not yet confident.
    assert CALIBRATION_FRAMES <= res.camera_ground["estimate"]["frames"] <= 8
    scene = res.scene
    assert list(scene.frame_indices) == list(range(8))
    for i in range(CALIBRATION_FRAMES):
        _, observed = scene_boxes(scene, i, cam)
        n_labels = sum(tr < 0.9 for tr, _, _ in labels(clip, i))
        # measured 7/7, 7/7, 8/8, 6/8: the calibration frames' vehicles are fitted and tracked
        assert sum(observed) >= 0.7 * n_labels, (i, sum(observed), n_labels)


@pytest.mark.slow
def test_truncated_vehicle_at_the_border_is_kept(captured, clip):
    from core.geometry import box_iou

    res, cam = captured
    cases = 0
    for i, f in enumerate(res.scene.frame_indices):
        boxes, _ = scene_boxes(res.scene, i, cam)
        for trunc, box, depth in labels(clip, int(f)):
            at_border = box[0] <= 1.0 or box[2] >= cam.width - 2.0
            if trunc >= 0.1 and at_border and depth < 10.0:
                cases += 1
                best = float(box_iou(box[None], boxes).max()) if len(boxes) else 0.0
                assert best >= 0.5, (int(f), trunc, depth, best)  # measured 0.84 and 0.88
    assert cases >= 2, "the clip no longer has a close vehicle cut by the image border"
    assert res.quality["coverage"] is not None and res.quality["frames_with_vehicle_covered"] == 1.0


@pytest.mark.slow
def test_one_capture_several_outputs_capture_file_and_preview(clip, tmp_path):
    import imageio_ffmpeg

    from assets_out.gltf_builder import read_accessor, read_glb
    from scenes.capture_file import read_capture_file, read_scene_file
    from scenes.validate import validate_file

    outs = ["s.usda", "s.glb", "s.xosc", "t.txt"]
    cmd = [str(BIN / "permo-capture"), str(clip / "video.mp4"), "--intrinsics", str(clip / "tracking" / "calib" / "0000.txt"),
           "--detector", "gt", "--labels", str(clip / "label_2"), "--no-texture", "--camera-motion", "static",
           "--camera-height", "1.65", "--camera-pitch", "0", "--max-frames", "5", "--preview", "p.mp4",
           "--report", "r.json", "-q"]
    for o in outs:
        cmd += ["--out", o]
    r = subprocess.run(cmd, check=False, cwd=tmp_path, capture_output=True, text=True, timeout=900,
                       env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert r.returncode == 0, r.stderr
    for o in [*outs, "s.xodr"]:  # .xosc and .xodr: the ASAM Quality Checkers, no error
        assert validate_file(tmp_path / o) == [], o
    assert (tmp_path / "s_assets").is_dir() and not (tmp_path / "t_assets").exists()
    capture = read_capture_file(tmp_path / "s.permo.json")
    usd = read_scene_file(tmp_path / "s.usda")
    assert [t.track_id for t in capture.tracks] == [t.track_id for t in usd.tracks] and capture.tracks
    for a, b in zip(capture.tracks, usd.tracks):
        np.testing.assert_allclose(a.translations, b.translations, atol=1e-9)
    # the glb written by the capture and the one converted from its capture file agree
    r = subprocess.run([str(BIN / "permo"), "scene", "convert", "s.permo.json", "--out", "c.glb"], check=False,
                       cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    docs = {}
    for name in ("s.glb", "c.glb"):
        doc, binary = read_glb((tmp_path / name).read_bytes())
        assert [n["name"] for n in doc["nodes"] if n["name"].startswith("track_")] == \
            [f"track_{t.track_id}" for t in capture.tracks]
        anim = doc["animations"][0]
        docs[name] = [read_accessor(doc, binary, anim["samplers"][c["sampler"]]["output"]) for c in anim["channels"]]
    for a, b in zip(docs["s.glb"], docs["c.glb"], strict=True):
        np.testing.assert_allclose(a, b, atol=1e-6)  # the same float32 poses (mesh UVs differ by 1 ulp)
    rep = json.loads((tmp_path / "r.json").read_text())
    assert {"coverage", "mean_track_length", "tracks_per_frame", "frames_with_vehicle_covered",
            "reprojection_iou"} <= set(rep["quality"])
    frames = imageio_ffmpeg.read_frames(str(tmp_path / "p.mp4"))
    meta = next(frames)
    assert sum(1 for _ in frames) == 5 and meta["codec"] == "h264"


@pytest.mark.slow
def test_fps_changes_the_times_written(clip, tmp_path):
    """The clip is 10 frames/s; captured with --fps 5 every time written is frame index / 5."""
    out = tmp_path / "scene.usda"
    cmd = [str(BIN / "permo-capture"), str(clip / "video.mp4"), "--intrinsics", str(clip / "tracking" / "calib" / "0000.txt"),
           "--detector", "gt", "--labels", str(clip / "label_2"), "--camera-motion", "static", "--no-texture",
           "--fps", "5", "--out", str(out), "--report", str(tmp_path / "r.json"), "-q"]
    r = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=900,
                       env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "scene.permo.json").read_text())
    assert doc["fps"] == 5.0 and doc["tracks"]
    for t in doc["tracks"]:
        np.testing.assert_allclose(t["times_s"], np.asarray(t["frames"]) / 5.0)
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["fps"] == 5.0 and report["quality"]["plausibility"]["fps"] == 5.0
