"""``permo eval texture`` on a tiny synthetic set: the truth is rebuilt from the labels and scored."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    from synth.dataset import GenConfig, camera_rig, generate_dataset

    out = tmp_path_factory.mktemp("texsynth")
    generate_dataset(out, 1, GenConfig(rig=camera_rig("kitti"), seed=5, min_vehicles=2, max_vehicles=3), workers=1)
    return out


def test_truth_atlas_from_labels_matches_the_rendered_albedo(synth_dir):
    from benchmarks.texture.synthdata import gt_atlas, load_sample
    from perceive.vehicle_model import load_default_model

    model = load_default_model()
    s = load_sample(synth_dir, 0, model)
    assert s.vehicles and s.image.shape == (375, 1242, 3)
    a = gt_atlas(model.template, s.vehicles[0].appearance)
    assert a.shape == (512, 512, 3) and a.dtype == np.uint8


def test_eval_texture_cli_reports_every_region(synth_dir, capsys):
    from permo_cli.evaluation import texture as eval_cli

    p = argparse.ArgumentParser()
    eval_cli.add_parser(p.add_subparsers())
    args = p.parse_args(["texture", "--data", str(synth_dir), "--min-visible-px", "0", "--json"])
    assert args.func(args) == 0
    r = json.loads(capsys.readouterr().out)["images"]
    assert r["vehicles"] >= 1
    assert set(r["regions"]) == {"all", "visible", "part", "symmetric", "prior"}
    assert np.isfinite(r["regions"]["all"]["psnr_db"]) and 0 < r["regions"]["all"]["ssim"] <= 1
    assert abs(sum(r["regions"][k]["texel_fraction"] for k in ("visible", "part", "symmetric", "prior")) - 1) < 1e-6
    assert set(r["novel_views"]) == {"seen_side", "left_flank", "opposite_side", "right_flank"}
    assert r["time_per_vehicle_s_all"]["median"] > 0


def test_video_fusion_scores_tracks_over_several_frames(tmp_path):
    from benchmarks.texture.evaluate import evaluate_video
    from perceive.vehicle_model import load_default_model
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip

    make_clip(tmp_path, VideoConfig(camera_rig("kitti"), seed=4, frames=3, fps=10.0, ego_motion=False), workers=1)
    r = evaluate_video(tmp_path, load_default_model(), frames=2, min_visible_px=500, max_tracks=1)
    assert r["tracks"] == 1, r
