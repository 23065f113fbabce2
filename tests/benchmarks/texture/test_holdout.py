"""Held-out-view texture metric: high for the texture the frames show, lower for a wrong one, and
in step with the albedo PSNR where the truth is known (a tiny synthetic clip)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from core.errors import InputError


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    from synth.dataset import camera_rig
    from synth.video import VideoConfig, make_clip

    out = tmp_path_factory.mktemp("holdout_clip")
    make_clip(out, VideoConfig(camera_rig("kitti"), seed=4, frames=3, fps=10.0, ego_motion=False), workers=1)
    return out


@pytest.fixture(scope="module")
def model():
    from perceive.vehicle_model import load_default_model

    return load_default_model()


def test_split_alternates_and_needs_two_views():
    from benchmarks.texture.holdout import split_views

    assert split_views(5) == ([0, 2, 4], [1, 3])
    assert split_views(2) == ([0], [1])
    with pytest.raises(ValueError):
        split_views(1)


def test_scored_mask_keeps_only_this_vehicle_inside_its_rim():
    from benchmarks.texture.holdout import BORDER_PX, scored_mask

    render = np.zeros((20, 20), bool)
    render[2:18, 2:18] = True
    inst = np.zeros((20, 20), np.int32)
    inst[2:18, 2:18] = 1
    inst[2:18, 10:18] = 2  # another vehicle in front of the right half
    m = scored_mask(render, inst, 0)
    assert m.sum() == (16 - 2 * BORDER_PX) * (8 - 2 * BORDER_PX)
    assert not m[:, 10:].any()


def test_holdout_psnr_is_high_for_the_true_texture_and_drops_for_a_wrong_one(clip, model):
    from benchmarks.texture.evaluate import evaluate_video_holdout
    from benchmarks.texture.holdout import default_texture_fn
    from perceive.texture.fuse import FusionConfig

    # Scored unlit, the metric is compared with frames that show their shading: the atlas keeps it here.
    right = default_texture_fn(model.template, fusion=FusionConfig(deshade=False))
    good = evaluate_video_holdout(clip, model, frames=3, min_visible_px=500, max_tracks=2, texture_fn=right)
    bad = evaluate_video_holdout(clip, model, frames=3, min_visible_px=500, max_tracks=2,
                                 texture_fn=lambda s, w: right(s, w)[..., ::-1].copy())  # red and blue swapped
    assert good["tracks"] >= 1 and good["held_views"] >= 1, good
    assert good["psnr_db"] > 20 and good["ssim"] > 0.5, good
    assert bad["psnr_db"] < good["psnr_db"] - 3, (good, bad)
    # Agreement with the truth: the albedo PSNR falls with it.
    assert bad["albedo_psnr_db"] < good["albedo_psnr_db"], (good, bad)


def test_cli_holdout_views_json_and_bad_input(clip, capsys):
    from permo_cli.evaluation import texture as eval_cli

    p = argparse.ArgumentParser()
    eval_cli.add_parser(p.add_subparsers())
    args = p.parse_args(["texture", "--video", str(clip), "--holdout-views", "--frames", "2", "--json"])
    assert args.func(args) == 0
    r = json.loads(capsys.readouterr().out)["holdout_views"]
    assert r["tracks"] >= 1 and np.isfinite(r["psnr_db"]) and 0 < r["ssim"] <= 1
    assert all({"psnr_db", "ssim", "pixels", "albedo_psnr_db"} <= set(t) for t in r["per_track"])
    for bad in (["texture", "--holdout-views"], ["texture", "--video", str(clip), "--holdout-views", "--frames", "1"],
                ["texture", "--video", "scene.permo.json"]):
        a = p.parse_args(bad)
        with pytest.raises(InputError):
            a.func(a)


def _capture_of_clip(clip, model, tmp_path):
    """A capture file of the synthetic clip with its true poses and shapes (static camera at the world
    origin), its source the clip's frame folder."""
    from benchmarks.texture.synthdata import load_sample, sample_indices
    from core.geometry import quat_from_matrix
    from core.types import Track, TrafficScene
    from scenes.capture_file import write_capture_file

    idx = sample_indices(clip)
    per: dict[int, list] = {}
    first = None
    for i in idx:
        s = load_sample(clip, i, model)
        first = first or s
        for v in s.vehicles:
            per.setdefault(v.track_id, []).append((i, v.fit))
    tracks = []
    for tid, obs in per.items():
        f = np.array([i for i, _ in obs])
        T = [np.asarray(fit.T_cam_from_vehicle) for _, fit in obs]
        fit0 = obs[0][1]
        tracks.append(Track(track_id=int(tid) + 1, frame_indices=f, times_s=f / 10.0,
                            translations=np.array([t[:3, 3] for t in T]),
                            quaternions_xyzw=np.array([quat_from_matrix(t[:3, :3]) for t in T]),
                            observed=np.ones(len(f), bool), vehicle_type=fit0.vehicle_type,
                            shape_coeffs=fit0.shape_coeffs, dimensions_lwh=fit0.dimensions_lwh, mesh=fit0.mesh,
                            texture=None, confidence=1.0))
    scene = TrafficScene(fps=10.0, frame_indices=np.array(idx), camera=first.camera,
                         T_world_from_cam=np.repeat(np.eye(4)[None], len(idx), 0), tracks=tracks,
                         source=str(clip / "image_2"))
    path = tmp_path / "scene.permo.json"
    write_capture_file(path, scene)
    return path


def test_holdout_on_a_capture_file_reads_its_video_and_poses(clip, model, tmp_path):
    from benchmarks.texture.holdout_capture import evaluate_capture_holdout

    path = _capture_of_clip(clip, model, tmp_path)
    from benchmarks.texture.holdout import default_texture_fn
    from perceive.texture.fuse import FusionConfig

    # Unlit, with the shading kept in the atlas, as the synthetic-path test scores it.
    baked = default_texture_fn(model.template, fusion=FusionConfig(deshade=False))
    r = evaluate_capture_holdout(path, model, frames=3, texture_fn=baked)
    assert r["tracks"] >= 1 and r["held_views"] >= 1, r
    # True poses and shapes: the captured-pose path scores like the synthetic one (rendered masks
    # instead of the true instance map, so not identically).
    assert r["psnr_db"] > 20 and 0.5 < r["ssim"] <= 1, r


def test_relit_scoring_favours_the_deshaded_albedo_and_agrees_with_the_albedo_psnr(clip, model):
    from benchmarks.texture.evaluate import evaluate_video_holdout
    from benchmarks.texture.holdout import default_texture_fn
    from perceive.texture.fuse import FusionConfig

    kw = {"frames": 3, "min_visible_px": 500, "max_tracks": 2}
    baked = default_texture_fn(model.template, fusion=FusionConfig(deshade=False))
    flat = default_texture_fn(model.template, fusion=FusionConfig(deshade=True))
    # Lit as the held-out frames are, an albedo with the training frames' shading baked in is shaded
    # twice, the de-shaded one once: relit scoring ranks them as the albedo PSNR does.
    b = evaluate_video_holdout(clip, model, texture_fn=baked, relit=True, **kw)
    f = evaluate_video_holdout(clip, model, texture_fn=flat, relit=True, **kw)
    assert f["psnr_db"] > b["psnr_db"], (b, f)
    assert f["albedo_psnr_db"] > b["albedo_psnr_db"], (b, f)
