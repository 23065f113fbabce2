"""Texture extraction (paper §7.2, eq. 7): visible texels through the fitted meshes (occlusion-aware),
part-level, symmetric and prior (Poisson) completion, multi-frame fusion and outputs
(docs/design.md#texture).

Public API::

    from perceive.texture import texture_vehicles, write_texture_outputs, debug_figure, fuse_textures
    textures = texture_vehicles(image_rgb, cam, fits, model.template, instance_map=None, config=TextureConfig())
    write_texture_outputs(out_dir, index, textures[i], debug_stages=None)

Modules: ``layout`` (per-template texel tables and surface graph), ``visible``, ``complete``,
``fuse``, ``api`` (entry points and outputs), ``render`` (unlit re-rendering). Its measurement
(PSNR/SSIM, the synthetic test set, ``permo eval texture``) is :mod:`benchmarks.texture`.
"""

from perceive.texture.api import (
    TextureConfig,
    complete_state,
    debug_figure,
    instance_map_from_dense,
    texture_vehicles,
    visible_states,
    write_texture_outputs,
)
from perceive.texture.complete import CompletionConfig
from perceive.texture.fuse import fuse_textures, texture_fuser

__all__ = ["CompletionConfig", "TextureConfig", "complete_state", "debug_figure", "fuse_textures",
           "instance_map_from_dense", "texture_fuser", "texture_vehicles", "visible_states", "write_texture_outputs"]
