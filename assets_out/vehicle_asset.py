"""Write one track's vehicle asset in every format: ``track_N.glb``, ``track_N.usd`` (+ atlas PNG)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from assets_out.gltf_asset import write_vehicle_glb
from assets_out.metadata import asset_name
from assets_out.usd_asset import texture_file_name, write_vehicle_usd
from core.fsio import check_output_file
from core.types import Track


@dataclass(frozen=True)
class VehicleAssetFiles:
    """Paths of one written asset."""

    glb: Path
    usd: Path
    texture: Path | None
    """The atlas PNG the .usd reads (None for an untextured track)."""


def planned_asset_files(track: Track, assets_dir: str | os.PathLike) -> VehicleAssetFiles:
    """Where :func:`write_vehicle_asset` will write (nothing is touched)."""
    d = Path(assets_dir)
    name = asset_name(track)
    return VehicleAssetFiles(glb=d / f"{name}.glb", usd=d / f"{name}.usd",
                             texture=None if track.texture is None else d / texture_file_name(track))


def check_asset_outputs(track: Track, assets_dir: str | os.PathLike, overwrite: bool) -> VehicleAssetFiles:
    """Raise InputError before any work if an asset file exists and ``overwrite`` is off."""
    files = planned_asset_files(track, assets_dir)
    for p in (files.glb, files.usd, files.texture):
        if p is not None:
            check_output_file(p, overwrite=overwrite)
    return files


def write_vehicle_asset(track: Track, assets_dir: str | os.PathLike, overwrite: bool = False) -> VehicleAssetFiles:
    """Write the .glb, the .usd and the atlas of a track's vehicle (each file atomically)."""
    files = check_asset_outputs(track, assets_dir, overwrite)
    write_vehicle_glb(track, files.glb, overwrite=overwrite)
    write_vehicle_usd(track, files.usd, overwrite=overwrite)
    return files
