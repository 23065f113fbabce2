"""``scene.permo.json``: a capture as one small machine-readable file, to convert or edit later.

``permo-capture`` writes it beside its first ``--out`` (``scene.usd`` -> ``scene.permo.json``);
``permo scene convert scene.permo.json --out OTHER`` writes any scene format from it without
running perception again. Format (``"format": "permo-capture/1"``; all lengths metres, angles as
unit quaternions; world frame Z up, on the ground below the first camera centre)::

    {
      "format": "permo-capture/1",
      "fps": 10.0,                       # frames per second of the source; time code = frame index
      "source": "clip.mp4",              # human-readable input description
      "ground_z": 0.0,                   # ground plane height in the world frame
      "camera": {
        "intrinsics": {"fx", "fy", "cx", "cy", "width", "height", "dist"},   # pixels; dist: OpenCV or null
        "frames": [0, 1, ...],           # (N,) frame indices of the capture, increasing
        "T_world_from_cam": [[16 numbers], ...]   # (N,) row-major 4x4, OpenCV camera (x right, y down, z forward)
      },
      "lanes": {                         # the lanes seen in the video (core.types.LaneEstimate), or null
        "width_m": 3.6,                  # lane width, 2.0-5.5
        "line_offsets_m": [...],         # (L,) lane lines' lateral offsets, left of the camera, increasing
        "line_support": [...],           # (L,) share of the examined road rows each line was found on
        "camera_lane_m": [t_right, t_left], "lanes_left": 1, "lanes_right": 0,
        "frames": 20, "frames_with_lines": 18, "confidence": 0.8
      },                                 # absent in older files: read as null
      "tracks": [{
        "track_id": 1,
        "type": "sedan",                 # one of core.types.VEHICLE_TYPES
        "class": "car",                  # one of core.types.VEHICLE_CLASSES (absent in older files:
                                         # the body type's class)
        "dimensions_lwh": [l, w, h],
        "shape_coeffs": [...],           # PCA coefficients of the vehicle model, in standard deviations
        "confidence": 0.8,
        "motion": "moving",              # core.types.MOTION_MODELS: "static" (one world pose) or "moving";
                                         # files written before it existed read as "moving"
        "assets": {                      # relative to this file's folder; null where not written
          "usd": "scene_assets/track_1.usd", "glb": "scene_assets/track_1.glb",
          "atlas": "scene_assets/track_1_atlas.png",                  # RGB texture atlas
          "atlas_confidence": "scene_assets/track_1_atlas.confidence.png",  # 8-bit, confidence * 255
          "atlas_source": "scene_assets/track_1_atlas.source.png"           # uint8 texel stage
        },
        "frames": [...],                 # (K,) frame indices with a state
        "times_s": [...],                # (K,) seconds
        "observed": [...],               # (K,) true where a detection was associated
        "translations": [[x, y, z], ...],            # (K,) vehicle origin in the world
        "quaternions_xyzw": [[x, y, z, w], ...]      # (K,) rotation world <- vehicle
      }]
    }

Numbers are written with Python's shortest round-trip repr, so poses survive a read-write cycle
exactly. The mesh is read back from the asset's .usd (exact topology, parts and UVs); where that is
missing it is rebuilt from the shape coefficients with the shipped vehicle model.
:func:`read_scene_file` also takes a USD scene written by this project (it carries the same data).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from assets_out.metadata import own_vehicle_class, vehicle_class
from assets_out.vehicle_asset import planned_asset_files
from core.errors import InputError
from core.fsio import check_output_file, write_bytes_atomic, write_text_atomic
from core.types import MOTION_MODELS, CameraIntrinsics, LaneEstimate, Track, TrafficScene, VehicleTexture

FORMAT = "permo-capture/1"
SUFFIX = ".permo.json"


def is_capture_file(path: str | os.PathLike) -> bool:
    return str(path).lower().endswith(SUFFIX)


def capture_assets_dir(path: str | os.PathLike) -> Path:
    """``scene_assets/`` beside ``scene.permo.json`` (the folder ``scene.usd`` would use too)."""
    p = Path(path)
    return p.parent / f"{p.name[:-len(SUFFIX)] if is_capture_file(p) else p.stem}_assets"


def companion_paths(atlas: Path) -> tuple[Path, Path]:
    """(confidence PNG, source PNG) written next to an atlas PNG."""
    stem = atlas.name[:-len(atlas.suffix)] if atlas.suffix else atlas.name
    return atlas.with_name(f"{stem}.confidence.png"), atlas.with_name(f"{stem}.source.png")


def _png(img: np.ndarray) -> bytes:
    import cv2

    a = np.asarray(img)
    ok, buf = cv2.imencode(".png", a[..., ::-1] if a.ndim == 3 else a)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _read_png(path: Path, grey: bool) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{path}: cannot read this image")
    return img if grey else np.ascontiguousarray(img[..., ::-1])


def load_texture(atlas: Path) -> VehicleTexture | None:
    """A vehicle's texture from its atlas PNG and the confidence/source maps beside it (without
    them, every texel counts as observed once: the atlas alone is all a converted scene needs)."""
    atlas = Path(atlas)
    if not atlas.is_file():
        return None
    rgb = _read_png(atlas, grey=False)
    conf_p, src_p = companion_paths(atlas)
    conf = (_read_png(conf_p, True).astype(np.float32) / 255.0 if conf_p.is_file()
            else np.ones(rgb.shape[:2], np.float32))
    src = _read_png(src_p, True) if src_p.is_file() else np.ones(rgb.shape[:2], np.uint8)
    return VehicleTexture(atlas=rgb, confidence=conf, source=src)


def _rel(path: Path, start: Path) -> str:
    return Path(os.path.relpath(Path(path).resolve(), start.resolve())).as_posix()


def _floats(a) -> list:
    return np.asarray(a, dtype=np.float64).tolist()


def capture_dict(scene: TrafficScene, folder: Path, assets_dir: Path | None, source_check: dict | None = None) -> dict:
    """The JSON object of a scene; asset paths (of ``assets_dir``, if given) relative to ``folder``;
    ``source_check``: what tells its source video from another (:func:`core.frames.source_signature`)."""
    c = scene.camera
    tracks = []
    for t in scene.tracks:
        assets = None
        if assets_dir is not None:
            files = planned_asset_files(t, assets_dir)
            assets = {"usd": _rel(files.usd, folder), "glb": _rel(files.glb, folder),
                      "atlas": None, "atlas_confidence": None, "atlas_source": None}
            if files.texture is not None:
                conf_p, src_p = companion_paths(files.texture)
                assets.update(atlas=_rel(files.texture, folder), atlas_confidence=_rel(conf_p, folder),
                              atlas_source=_rel(src_p, folder))
        tracks.append({
            "track_id": int(t.track_id), "type": t.vehicle_type, "class": vehicle_class(t),
            "dimensions_lwh": _floats(t.dimensions_lwh), "shape_coeffs": _floats(t.shape_coeffs),
            "confidence": float(t.confidence), "motion": t.motion, "assets": assets,
            "frames": [int(f) for f in t.frame_indices], "times_s": _floats(t.times_s),
            "observed": [bool(o) for o in t.observed], "translations": _floats(t.translations),
            "quaternions_xyzw": _floats(t.quaternions_xyzw)})
    return {
        "format": FORMAT, "fps": float(scene.fps), "source": source_for_file(scene.source, folder), "ground_z": float(scene.ground_z),
        "camera": {"intrinsics": {"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "width": c.width,
                                  "height": c.height, "dist": list(c.dist) if c.dist else None},
                   "frames": [int(f) for f in scene.frame_indices],
                   "T_world_from_cam": np.asarray(scene.T_world_from_cam, np.float64).reshape(-1, 16).tolist()},
        "lanes": lanes_dict(scene.lanes), "tracks": tracks, **({"source_check": source_check} if source_check else {})}


def lanes_dict(est: LaneEstimate | None) -> dict | None:
    """The capture file's ``lanes`` object of a lane estimate (None: null)."""
    if est is None:
        return None
    return {"width_m": float(est.width_m), "line_offsets_m": _floats(est.line_offsets_m),
            "line_support": _floats(est.line_support), "camera_lane_m": [float(v) for v in est.camera_lane_m],
            "lanes_left": int(est.lanes_left), "lanes_right": int(est.lanes_right), "frames": int(est.frames),
            "frames_with_lines": int(est.frames_with_lines), "confidence": float(est.confidence)}


def lanes_from_dict(ld: dict | None) -> LaneEstimate | None:
    """The lane estimate of a (checked) ``lanes`` object."""
    if ld is None:
        return None
    return LaneEstimate(width_m=float(ld["width_m"]), line_offsets_m=np.asarray(ld["line_offsets_m"], np.float64),
                        line_support=np.asarray(ld["line_support"], np.float64),
                        camera_lane_m=tuple(float(v) for v in ld["camera_lane_m"]), lanes_left=int(ld["lanes_left"]),
                        lanes_right=int(ld["lanes_right"]), frames=int(ld["frames"]),
                        frames_with_lines=int(ld["frames_with_lines"]), confidence=float(ld["confidence"]))


def write_capture_file(path: str | os.PathLike, scene: TrafficScene, assets_dir: str | os.PathLike | None = None,
                       overwrite: bool = False, write_assets: bool = False, source_check: dict | None = None) -> list[Path]:
    """Write ``scene`` as a capture file; return the written paths (the JSON last).

    ``assets_dir`` holds the vehicles' assets (``track_N.usd/.glb/_atlas.png``) the file points at;
    with ``write_assets`` they are written there now (otherwise they must have been written by
    :func:`scenes.export.export_scenes`). The texture confidence/source maps are always written
    beside the atlas (no scene format carries them). No assets_dir: poses and shapes only.
    """
    from assets_out.vehicle_asset import check_asset_outputs, write_vehicle_asset
    from scenes.export import without_empty_tracks

    out = check_output_file(path, overwrite=overwrite)
    scene = without_empty_tracks(scene)
    adir = None if assets_dir is None else Path(assets_dir)
    planned = []
    if adir is not None:
        for t in scene.tracks:
            files = check_asset_outputs(t, adir, overwrite) if write_assets else planned_asset_files(t, adir)
            maps = []
            if files.texture is not None:
                for p in companion_paths(files.texture):
                    # Referenced assets that are already there keep the maps written with them.
                    if write_assets or overwrite or not p.exists():
                        maps.append(check_output_file(p, overwrite=overwrite))
            planned.append((t, maps))
    written = []
    for t, maps in planned:
        if write_assets:
            f = write_vehicle_asset(t, adir, overwrite=overwrite)
            written += [p for p in (f.glb, f.usd, f.texture) if p is not None]
        for p in maps:
            if p.name.endswith(".confidence.png"):
                img = np.clip(np.ceil(np.asarray(t.texture.confidence) * 255.0), 0, 255).astype(np.uint8)
            else:
                img = np.asarray(t.texture.source, np.uint8)
            written.append(write_bytes_atomic(p, _png(img)))
    written.append(write_text_atomic(out, json.dumps(capture_dict(scene, out.parent, adir, source_check)) + "\n"))
    return written


def _mesh_from_shape(shape: np.ndarray):
    from perceive.vehicle_model import load_default_model

    model = load_default_model()
    n = len(model.basis.stds)
    if len(shape) not in (0, n):
        raise InputError(f"a track has {len(shape)} shape coefficients but the vehicle model has {n}, "
                         "and its asset .usd is missing")
    return model.mesh(shape if len(shape) else None)


def source_from_file(source: str, folder: Path) -> str:
    """The source video a capture file names, relative to the file's folder (as written by
    :func:`capture_dict`), as a path that works from the current folder; other text unchanged."""
    if source and not Path(source).is_absolute() and (folder / source).exists():
        return str(folder / source)
    return source


def source_for_file(source: str, folder: Path) -> str:
    """``source`` as a capture file in ``folder`` stores it: an existing path relative to that folder
    (so the file, moved with its video or read from another folder, still finds it)."""
    if source and Path(source).exists():
        return _rel(Path(source), folder)
    return source


def read_asset_mesh(path: Path, where: str):
    """The Body mesh of a vehicle asset .usd this project wrote; InputError for a file usd-core cannot
    open or one that is no vehicle asset (a scene, another program's USD)."""
    from scenes.usd_scene import open_stage, read_vehicle_mesh

    stage = open_stage(path, where)
    prim = stage.GetDefaultPrim()
    body = prim.GetChild("Body") if prim and prim.IsValid() else None
    if body is None or not body.IsValid():
        raise InputError(f"{where} {path} is not a vehicle asset written by permo (no default prim with a Body)")
    return read_vehicle_mesh(body)


def scene_from_dict(d: dict, folder: Path, where: str = "capture file") -> TrafficScene:
    """The TrafficScene of a capture file's JSON object (asset paths relative to ``folder``)."""
    from scenes.capture_file_check import check_capture_dict

    check_capture_dict(d, where, FORMAT)
    try:
        cam_d, ci = d["camera"], d["camera"]["intrinsics"]
        cam = CameraIntrinsics(fx=ci["fx"], fy=ci["fy"], cx=ci["cx"], cy=ci["cy"], width=ci["width"],
                               height=ci["height"], dist=tuple(ci["dist"]) if ci.get("dist") else None)
        tracks = []
        for td in d["tracks"]:
            assets = td.get("assets") or {}
            mesh = texture = None
            if assets.get("usd") and (folder / assets["usd"]).is_file():
                mesh = read_asset_mesh(folder / assets["usd"], f"{where}: track {td['track_id']} asset")
            shape = np.asarray(td["shape_coeffs"], np.float32)
            if mesh is None:
                mesh = _mesh_from_shape(shape)
            if assets.get("atlas"):
                texture = load_texture(folder / assets["atlas"])
            k = len(td["frames"])
            motion = td.get("motion", "moving")
            if motion not in MOTION_MODELS:
                raise InputError(f"{where}: track {td.get('track_id')} has motion {motion!r}; expected one of "
                                 f"{', '.join(MOTION_MODELS)}")
            tracks.append(Track(
                track_id=int(td["track_id"]), frame_indices=np.asarray(td["frames"], np.int64).reshape(k),
                times_s=np.asarray(td["times_s"], np.float64).reshape(k),
                translations=np.asarray(td["translations"], np.float64).reshape(k, 3),
                quaternions_xyzw=np.asarray(td["quaternions_xyzw"], np.float64).reshape(k, 4),
                observed=np.asarray(td["observed"], bool).reshape(k), vehicle_type=td["type"],
                vehicle_class=own_vehicle_class(td["type"], td.get("class")),
                shape_coeffs=shape, dimensions_lwh=np.asarray(td["dimensions_lwh"], np.float32),
                mesh=mesh, texture=texture, confidence=float(td["confidence"]), motion=motion))
        frames = np.asarray(cam_d["frames"], np.int64)
        return TrafficScene(fps=float(d["fps"]), frame_indices=frames, camera=cam,
                            T_world_from_cam=np.asarray(cam_d["T_world_from_cam"], np.float64).reshape(len(frames), 4, 4),
                            tracks=tuple(tracks), ground_z=float(d.get("ground_z", 0.0)),
                            source=source_from_file(d.get("source", ""), folder), lanes=lanes_from_dict(d.get("lanes")))
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"{where}: malformed capture file ({type(e).__name__}: {e})") from None


def read_capture_file(path: str | os.PathLike) -> TrafficScene:
    """The TrafficScene of a ``.permo.json`` file, read through the bounded JSON reader of
    :mod:`core.validate` and checked field by field (:mod:`scenes.capture_file_check`)."""
    from core.validate import load_json_text, read_bounded_text

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    d = load_json_text(read_bounded_text(p, "capture file"), f"capture file {p}")
    if not isinstance(d, dict):
        raise InputError(f"{p}: not a capture file (no JSON object)")
    return scene_from_dict(d, p.parent, str(p))


def read_source_check(path: str | os.PathLike) -> dict | None:
    """The ``source_check`` of a capture file (checked with the rest of the file), None where it has
    none (a USD scene, or a file written before it existed)."""
    from core.validate import load_json_text, read_bounded_text

    p = Path(path)
    if p.suffix.lower() != ".json":
        return None
    d = load_json_text(read_bounded_text(p, "capture file"), f"capture file {p}")
    if not isinstance(d, dict):
        return None
    from scenes.capture_file_check import check_source_check

    check_source_check(d.get("source_check"), str(p))
    return d.get("source_check")


def source_assets_dir(path: str | os.PathLike) -> Path | None:
    """The folder holding the assets a capture file or USD scene points at (None if it names none)."""
    p = Path(path)
    if is_capture_file(p) or p.suffix.lower() == ".json":
        try:
            tracks = json.loads(p.read_text()).get("tracks", [])
        except (OSError, ValueError, AttributeError):
            return None
        for t in tracks:
            if (t.get("assets") or {}).get("usd"):
                return (p.parent / t["assets"]["usd"]).parent
        return None
    from scenes.export import default_assets_dir
    from scenes.usd_scene import open_stage

    stage = open_stage(p, "scene")
    vehicles = stage.GetPrimAtPath("/World/Vehicles") if stage else None
    for prim in (vehicles.GetChildren() if vehicles else []):
        refs = prim.GetMetadata("references")
        items = list(refs.prependedItems) + list(refs.explicitItems) if refs is not None else []
        if items and items[0].assetPath:
            return (p.parent / items[0].assetPath).parent
    return default_assets_dir(p)


def read_scene_file(path: str | os.PathLike) -> TrafficScene:
    """A capture file (``.permo.json``/``.json``) or a USD scene written by this project."""
    from scenes.usd_scene import USD_SUFFIXES

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    if p.suffix.lower() in USD_SUFFIXES:
        from scenes.capture_file_check import check_scene
        from scenes.usd_scene import read_usd_scene

        try:
            scene = read_usd_scene(p, load_texture)
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise InputError(f"{p}: malformed permo USD scene ({type(e).__name__}: {e})") from None
        check_scene(scene, str(p))
        return scene
    if p.suffix.lower() == ".json":
        return read_capture_file(p)
    raise InputError(f"{p}: give a {SUFFIX} capture file or a .usd/.usda/.usdc scene written by permo-capture")
