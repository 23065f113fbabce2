"""``permo eval lanes`` on a tiny synthetic clip: the width against the clip's road, the picture, and
bad input refused with one line before any work."""

from __future__ import annotations

import subprocess

import pytest

from tests.cli_probe import BIN


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip

    out = tmp_path_factory.mktemp("clip")
    # 8 frames at 5 fps: the traffic moves on enough for the lines beyond it to be seen in some frames.
    make_clip(out, VideoConfig(camera_rig("kitti"), seed=4, frames=8, fps=5.0, ego_motion=False), workers=1)
    return out


def test_the_clip_lane_width_is_measured_and_drawn(clip, tmp_path):
    import cv2

    from benchmarks.lanes.eval_lanes import EvalLanesJob, format_report, run

    rep = run(EvalLanesJob(clip=(str(clip),), picture=str(tmp_path / "bev.png")))
    r = rep["clips"][0]
    assert r["found"] and abs(r["width_error_m"]) < 0.15 and rep["found"] == 1
    assert (r["lanes_left"], r["lanes_right"]) == (r["true_lanes_left"], r["true_lanes_right"])
    pic = cv2.imread(str(tmp_path / "bev.png"))
    assert pic is not None and (pic[..., 1] > 200).sum() > 100  # the lines found, drawn green
    assert "mean |width error|" in format_report(rep)


@pytest.mark.parametrize("args, match", [(["--clip", "{tmp}"], "not a synthetic clip"),
                                         (["--clip", "{clip}", "--picture", "{tmp}/p.jpg"], "give a .png")])
def test_bad_input_is_one_line_and_status_2(clip, tmp_path, args, match):
    argv = [a.format(tmp=tmp_path, clip=clip) for a in args]
    r = subprocess.run([str(BIN / "permo"), "eval", "lanes", *argv], check=False, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and match in r.stderr and len(r.stderr.strip().splitlines()) == 1
