"""Entry points: texture every fitted vehicle of one image, write the outputs, the debug figure."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from core.fsio import write_bytes_atomic, write_text_atomic
from core.types import CameraIntrinsics, VehicleFit, VehicleTexture
from perceive.dense_maps import instance_map_from_dense  # noqa: F401  (re-exported)
from perceive.texture.complete import STAGE_NAMES, CompletionConfig, TexelState, complete
from perceive.texture.layout import TexelLayout, texel_layout
from perceive.texture.visible import VisibleTexels, render_fits, visible_texels


@dataclass(frozen=True)
class TextureConfig:
    """Settings of texture extraction."""

    completion: CompletionConfig = field(default_factory=CompletionConfig)
    depth_tol_m: float = 0.05
    """Base depth tolerance of the z-test, metres (grows at grazing angles, see visible.py)."""
    border_px: int = 1
    """Pixels of each fitted silhouette ignored at its border (background leaks there)."""
    keep_stages: bool = False
    """Keep the atlas after each completion stage (for ``--debug-texture``)."""


def state_from_visible(vis: VisibleTexels) -> TexelState:
    seen = vis.confidence > 0
    return TexelState(rgb=vis.rgb.astype(np.float64), confidence=vis.confidence.astype(np.float64),
                      source=np.where(seen, 1, 0).astype(np.uint8))


def state_to_texture(state: TexelState, layout: TexelLayout, fill_rgb: np.ndarray | None = None) -> VehicleTexture:
    """Scatter per-texel state into atlas images. Outside the charts the atlas holds ``fill_rgb``
    (the template prior, gutters included) so bilinear lookups at chart borders stay clean; there,
    the gutter is dilated from the nearest chart texel instead."""
    S = layout.size
    if fill_rgb is None:
        atlas = np.zeros((S, S, 3), np.uint8)
    else:
        atlas = np.array(fill_rgb, np.uint8, copy=True)
    rgb = np.clip(np.round(state.rgb), 0, 255).astype(np.uint8)
    atlas[layout.rows, layout.cols] = rgb
    conf = np.zeros((S, S), np.float32)
    conf[layout.rows, layout.cols] = np.clip(state.confidence, 0, 1)
    src = np.zeros((S, S), np.uint8)
    src[layout.rows, layout.cols] = state.source
    # Gutter: copy the nearest filled chart texel (avoids prior-coloured halos when rendering).
    filled = src > 0
    if filled.any() and not filled.all():
        from scipy import ndimage

        dist, (ri, ci) = ndimage.distance_transform_edt(~filled, return_indices=True)
        near = (~filled) & (dist <= 4) & (layout.index < 0)
        atlas[near] = atlas[ri[near], ci[near]]
    return VehicleTexture(atlas=atlas, confidence=conf, source=src)


def texture_to_state(tex: VehicleTexture, layout: TexelLayout) -> TexelState:
    return TexelState(rgb=np.asarray(tex.atlas, np.float64)[layout.rows, layout.cols],
                      confidence=np.asarray(tex.confidence, np.float64)[layout.rows, layout.cols],
                      source=np.asarray(tex.source, np.uint8)[layout.rows, layout.cols].copy())


def prior_texels(template, layout: TexelLayout) -> np.ndarray:
    return np.asarray(template.prior_atlas, np.float64)[layout.rows, layout.cols]


def complete_state(state: TexelState, template, config: TextureConfig = TextureConfig(),
                   keep_stages: bool = False) -> tuple[VehicleTexture, list[VehicleTexture]]:
    """Run the completion stages on a visible-texel state; returns the final texture and (with
    ``keep_stages``) one texture per stage: visible, part, symmetric, prior. ``template``: the vehicle
    model's template (its atlas layout and prior)."""
    layout = texel_layout(template)
    k = config.completion.prior_solve_scale
    coarse = texel_layout(template, template.atlas_size // k) if k > 1 else None
    final, stages = complete(state, layout, prior_texels(template, layout), config.completion, keep_stages, coarse)
    prior = template.prior_atlas
    return (state_to_texture(final, layout, prior),
            [state_to_texture(s, layout, None) for s in stages])


def visible_states(image_rgb: np.ndarray, cam: CameraIntrinsics, fits: list[VehicleFit], template,
                   instance_map: np.ndarray | None = None, config: TextureConfig = TextureConfig(),
                   only: list[int] | None = None) -> list[TexelState]:
    """Visible texels of every fit (one z-buffer over all of them), or of the fits numbered in
    ``only`` (in that order; the others still occlude them). ``template``: the vehicle model's
    template the fits were made with."""
    layout = texel_layout(template)
    img = np.asarray(image_rgb)
    if img.shape[:2] != (cam.height, cam.width):
        raise ValueError(f"image is {img.shape[1]}x{img.shape[0]}, camera {cam.width}x{cam.height}")
    if not fits:
        return []
    ks = list(range(len(fits))) if only is None else [int(k) for k in only]
    if not ks:
        return []
    buffers = render_fits(cam, fits)
    return [state_from_visible(visible_texels(img, cam, fits[k], k, buffers, layout, template.texels_per_metre,
                                              instance_map, config.depth_tol_m, config.border_px))
            for k in ks]


def texture_vehicles(image_rgb: np.ndarray, cam: CameraIntrinsics, fits: list[VehicleFit], template,
                     instance_map: np.ndarray | None = None, config: TextureConfig = TextureConfig(),
                     stages_out: list | None = None) -> list[VehicleTexture]:
    """Complete texture atlas of every fitted vehicle of one image.

    ``template``: the vehicle model's template the fits were made with (atlas layout and prior).
    ``instance_map``: optional (H, W) int observed instance labels, ``k + 1`` for ``fits[k]`` and 0
    for no vehicle (e.g. :func:`instance_map_from_dense`); texels landing on another vehicle's
    label are rejected. ``stages_out``: a list that receives, per vehicle, the four stage textures
    (visible, part, symmetric, prior) when ``config.keep_stages`` is set.
    """
    states = visible_states(image_rgb, cam, fits, template, instance_map, config)
    out = []
    for s in states:
        tex, stages = complete_state(s, template, config, config.keep_stages)
        out.append(tex)
        if stages_out is not None:
            stages_out.append(stages)
    return out


# --------------------------------------------------------------------------------------------
# Outputs
# --------------------------------------------------------------------------------------------


def _png(img: np.ndarray) -> bytes:
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def confidence_image(tex: VehicleTexture) -> np.ndarray:
    """(H, W) uint8 confidence * 255."""
    return np.clip(np.round(np.asarray(tex.confidence) * 255), 0, 255).astype(np.uint8)


SOURCE_RGB = np.array([(255, 255, 255), (40, 160, 60), (70, 120, 230), (240, 170, 30), (200, 60, 60)], np.uint8)
"""Display colour per texel source (empty, visible, part, symmetric, prior)."""


def stage_renders(stages: list[VehicleTexture], fit: VehicleFit, size: int = 256) -> list[np.ndarray]:
    """Per stage, unlit re-renders of the fitted mesh from the observed side and the opposite side
    (side by side), for the second row of :func:`debug_figure`."""
    from perceive.texture.render import orbit_camera, orbit_pose, render_atlas

    cam = orbit_camera(size)
    eye = np.linalg.inv(np.asarray(fit.T_cam_from_vehicle))[:3, 3]
    az = float(np.degrees(np.arctan2(eye[1], eye[0])))
    poses = [orbit_pose(fit.mesh, az), orbit_pose(fit.mesh, az + 180.0)]
    out = []
    for s in stages:
        a = np.array(s.atlas, copy=True)
        a[np.asarray(s.source) == 0] = 255
        out.append(np.concatenate([render_atlas(fit.mesh, T, cam, a)[0] for T in poses], axis=1))
    return out


def write_texture_outputs(out_dir: str | os.PathLike, index: int, texture: VehicleTexture,
                          debug_stages: list[VehicleTexture] | None = None,
                          fit: VehicleFit | None = None) -> dict[str, Path]:
    """Write ``vehicle_III_texture.png`` (RGB atlas), ``vehicle_III_confidence.png`` (8-bit,
    confidence * 255), ``vehicle_III_source.png`` (uint8 stage per texel: 0 empty, 1 visible,
    2 part, 3 symmetric, 4 prior), ``vehicle_III_texture.json`` (texel counts per stage) and, with
    ``debug_stages``, ``vehicle_III_texture_stages.png`` (the four-stage figure; with ``fit``, the
    paper's second row of re-renders too: observed side and opposite side). Returns the paths."""
    d = Path(out_dir)
    stem = f"vehicle_{index:03d}"
    paths = {"texture": d / f"{stem}_texture.png", "confidence": d / f"{stem}_confidence.png",
             "source": d / f"{stem}_source.png"}
    write_bytes_atomic(paths["texture"], _png(np.asarray(texture.atlas)))
    write_bytes_atomic(paths["confidence"], _png(confidence_image(texture)))
    write_bytes_atomic(paths["source"], _png(np.asarray(texture.source)))
    if debug_stages:
        paths["stages"] = d / f"{stem}_texture_stages.png"
        renders = stage_renders(debug_stages, fit) if fit is not None else None
        write_bytes_atomic(paths["stages"], _png(debug_figure(debug_stages, renders)))
    src = np.asarray(texture.source)
    inside = src > 0
    counts = {name: int((src == i + 1).sum()) for i, name in enumerate(STAGE_NAMES)}
    write_text_atomic(d / f"{stem}_texture.json", json.dumps(
        {"atlas_size": int(src.shape[0]), "texels": int(inside.sum()), "texels_by_source": counts,
         "mean_confidence": float(np.asarray(texture.confidence)[inside].mean()) if inside.any() else 0.0},
        indent=1))
    return paths


def debug_figure(stages: list[VehicleTexture], renders: list[np.ndarray] | None = None,
                 tile: int = 384) -> np.ndarray:
    """(H, W, 3) uint8 figure like the paper's: the atlas after each stage (visible, part,
    symmetric, prior) left to right, empty texels white; optional re-renders (one per stage) in a
    second row; a source map strip under each atlas."""
    cols = []
    for k, s in enumerate(stages):
        a = np.array(s.atlas, copy=True)
        a[np.asarray(s.source) == 0] = 255
        a = cv2.resize(a, (tile, tile), interpolation=cv2.INTER_AREA)
        src = SOURCE_RGB[np.asarray(s.source)]
        src = cv2.resize(src, (tile // 3, tile // 3), interpolation=cv2.INTER_NEAREST)
        strip = np.full((tile // 3, tile, 3), 255, np.uint8)
        strip[:, :tile // 3] = src
        name = STAGE_NAMES[k] if k < len(STAGE_NAMES) else str(k)
        label = f"({'abcd'[k] if k < 4 else k}) {name}"
        cv2.putText(strip, label, (tile // 3 + 8, tile // 6 + 6), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1,
                    cv2.LINE_AA)
        col = [a, strip]
        if renders is not None and k < len(renders):
            r = renders[k]
            h = round(r.shape[0] * tile / r.shape[1])
            col.append(cv2.resize(r, (tile, h), interpolation=cv2.INTER_AREA))
        col = np.concatenate(col, axis=0)
        cols.append(col)
        cols.append(np.full((col.shape[0], 6, 3), 255, np.uint8))
    h = max(c.shape[0] for c in cols)
    cols = [np.pad(c, ((0, h - c.shape[0]), (0, 0), (0, 0)), constant_values=255) for c in cols[:-1]]
    return np.concatenate(cols, axis=1)
