"""permo batch's typed jobs: each video's CaptureJob is the one permo-capture makes from its own command
line for that video (configuration, presets, outputs and the report's record of the arguments)."""

from __future__ import annotations

from pathlib import Path

from permo_cli.batch import batch_capture_job
from permo_cli.capture import build_parser, capture_job_from_args
from permo_cli.main import build_permo_parser
from scenes.batch import CAPTURE_REPORT, BatchJob, BatchVideo, video_job

OPTIONS = ["--no-texture", "--camera-height", "1.65", "--camera-pitch", "2", "--fit", "fast", "--stride", "2"]


def test_a_batch_video_is_captured_with_permo_captures_own_job(tmp_path):
    calib = tmp_path / "calib.txt"
    calib.write_text("P2: 700 0 320 0 0 700 240 0 0 0 1 0\n")
    args = build_permo_parser("batch").parse_args(["batch", str(tmp_path / "a.mp4"), "--out-dir", str(tmp_path / "out"),
                                                   "--intrinsics", str(calib), *OPTIONS])
    job = BatchJob(out_dir=tmp_path / "out", scenes=("scene.usd", "scene.glb"), capture=batch_capture_job(args))
    folder = tmp_path / "out" / "a"
    got = video_job(job, BatchVideo(path=tmp_path / "a.mp4", name="a"), folder)
    want = capture_job_from_args(build_parser().parse_args(
        [str(tmp_path / "a.mp4"), "--out", str(folder / "scene.usd"), "--out", str(folder / "scene.glb"),
         "--report", str(folder / CAPTURE_REPORT), "--intrinsics", str(calib), "-q", *OPTIONS]))
    assert got == want
    assert got.config.camera.height_m == 1.65 and got.stride == 2 and got.presets["fit"] == "fast"


def test_a_list_files_intrinsics_replace_the_batchs_field_of_view(tmp_path):
    args = build_permo_parser("batch").parse_args(["batch", str(tmp_path / "a.mp4"), "--out-dir", str(tmp_path),
                                                   "--fov", "70", *OPTIONS])
    job = BatchJob(out_dir=tmp_path, scenes=("scene.usd",), capture=batch_capture_job(args))
    own = video_job(job, BatchVideo(path=tmp_path / "a.mp4", name="a", intrinsics="/calib/a.txt"), tmp_path / "a")
    shared = video_job(job, BatchVideo(path=tmp_path / "b.mp4", name="b"), tmp_path / "b")
    assert (own.intrinsics, own.fov) == ("/calib/a.txt", None)
    assert (own.arguments["intrinsics"], own.arguments["fov"]) == ("/calib/a.txt", None)
    assert (shared.intrinsics, shared.fov) == (None, 70.0)
    assert shared.outs == (str(Path(tmp_path / "b" / "scene.usd")),) and shared.arguments["video"] == str(tmp_path / "b.mp4")
