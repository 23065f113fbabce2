"""Texture quality and speed on synthetic data with known textures (``permo eval texture``).

Ground truth: the poses and PCA shapes of the labels (so the texture stage is measured alone,
without network or fitting errors), the instance masks as observed masks, and each vehicle's true
albedo atlas (``synth.appearance.recolour_atlas`` of its labelled appearance). The reconstruction
samples the *shaded* image (sun, sky, reflections, exposure, blur, noise) while the truth is albedo,
so even a perfect visible texel differs from it by the lighting; the numbers measure the whole
chain as a user would see it.

Metrics per vehicle, then averaged over vehicles: PSNR and SSIM of the reconstructed atlas against
the truth on the texels each stage filled (visible, part, symmetric, prior) and on all chart texels;
unlit re-renders of the reconstructed and the true texture on the same mesh from novel viewpoints
(the observed side, the opposite side, the two flanks; 256 px, 15 degrees elevation); time per
vehicle. For a clip (``permo synth video``): per track, the best single frame against fusing up to
K frames (best views first).

Definitions: docs/design.md#texture-quality.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.texture.metrics import psnr, ssim_map
from benchmarks.texture.synthdata import GTSample, gt_atlas, load_sample, sample_indices
from core.log import get_logger, progress
from perceive.texture.api import TextureConfig, complete_state, visible_states
from perceive.texture.complete import STAGE_NAMES, linear_to_srgb, srgb_to_linear
from perceive.texture.fuse import fuse_template_views
from perceive.texture.layout import texel_layout
from perceive.texture.render import orbit_camera, orbit_pose, render_atlas

log = get_logger(__name__)

REGIONS = ("all",) + STAGE_NAMES
VIEWS = {"seen_side": 0.0, "left_flank": 90.0, "opposite_side": 180.0, "right_flank": 270.0}
MIN_REGION_TEXELS = 50


@dataclass
class VehicleScore:
    region: dict
    """region -> (psnr, ssim, texel count)."""
    views: dict
    """view -> (psnr, ssim)."""
    time_s: float


def _instance_map(s: GTSample) -> np.ndarray:
    """Observed instance map in fit order (k + 1 for s.vehicles[k]); vehicles that are not fitted
    (CAD shapes) get an id no fit has, so their pixels are rejected too."""
    im = np.zeros(s.instance.shape, np.int32)
    fitted = {v.instance_id: k + 1 for k, v in enumerate(s.vehicles)}
    for iid in s.all_instance_ids:
        im[s.instance == iid] = fitted.get(iid, 100000 + iid)
    return im


def gain_matched(atlas: np.ndarray, source: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """The atlas times the per-channel gain (linear RGB, least squares on the visible texels) that
    best maps it to the truth: factors out the global exposure and light level of the image, which
    an albedo truth does not have (shading variation and reflections stay)."""
    m = source == 1
    if m.sum() < 10:
        return np.asarray(atlas)
    a = srgb_to_linear(np.asarray(atlas, np.float64))
    t = srgb_to_linear(np.asarray(truth, np.float64))
    g = (a[m] * t[m]).sum(0) / np.maximum((a[m] ** 2).sum(0), 1e-9)
    return np.clip(np.round(linear_to_srgb(a * g)), 0, 255).astype(np.uint8)


def atlas_scores(atlas: np.ndarray, source: np.ndarray, truth: np.ndarray, inside: np.ndarray) -> dict:
    """region -> (PSNR, SSIM, texels, gain-matched PSNR, gain-matched SSIM)."""
    sm = ssim_map(atlas, truth)
    ag = gain_matched(atlas, source, truth)
    smg = ssim_map(ag, truth)
    out = {}
    for r, name in enumerate(REGIONS):
        m = inside if r == 0 else (source == r) & inside
        n = int(m.sum())
        nan = float("nan")
        out[name] = (psnr(atlas, truth, m), float(sm[m].mean()) if n else nan, n,
                     psnr(ag, truth, m), float(smg[m].mean()) if n else nan)
    return out


def view_scores(mesh, T_cam_from_vehicle, atlas, truth, size=256, gained=None) -> dict:
    cam = orbit_camera(size)
    eye_v = np.linalg.inv(T_cam_from_vehicle)[:3, 3]
    az0 = float(np.degrees(np.arctan2(eye_v[1], eye_v[0])))
    out = {}
    for name, off in VIEWS.items():
        T = orbit_pose(mesh, az0 + off)
        a, m = render_atlas(mesh, T, cam, atlas)
        b, _ = render_atlas(mesh, T, cam, truth)
        out[name] = (psnr(a, b, m), float(ssim_map(a, b)[m].mean()) if m.any() else float("nan"))
        if gained is not None:
            ag, _ = render_atlas(mesh, T, cam, gained)
            out[name] += (psnr(ag, b, m), float(ssim_map(ag, b)[m].mean()) if m.any() else float("nan"))
    return out


def _mean(vals):
    v = [x for x in vals if np.isfinite(x)]
    return float(np.mean(v)) if v else float("nan")


def summarise(scores: list[VehicleScore]) -> dict:
    reg = {}
    for name in REGIONS:
        rows = [s.region[name] for s in scores if s.region[name][2] >= MIN_REGION_TEXELS]
        reg[name] = {"psnr_db": _mean([r[0] for r in rows]), "ssim": _mean([r[1] for r in rows]),
                     "gain_matched_psnr_db": _mean([r[3] for r in rows]),
                     "gain_matched_ssim": _mean([r[4] for r in rows]),
                     "vehicles": len(rows),
                     "texel_fraction": _mean([s.region[name][2] / max(s.region["all"][2], 1) for s in scores])}
    views = {name: {"psnr_db": _mean([s.views[name][0] for s in scores]),
                    "ssim": _mean([s.views[name][1] for s in scores]),
                    "gain_matched_psnr_db": _mean([s.views[name][2] for s in scores]),
                    "gain_matched_ssim": _mean([s.views[name][3] for s in scores])}
             for name in VIEWS} if scores and scores[0].views else {}
    t = [s.time_s for s in scores]
    return {"vehicles": len(scores), "regions": reg, "novel_views": views,
            "time_per_vehicle_s": {"median": float(np.median(t)) if t else None,
                                   "mean": float(np.mean(t)) if t else None,
                                   "max": float(np.max(t)) if t else None}}


def evaluate_images(data: str | Path, model, limit: int | None = None, min_visible_px: int = 500,
                    config: TextureConfig | None = None, views: bool = True) -> dict:
    """Single-frame quality and speed on a ``permo synth images`` folder."""
    config = config or TextureConfig()
    data = Path(data)
    template = model.template
    t0 = time.perf_counter()
    layout = texel_layout(template)
    setup_s = time.perf_counter() - t0
    inside = np.asarray(template.atlas_part) >= 0
    idx = sample_indices(data)[:limit]
    scores: list[VehicleScore] = []
    all_times, all_cpu = [], []
    for i in progress(idx, total=len(idx), desc="texture eval", unit="img"):
        s = load_sample(data, i, model)
        if not s.vehicles:
            continue
        fits = [v.fit for v in s.vehicles]
        im = _instance_map(s)
        c0, p0 = time.perf_counter(), time.process_time()
        states = visible_states(s.image, s.camera, fits, template, im, config)
        vis_s = (time.perf_counter() - c0) / len(fits)
        vis_cpu = (time.process_time() - p0) / len(fits)
        for k, v in enumerate(s.vehicles):
            c1, p1 = time.perf_counter(), time.process_time()
            tex, _ = complete_state(states[k], template, config)
            dt = vis_s + time.perf_counter() - c1
            all_times.append(dt)
            all_cpu.append(vis_cpu + time.process_time() - p1)
            if v.visible_px < min_visible_px:
                continue
            truth = gt_atlas(template, v.appearance)
            reg = atlas_scores(tex.atlas, tex.source, truth, inside)
            vs = (view_scores(v.fit.mesh, v.fit.T_cam_from_vehicle, tex.atlas, truth,
                              gained=gain_matched(tex.atlas, tex.source, truth)) if views else {})
            scores.append(VehicleScore(reg, vs, dt))
    out = summarise(scores)
    out["time_per_vehicle_s_all"] = {"median": float(np.median(all_times)) if all_times else None,
                                     "mean": float(np.mean(all_times)) if all_times else None,
                                     "cpu_median": float(np.median(all_cpu)) if all_cpu else None,
                                     "vehicles": len(all_times)}
    out["setup_s"] = setup_s
    out.update({"data": str(data), "images": len(idx), "min_visible_px": min_visible_px})
    del layout
    return out


def evaluate_video(data: str | Path, model, frames: int = 8, min_visible_px: int = 500,
                   config: TextureConfig | None = None, max_tracks: int | None = None) -> dict:
    """Per track of a ``permo synth video`` clip: best single frame vs fusion of up to ``frames``
    frames (evenly spread over the frames where the track is visible)."""
    config = config or TextureConfig()
    data = Path(data)
    template = model.template
    layout = texel_layout(template)
    inside = np.asarray(template.atlas_part) >= 0
    idx = sample_indices(data)
    per_track: dict[int, list] = {}
    samples = {}
    for i in idx:
        s = load_sample(data, i, model)
        samples[i] = s
        for k, v in enumerate(s.vehicles):
            if v.track_id is not None and v.visible_px >= min_visible_px:
                per_track.setdefault(v.track_id, []).append((i, k))
    tracks = sorted(per_track, key=lambda t: -len(per_track[t]))
    tracks = [t for t in tracks if len(per_track[t]) >= 2][:max_tracks]
    need: dict[int, set] = {}
    chosen = {}
    for t in tracks:
        obs = per_track[t]
        sel = np.unique(np.round(np.linspace(0, len(obs) - 1, min(frames, len(obs)))).astype(int))
        chosen[t] = [obs[j] for j in sel]
        for i, k in chosen[t]:
            need.setdefault(i, set()).add(k)
    vis = {}
    for i in progress(sorted(need), total=len(need), desc="visible texels", unit="frame"):
        s = samples[i]
        states = visible_states(s.image, s.camera, [v.fit for v in s.vehicles], template, _instance_map(s), config)
        for k in need[i]:
            vis[(i, k)] = states[k]
    single, multi, cover_s, cover_m, tfuse = [], [], [], [], []
    for t in tracks:
        obs = chosen[t]
        sts = [vis[o] for o in obs]
        score = [float(st.confidence.sum()) for st in sts]
        b = int(np.argmax(score))
        i_b, k_b = obs[b]
        v = samples[i_b].vehicles[k_b]
        truth = gt_atlas(template, v.appearance)
        tex1, _ = complete_state(sts[b], template, config)
        c0 = time.perf_counter()
        fused = fuse_template_views(sts, np.ones(len(sts)), template)
        texm, _ = complete_state(fused, template, config)
        tfuse.append(time.perf_counter() - c0)
        for tex, dst, cov in ((tex1, single, cover_s), (texm, multi, cover_m)):
            reg = atlas_scores(tex.atlas, tex.source, truth, inside)
            vs = view_scores(v.fit.mesh, v.fit.T_cam_from_vehicle, tex.atlas, truth,
                             gained=gain_matched(tex.atlas, tex.source, truth))
            dst.append(VehicleScore(reg, vs, 0.0))
            cov.append(float((tex.source == 1).sum() / inside.sum()))
    return {"data": str(data), "tracks": len(tracks), "frames_per_track_max": frames,
            "frames_used_mean": float(np.mean([len(chosen[t]) for t in tracks])) if tracks else 0.0,
            "single_frame": {**summarise(single), "visible_coverage": _mean(cover_s)},
            "multi_frame": {**summarise(multi), "visible_coverage": _mean(cover_m)},
            "fusion_time_s_median": float(np.median(tfuse)) if tfuse else None, "min_visible_px": min_visible_px,
            "_layout_texels": len(layout.rows)}


def format_table(res: dict) -> str:
    """Markdown tables of an ``evaluate_images`` / ``evaluate_video`` result."""
    lines = []

    def region_rows(r, label=""):
        for name in REGIONS:
            x = r["regions"][name]
            lines.append(f"| {label}{name} | {x['psnr_db']:.2f} | {x['ssim']:.3f} | {x['gain_matched_psnr_db']:.2f} | "
                         f"{x['gain_matched_ssim']:.3f} | {x['vehicles']} | {100 * x['texel_fraction']:.1f}% |")
        for name, x in r.get("novel_views", {}).items():
            lines.append(f"| {label}re-render {name} | {x['psnr_db']:.2f} | {x['ssim']:.3f} | "
                         f"{x['gain_matched_psnr_db']:.2f} | {x['gain_matched_ssim']:.3f} | {r['vehicles']} | |")

    lines.append("| region / view | PSNR (dB) | SSIM | gain-matched PSNR (dB) | gain-matched SSIM | vehicles "
                 "| share of texels |")
    lines.append("|---|---|---|---|---|---|---|")
    if "single_frame" in res:
        region_rows(res["single_frame"], "single frame: ")
        region_rows(res["multi_frame"], "multi-frame: ")
    else:
        region_rows(res)
    return "\n".join(lines)


def evaluate_video_holdout(data: str | Path, model, frames: int = 8, min_visible_px: int = 500,
                           config: TextureConfig | None = None, max_tracks: int | None = None,
                           texture_fn=None, relit: bool = False) -> dict:
    """Held-out-view PSNR/SSIM per track of a ``permo synth video`` clip (``benchmarks.texture.holdout``)
    beside the albedo PSNR of the same atlas against the true one, so the two can be compared where
    the truth is known. Up to ``frames`` observations per track (evenly spread), at least 2."""
    from benchmarks.texture.holdout import TrackView, holdout_track, summarise_tracks

    config = config or TextureConfig()
    data = Path(data)
    template = model.template
    inside = np.asarray(template.atlas_part) >= 0
    samples = {i: load_sample(data, i, model) for i in sample_indices(data)}
    per_track: dict[int, list] = {}
    for i, s in samples.items():
        for k, v in enumerate(s.vehicles):
            if v.track_id is not None and v.visible_px >= min_visible_px:
                per_track.setdefault(v.track_id, []).append((i, k))
    tracks = [t for t in sorted(per_track, key=lambda t: -len(per_track[t])) if len(per_track[t]) >= 2][:max_tracks]
    rows = []
    for t in progress(tracks, total=len(tracks), desc="held-out views", unit="track"):
        obs = per_track[t]
        sel = np.unique(np.round(np.linspace(0, len(obs) - 1, min(frames, len(obs)))).astype(int))
        views = [TrackView(samples[i].image, samples[i].camera, tuple(v.fit for v in samples[i].vehicles), k,
                           _instance_map(samples[i])) for i, k in (obs[j] for j in sel)]
        r = holdout_track(views, template, texture_fn, config, relit=relit)
        if r is None:
            continue
        i0, k0 = obs[0]
        truth = gt_atlas(template, samples[i0].vehicles[k0].appearance)
        r["albedo_psnr_db"] = psnr(r.pop("atlas"), truth, inside)
        r["track_id"] = int(t)
        rows.append(r)
    out = {"data": str(data), "frames_per_track_max": frames, "min_visible_px": min_visible_px,
           **summarise_tracks(rows), "per_track": rows}
    out["albedo_psnr_db"] = _mean([r["albedo_psnr_db"] for r in rows])
    if len(rows) >= 3:
        out["pearson_holdout_vs_albedo"] = float(np.corrcoef([r["psnr_db"] for r in rows],
                                                             [r["albedo_psnr_db"] for r in rows])[0, 1])
    return out
