"""``export_scene(s)``: write a TrafficScene's vehicle assets and its scene files, format by suffix.

=========================  ======================================================================
suffix                     output
=========================  ======================================================================
``.usd .usda .usdc``       USD stage referencing the assets' .usd (``flatten``: one layer)
``.glb``                   glTF binary with every vehicle embedded and animated
``.xosc``                  OpenSCENARIO 1.2 on the scene's road, vehicles pointing at their .glb
                           (``model3d``); its road is written too (:func:`road_file_of`)
``.xodr``                  OpenDRIVE road of the scene (no assets)
``.txt``                   KITTI tracking text of all tracks (no assets)
=========================  ======================================================================

Every output is checked before anything is written (no clobbering without ``overwrite``), each
file is written atomically, and the scene file comes last, so an interrupted export never leaves a
scene that points at a missing or half-written asset. An .xosc names its road by a path relative to
itself: the .xodr among the outputs where exactly one is given, else ``<stem>.xodr`` beside it, written
with it (one road for every output: both come from the same scene).
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from assets_out.vehicle_asset import check_asset_outputs, planned_asset_files, write_vehicle_asset
from core.errors import InputError
from core.fsio import check_output_dir, check_output_file, undo_on_failure
from core.log import get_logger
from core.types import SceneAsset, TrafficScene
from scenes.gltf_scene import write_gltf_scene
from scenes.kitti_tracking import write_scene_kitti_tracking
from scenes.road_network import lane_choice, road_layout, write_xodr
from scenes.usd_scene import USD_SUFFIXES, write_usd_scene
from scenes.xosc import write_xosc

log = get_logger(__name__)

SCENE_FORMATS = (*USD_SUFFIXES, ".glb", ".xosc", ".xodr", ".txt")
NO_ASSETS = (".txt", ".xodr")
"""Formats that reference no vehicle assets."""


def road_file_of(xosc_path: str | os.PathLike, out_paths=()) -> Path:
    """The .xodr an .xosc references: the one .xodr of ``out_paths`` where exactly one is given, else
    ``<stem>.xodr`` beside the .xosc."""
    roads = [Path(p) for p in out_paths if Path(p).suffix.lower() == ".xodr"]
    if len(roads) == 1:
        return roads[0]
    return Path(xosc_path).with_suffix(".xodr")


def implied_roads(out_paths) -> list[Path]:
    """The road files of the .xosc among ``out_paths`` that are not themselves among them."""
    outs = [Path(p) for p in out_paths]
    known = {o.resolve() for o in outs}
    return [r for r in with_roads(outs) if r.resolve() not in known]


def with_roads(out_paths) -> list[Path]:
    """``out_paths`` and the road file of every .xosc among them (each path once, roads first so a
    scenario is written after its road)."""
    outs = [Path(p) for p in out_paths]
    roads = [road_file_of(o, outs) for o in outs if o.suffix.lower() == ".xosc"]
    known = {o.resolve() for o in outs}
    extra = []
    for road in roads:
        if road.resolve() not in known:
            known.add(road.resolve())
            extra.append(road)
    return sorted([*extra, *outs], key=lambda o: o.suffix.lower() != ".xodr")


def default_assets_dir(out_path: str | os.PathLike) -> Path:
    """``<scene stem>_assets`` next to the scene file (one folder per scene, so scenes never share)."""
    out = Path(out_path)
    return out.parent / f"{out.stem}_assets"


def _rel(path: Path, start: Path) -> str:
    return Path(os.path.relpath(path.resolve(), start.resolve())).as_posix()


def capture_file_path(out_path: str | os.PathLike) -> Path:
    """``scene.permo.json`` beside a scene file (``scene.usd`` -> ``scene.permo.json``)."""
    out = Path(out_path)
    return out.parent / f"{out.stem}.permo.json"


def assets_dirs(out_paths, assets_dir: str | os.PathLike | None = None) -> set[Path]:
    """The assets folders :func:`export_scenes` writes for these scene files (none for .txt)."""
    return {Path(assets_dir) if assets_dir is not None else default_assets_dir(o)
            for o in map(Path, out_paths) if o.suffix.lower() not in NO_ASSETS}


def check_assets_dirs(out_paths, assets_dir: str | os.PathLike | None, overwrite: bool) -> None:
    """Before a capture: every assets folder of these scene files can be written, and holds no
    vehicle assets of an earlier run unless ``overwrite`` (the tracks, hence the exact file names,
    are known only after the capture)."""
    for adir in sorted(assets_dirs(out_paths, assets_dir)):
        check_output_dir(adir)
        if overwrite or not adir.is_dir():
            continue
        old = sorted(p.name for p in adir.glob("track_*") if p.suffix.lower() in (".glb", ".usd", ".png"))
        if old:
            raise InputError(f"assets folder {adir} already holds vehicle assets ({old[0]}, ...); pass "
                             "--overwrite to replace them or give another --assets-dir")


def export_asset_paths(scene: TrafficScene, adir: str | os.PathLike) -> list[Path]:
    """Every asset file a scene's export writes into ``adir``."""
    out = []
    for track in scene.tracks:
        files = planned_asset_files(track, adir)
        out += [p for p in (files.glb, files.usd, files.texture) if p is not None]
    return out


def _assets_present(scene: TrafficScene, adir: Path) -> bool:
    return all(p.is_file() for p in export_asset_paths(scene, adir))


def _check_outputs(scene: TrafficScene, outs: list[Path], assets_dir, overwrite: bool, flatten: bool,
                   reuse: Path | None = None) -> dict[Path, list[Path]]:
    """Every check before any write; returns assets folder -> the scene files that reference it."""
    if not outs:
        raise InputError("no output scene given")
    seen = set()
    for out in outs:
        if out.suffix.lower() not in SCENE_FORMATS:
            raise InputError(f"{out}: unknown scene format {out.suffix!r}; use one of {', '.join(SCENE_FORMATS)}")
        key = out.resolve()
        if key in seen:
            raise InputError(f"{out} is given twice as an output")
        seen.add(key)
        check_output_file(out, overwrite=overwrite)
    if flatten and not any(o.suffix.lower() in USD_SUFFIXES for o in outs):
        raise InputError("--flatten applies to USD scenes only (.usd, .usda, .usdc)")
    by_dir: dict[Path, list[Path]] = {}
    for out in outs:
        if out.suffix.lower() not in NO_ASSETS:
            adir = Path(assets_dir) if assets_dir is not None else default_assets_dir(out)
            by_dir.setdefault(adir, []).append(out)
    for adir in by_dir:
        if not _is_reused(adir, reuse):
            for track in scene.tracks:
                check_asset_outputs(track, adir, overwrite)
    return by_dir


def _is_reused(adir: Path, reuse: Path | None) -> bool:
    return reuse is not None and adir.resolve() == Path(reuse).resolve()


def without_empty_tracks(scene: TrafficScene) -> TrafficScene:
    empty = [t.track_id for t in scene.tracks if len(t.frame_indices) == 0]
    if empty:  # a track without a single state has no pose to write in any format
        log.warning("skipping %d track(s) without states: %s", len(empty), ", ".join(map(str, empty)))
        scene = replace(scene, tracks=tuple(t for t in scene.tracks if len(t.frame_indices)))
    return scene


def export_scenes(scene: TrafficScene, out_paths, assets_dir: str | os.PathLike | None = None,
                  overwrite: bool = False, flatten: bool = False,
                  existing_assets: str | os.PathLike | None = None) -> list[Path]:
    """Write several scene files of one scene; each assets folder is written once, however many
    scene files share it (``scene.usd`` and ``scene.glb`` both use ``scene_assets/``). ``flatten``
    applies to the USD ones. ``existing_assets``: a folder that already holds this scene's assets
    (the one a converted capture was read from), referenced as it is where an output uses it.
    Returns every written path, each scene file after its assets and an .xosc after its road."""
    outs = with_roads(out_paths)
    scene = without_empty_tracks(scene)
    reuse = Path(existing_assets) if existing_assets is not None and _assets_present(scene, Path(existing_assets)) else None
    by_dir = _check_outputs(scene, outs, assets_dir, overwrite, flatten, reuse)
    # All or nothing: an error or interrupt midway removes what this export wrote, so the same
    # command can simply be run again (without it, finished assets made it fail with "exists").
    with undo_on_failure(outs, [d for d in by_dir if not _is_reused(d, reuse)]):
        return _write_scenes(scene, outs, by_dir, reuse, overwrite, flatten)


def _write_scenes(scene: TrafficScene, outs: list[Path], by_dir: dict[Path, list[Path]], reuse: Path | None,
                  overwrite: bool, flatten: bool) -> list[Path]:
    written: list[Path] = []
    assets_of: dict[Path, dict[int, SceneAsset]] = {}
    for adir, dir_outs in by_dir.items():
        assets: dict[int, tuple[Path, Path]] = {}
        for track in scene.tracks:
            if _is_reused(adir, reuse):
                files = planned_asset_files(track, adir)
            else:
                files = write_vehicle_asset(track, adir, overwrite=overwrite)
                written += [p for p in (files.glb, files.usd, files.texture) if p is not None]
            assets[track.track_id] = (files.glb, files.usd)
        log.info("%s %d vehicle assets in %s", "using the" if _is_reused(adir, reuse) else "wrote", len(assets), adir)
        for out in dir_outs:
            assets_of[out] = {k: SceneAsset(track_id=k, glb_path=_rel(g, out.parent), usd_path=_rel(u, out.parent))
                              for k, (g, u) in assets.items()}
    road = road_layout(scene) if any(o.suffix.lower() in (".xosc", ".xodr") for o in outs) else None
    if road is not None:
        log.info("road: %d + %d lanes of %.2f m (%s)", road.lanes_left, road.lanes_right, road.lane_width_m,
                 lane_choice(scene)["why"] if road.lane_source == "measured" else
                 f"default width: {lane_choice(scene)['why']}")
    for out in outs:
        suffix = out.suffix.lower()
        if suffix == ".xodr":
            written.append(write_xodr(road, out, overwrite=overwrite))
        elif suffix == ".txt":
            written.append(write_scene_kitti_tracking(scene, out, overwrite=overwrite))
        elif suffix in USD_SUFFIXES:
            written.append(write_usd_scene(scene, out, {k: a.usd_path for k, a in assets_of[out].items()},
                                           overwrite=overwrite, flatten=flatten))
        elif suffix == ".glb":
            written.append(write_gltf_scene(scene, out, overwrite=overwrite))
        else:
            written.append(write_xosc(scene, out, road, _rel(road_file_of(out, outs), out.parent),
                                      {k: a.glb_path for k, a in assets_of[out].items()}, overwrite=overwrite))
        log.info("wrote %s", out)
    return written


def export_scene(scene: TrafficScene, out_path: str | os.PathLike, assets_dir: str | os.PathLike | None = None,
                 overwrite: bool = False, flatten: bool = False) -> list[Path]:
    """Write the assets and the scene; return every written path (the scene file last)."""
    out = Path(out_path)
    if flatten and out.suffix.lower() in SCENE_FORMATS and out.suffix.lower() not in USD_SUFFIXES:
        raise InputError("--flatten applies to USD scenes only (.usd, .usda, .usdc)")
    return export_scenes(scene, [out], assets_dir, overwrite=overwrite, flatten=flatten)
