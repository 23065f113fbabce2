"""``export_scene``: write a TrafficScene's vehicle assets and its scene file, format by suffix.

=========================  ======================================================================
suffix                     output
=========================  ======================================================================
``.usd .usda .usdc``       USD stage referencing the assets' .usd (``flatten``: one layer)
``.glb``                   glTF binary with every vehicle embedded and animated
``.xosc``                  OpenSCENARIO 1.x, vehicles pointing at their .glb (``model3d``)
``.txt``                   KITTI tracking text of all tracks (no assets)
=========================  ======================================================================

Every output is checked before anything is written (no clobbering without ``overwrite``), each
file is written atomically, and the scene file comes last, so an interrupted export never leaves a
scene that points at a missing or half-written asset.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from assets_out.vehicle_asset import check_asset_outputs, write_vehicle_asset
from perceive.errors import InputError
from perceive.fsio import check_output_file
from perceive.log import get_logger
from perceive.types import SceneAsset, TrafficScene
from scenes.gltf_scene import write_gltf_scene
from scenes.kitti_tracking import write_scene_kitti_tracking
from scenes.usd_scene import USD_SUFFIXES, write_usd_scene
from scenes.xosc import write_xosc

log = get_logger(__name__)

SCENE_FORMATS = (*USD_SUFFIXES, ".glb", ".xosc", ".txt")


def default_assets_dir(out_path: str | os.PathLike) -> Path:
    """``<scene stem>_assets`` next to the scene file (one folder per scene, so scenes never share)."""
    out = Path(out_path)
    return out.parent / f"{out.stem}_assets"


def _rel(path: Path, start: Path) -> str:
    return Path(os.path.relpath(path.resolve(), start.resolve())).as_posix()


def export_scene(scene: TrafficScene, out_path: str | os.PathLike, assets_dir: str | os.PathLike | None = None,
                 overwrite: bool = False, flatten: bool = False) -> list[Path]:
    """Write the assets and the scene; return every written path (the scene file last)."""
    out = Path(out_path)
    suffix = out.suffix.lower()
    if suffix not in SCENE_FORMATS:
        raise InputError(f"{out}: unknown scene format {out.suffix!r}; use one of {', '.join(SCENE_FORMATS)}")
    if flatten and suffix not in USD_SUFFIXES:
        raise InputError("--flatten applies to USD scenes only (.usd, .usda, .usdc)")
    check_output_file(out, overwrite=overwrite)
    empty = [t.track_id for t in scene.tracks if len(t.frame_indices) == 0]
    if empty:  # a track without a single state has no pose to write in any format
        log.warning("skipping %d track(s) without states: %s", len(empty), ", ".join(map(str, empty)))
        scene = replace(scene, tracks=tuple(t for t in scene.tracks if len(t.frame_indices)))
    if suffix == ".txt":
        return [write_scene_kitti_tracking(scene, out, overwrite=overwrite)]

    adir = Path(assets_dir) if assets_dir is not None else default_assets_dir(out)
    for track in scene.tracks:  # fail before writing anything
        check_asset_outputs(track, adir, overwrite)
    written, assets = [], {}
    for track in scene.tracks:
        files = write_vehicle_asset(track, adir, overwrite=overwrite)
        written += [p for p in (files.glb, files.usd, files.texture) if p is not None]
        assets[track.track_id] = SceneAsset(track_id=track.track_id, glb_path=_rel(files.glb, out.parent),
                                            usd_path=_rel(files.usd, out.parent))
    log.info("wrote %d vehicle assets to %s", len(assets), adir)
    if suffix in USD_SUFFIXES:
        written.append(write_usd_scene(scene, out, {k: a.usd_path for k, a in assets.items()},
                                       overwrite=overwrite, flatten=flatten))
    elif suffix == ".glb":
        written.append(write_gltf_scene(scene, out, overwrite=overwrite))
    else:
        written.append(write_xosc(scene, out, {k: a.glb_path for k, a in assets.items()}, overwrite=overwrite))
    log.info("wrote %s", out)
    return written
