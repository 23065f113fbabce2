"""Held-out-view texture metric: a track textured from some of its frames, re-rendered into the others.

Works where no true texture exists (real video): per track, the observations are split in time order,
every other one textures the vehicle (visible texels fused, then completed, as a capture does) and the
rest are held out; the textured mesh is rendered unlit with each held-out frame's pose and camera
(``perceive.texture.render.render_atlas``, the project's rasteriser) and compared with the frame
inside the vehicle's mask there (the rendered silhouette where the frame's instance map gives the
pixel to this vehicle, less a ``BORDER_PX`` rim where background leaks in). PSNR pools the squared
errors of all held-out pixels of a track (all channels, peak 255); SSIM is the mean of the SSIM map
(``benchmarks.texture.metrics``) over the same pixels. The render is unlit while the frame is shaded,
so a perfect albedo does not score infinity: the number measures what a viewer of the asset sees.

Definitions: docs/design.md#held-out-view-texture-metric.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from benchmarks.texture.metrics import ssim_map
from core.types import CameraIntrinsics, VehicleFit

BORDER_PX = 2
"""Rim of the scored mask dropped at the silhouette's edge (pose error and background leak there)."""
MIN_HELD_PX = 100
"""Held-out views with fewer scored pixels are skipped."""
CROP_PAD_PX = 8


@dataclass(frozen=True)
class TrackView:
    """One frame where a track is seen."""

    image: np.ndarray
    """(H, W, 3) uint8 RGB frame (undistorted to ``camera``)."""
    camera: CameraIntrinsics
    """Pinhole intrinsics of ``image``."""
    fits: tuple[VehicleFit, ...]
    """Every vehicle of the frame (the others occlude this one), camera frame."""
    k: int
    """This track's index in ``fits``."""
    instance_map: np.ndarray
    """(H, W) int32 observed instance map, ``j + 1`` for ``fits[j]``, 0 for none."""


TextureFn = Callable[[list, list], np.ndarray]
"""(training TexelStates, their weights) -> (S, S, 3) uint8 atlas."""


def default_texture_fn(template, config=None, fusion=None) -> TextureFn:
    """The capture's texturing: fuse the visible texels of the views (``fusion``: a
    ``perceive.texture.fuse.FusionConfig``, the default where None), complete once."""
    from perceive.texture.api import TextureConfig, complete_state
    from perceive.texture.fuse import fuse_template_views

    cfg = config or TextureConfig()

    def fn(states: list, weights: list) -> np.ndarray:
        fused = fuse_template_views(states, weights, template, fusion)
        return np.asarray(complete_state(fused, template, cfg)[0].atlas)

    return fn


def split_views(n: int) -> tuple[list[int], list[int]]:
    """Training and held-out view indices of ``n`` time-ordered views: alternate, so the training
    views span the track (every held-out view lies between two training ones)."""
    if n < 2:
        raise ValueError(f"a held-out split needs at least 2 views, got {n}")
    return list(range(0, n, 2)), list(range(1, n, 2))


def scored_mask(render_mask: np.ndarray, instance_map: np.ndarray, k: int) -> np.ndarray:
    """(H, W) bool pixels scored in a held-out view: rendered and observed as vehicle ``k``, eroded."""
    m = (np.asarray(render_mask, bool) & (np.asarray(instance_map) == k + 1)).astype(np.uint8)
    if BORDER_PX > 0:
        m = cv2.erode(m, np.ones((2 * BORDER_PX + 1,) * 2, np.uint8))
    return m.astype(bool)


def render_into(view: TrackView, atlas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((H, W, 3) uint8 unlit render of the view's vehicle with ``atlas``, (H, W) bool scored mask)."""
    from perceive.texture.render import render_atlas

    fit = view.fits[view.k]
    img, m = render_atlas(fit.mesh, np.asarray(fit.T_cam_from_vehicle), view.camera, atlas)
    return img, scored_mask(m, view.instance_map, view.k)


def view_errors(image: np.ndarray, render: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(squared errors (P, 3), SSIM values (P,)) over the mask's P pixels; SSIM on the mask's box only."""
    ys, xs = np.nonzero(mask)
    y0, y1 = max(ys.min() - CROP_PAD_PX, 0), ys.max() + CROP_PAD_PX + 1
    x0, x1 = max(xs.min() - CROP_PAD_PX, 0), xs.max() + CROP_PAD_PX + 1
    a = np.asarray(render[y0:y1, x0:x1], np.float64)
    b = np.asarray(image[y0:y1, x0:x1], np.float64)
    mm = mask[y0:y1, x0:x1]
    return ((a - b) ** 2)[mm], ssim_map(a, b)[mm]


def relit_atlas(atlas: np.ndarray, view: TrackView, template, config=None) -> np.ndarray:
    """(S, S, 3) uint8 ``atlas`` lit as ``view``'s frame is: every texel the view sees multiplied, in
    linear RGB, by the view's own low-frequency shading estimate
    (:func:`perceive.texture.best_pixels.shading_estimate`: 3 light parameters fitted on the frame,
    as an exposure would be), so an albedo without shading is scored as a renderer would show it."""
    from perceive.texture.api import TextureConfig, visible_states
    from perceive.texture.best_pixels import shading_estimate
    from perceive.texture.complete import VISIBLE, linear_to_srgb, srgb_to_linear
    from perceive.texture.fuse import template_normals
    from perceive.texture.layout import texel_layout

    lay = texel_layout(template)
    st = visible_states(view.image, view.camera, list(view.fits), template, view.instance_map,
                        config or TextureConfig(), only=[view.k])[0]
    shade = shading_estimate(st.rgb, st.source == VISIBLE, template_normals(template, lay), lay.material)
    out = np.array(atlas, np.uint8, copy=True)
    lin = srgb_to_linear(out[lay.rows, lay.cols]) * shade[:, None]
    out[lay.rows, lay.cols] = np.clip(np.round(linear_to_srgb(lin)), 0, 255).astype(np.uint8)
    return out


def holdout_track(views: Sequence[TrackView], template, texture_fn: TextureFn | None = None,
                  config=None, split: tuple[list[int], list[int]] | None = None, relit: bool = False) -> dict | None:
    """Held-out-view PSNR/SSIM of one track; None when no held-out view has ``MIN_HELD_PX`` pixels.
    ``template``: the vehicle model's template the fits use; ``split``: (training, held-out) view
    indices, :func:`split_views` by default; ``relit``: the atlas lit as each held-out frame is
    (:func:`relit_atlas`) before it is rendered there."""
    from perceive.texture.api import TextureConfig, visible_states

    cfg = config or TextureConfig()
    fn = texture_fn or default_texture_fn(template, cfg)
    train, held = split or split_views(len(views))
    states, weights = [], []
    for i in train:
        v = views[i]
        states += visible_states(v.image, v.camera, list(v.fits), template, v.instance_map, cfg, only=[v.k])
        weights.append(float(v.fits[v.k].confidence))
    atlas = fn(states, weights)
    sq, ss, used = [], [], 0
    for i in held:
        img, m = render_into(views[i], relit_atlas(atlas, views[i], template, cfg) if relit else atlas)
        if m.sum() < MIN_HELD_PX:
            continue
        e, s = view_errors(views[i].image, img, m)
        sq.append(e)
        ss.append(s)
        used += 1
    if not used:
        return None
    sq, ss = np.concatenate(sq), np.concatenate(ss)
    mse = float(sq.mean())
    return {"psnr_db": float("inf") if mse == 0 else float(10 * np.log10(255.0 ** 2 / mse)),
            "ssim": float(ss.mean()), "pixels": len(ss), "train_views": len(train), "held_views": used,
            "atlas": atlas}


def summarise_tracks(rows: list[dict]) -> dict:
    """Mean over tracks of the held-out PSNR and SSIM (and the pixel-pooled PSNR over all tracks)."""
    rows = [r for r in rows if r is not None]
    if not rows:
        return {"tracks": 0, "psnr_db": float("nan"), "ssim": float("nan"), "pooled_psnr_db": float("nan")}
    mse = sum(r["pixels"] * 255.0 ** 2 / 10 ** (r["psnr_db"] / 10) for r in rows) / sum(r["pixels"] for r in rows)
    return {"tracks": len(rows), "psnr_db": float(np.mean([r["psnr_db"] for r in rows])),
            "ssim": float(np.mean([r["ssim"] for r in rows])),
            "pooled_psnr_db": float(10 * np.log10(255.0 ** 2 / mse)) if mse > 0 else float("inf"),
            "held_views": int(sum(r["held_views"] for r in rows)), "pixels": int(sum(r["pixels"] for r in rows))}



def format_holdout(res: dict) -> str:
    """Markdown table of a held-out-view result: one row per track, then the mean."""
    src = res.get("capture") or res.get("data")
    has_albedo = "albedo_psnr_db" in res
    head = "| track | views textured / held out | pixels | held-out PSNR (dB) | held-out SSIM |"
    lines = [f"## held-out views: {src}", head + (" albedo PSNR (dB) |" if has_albedo else ""),
             "|---|---|---|---|---|" + ("---|" if has_albedo else "")]
    for r in res["per_track"]:
        row = (f"| {r['track_id']} | {r['train_views']} / {r['held_views']} | {r['pixels']} | {r['psnr_db']:.2f} | "
               f"{r['ssim']:.3f} |")
        lines.append(row + (f" {r['albedo_psnr_db']:.2f} |" if has_albedo else ""))
    mean = f"| mean of {res['tracks']} | | {res.get('pixels', 0)} | {res['psnr_db']:.2f} | {res['ssim']:.3f} |"
    lines.append(mean + (f" {res['albedo_psnr_db']:.2f} |" if has_albedo else ""))
    if "pearson_holdout_vs_albedo" in res:
        lines.append(f"\nPearson correlation of held-out and albedo PSNR over tracks: "
                     f"{res['pearson_holdout_vs_albedo']:.2f}")
    return "\n".join(lines)
