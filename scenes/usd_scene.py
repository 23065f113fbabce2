"""A traffic scene as one USD stage (.usd, .usda or .usdc by suffix).

Layout (``/World`` is the defaultPrim; Z up, metres; time code = frame index)::

    /World                      Xform, kind=assembly
        Ground                  Mesh: a square at z = ground_z covering every track, grey
        Sun                     DistantLight
        Camera                  Camera: 36 mm film back from the intrinsics (in tenths of a metre, as
                                UsdGeomCamera specifies); xformOp:translate + orient
                                (time samples when the camera moves)
        Vehicles                Xform, kind=group
            track_N             references the asset's defaultPrim; xformOp:translate + xformOp:orient
                                sampled at the track's frames; visibility invisible outside its life

``flatten=True`` composes the references into one layer (Blender imports that best). Texture paths
in the flattened layer are rewritten relative to the scene file so the folder stays movable.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdLux, Vt

from assets_out.axes import quat_xyzw_to_wxyz
from assets_out.metadata import asset_name
from assets_out.usd_asset import set_stage_metadata
from perceive.fsio import atomic_path, check_output_file
from perceive.geometry import quat_from_matrix
from perceive.types import TrafficScene
from scenes.scene_math import T_CV_FROM_GLCAM, camera_is_static, film_camera, scene_extent_xy, visibility_keys

USD_SUFFIXES = (".usd", ".usda", ".usdc")

USD_LENS_UNITS_PER_MM = 0.01
"""Camera focal length and apertures per millimetre: tenths of a scene unit at metersPerUnit = 1."""


@dataclass(frozen=True)
class UsdSceneConfig:
    """Options of the USD scene writer."""

    ground_margin_m: float = 30.0
    """How far the ground square reaches beyond the tracks and camera path, metres."""
    ground_rgb: tuple[float, float, float] = (0.35, 0.35, 0.36)
    """displayColor of the ground (linear RGB)."""
    clipping_range_m: tuple[float, float] = (0.1, 1000.0)
    """Camera near and far planes, metres."""
    sun_intensity: float = 3.0
    """Intensity of the distant light (USD units; tools scale it their own way)."""


def _set_pose(translate: UsdGeom.XformOp, orient: UsdGeom.XformOp, t: np.ndarray, q_xyzw: np.ndarray,
              time: Usd.TimeCode) -> None:
    translate.Set(Gf.Vec3d(*[float(v) for v in t]), time)
    orient.Set(Gf.Quatd(*quat_xyzw_to_wxyz(q_xyzw)), time)


def _pose_ops(xformable: UsdGeom.Xformable) -> tuple[UsdGeom.XformOp, UsdGeom.XformOp]:
    # translate then orient: local-to-parent = T * R, a rigid T_world_from_object. Both in double:
    # USD turns a quatf into a matrix through an angle (acos of w), which near identity loses
    # ~1e-6 rad in float; quatd keeps time-code round trips within 1e-9.
    return (xformable.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble),
            xformable.AddOrientOp(UsdGeom.XformOp.PrecisionDouble))


def _define_ground(stage: Usd.Stage, path: Sdf.Path, scene: TrafficScene, cfg: UsdSceneConfig) -> None:
    lo, hi = scene_extent_xy(scene)
    lo, hi = lo - cfg.ground_margin_m, hi + cfg.ground_margin_m
    z = float(scene.ground_z)
    ground = UsdGeom.Mesh.Define(stage, path)
    pts = [(lo[0], lo[1], z), (hi[0], lo[1], z), (hi[0], hi[1], z), (lo[0], hi[1], z)]
    ground.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in pts]))
    ground.CreateFaceVertexCountsAttr(Vt.IntArray([4]))
    ground.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 1, 2, 3]))  # counter-clockwise from above: normal +z
    ground.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(float(lo[0]), float(lo[1]), z),
                                           Gf.Vec3f(float(hi[0]), float(hi[1]), z)]))
    ground.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    ground.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*cfg.ground_rgb)]))


def _define_camera(stage: Usd.Stage, path: Sdf.Path, scene: TrafficScene, cfg: UsdSceneConfig) -> None:
    film = film_camera(scene.camera)
    cam = UsdGeom.Camera.Define(stage, path)
    cam.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    # UsdGeomCamera lengths are in tenths of a scene unit (mm only when metersPerUnit = 0.01); our
    # stages are in metres, so 1 mm is 0.01 of these units. Blender reads them that way.
    tenth = USD_LENS_UNITS_PER_MM
    cam.CreateFocalLengthAttr(film.focal_length * tenth)
    cam.CreateHorizontalApertureAttr(film.horizontal_aperture * tenth)
    cam.CreateVerticalApertureAttr(film.vertical_aperture * tenth)
    cam.CreateHorizontalApertureOffsetAttr(film.horizontal_offset * tenth)
    cam.CreateVerticalApertureOffsetAttr(film.vertical_offset * tenth)
    cam.CreateClippingRangeAttr(Gf.Vec2f(*cfg.clipping_range_m))
    translate, orient = _pose_ops(cam)
    T = np.asarray(scene.T_world_from_cam) @ T_CV_FROM_GLCAM
    if camera_is_static(scene.T_world_from_cam):
        _set_pose(translate, orient, T[0, :3, 3], quat_from_matrix(T[0, :3, :3]), Usd.TimeCode.Default())
        return
    prev = None
    for f, Ti in zip(scene.frame_indices, T):
        q = quat_from_matrix(Ti[:3, :3])
        if prev is not None and np.dot(q, prev) < 0:  # keep neighbours in one hemisphere for slerp
            q = -q
        _set_pose(translate, orient, Ti[:3, 3], q, Usd.TimeCode(float(f)))
        prev = q


def _define_vehicles(stage: Usd.Stage, parent: Sdf.Path, scene: TrafficScene, asset_usd: dict[int, str]) -> None:
    for track in scene.tracks:
        prim_path = parent.AppendChild(asset_name(track))
        xf = UsdGeom.Xform.Define(stage, prim_path)
        xf.GetPrim().GetReferences().AddReference(asset_usd[track.track_id])
        translate, orient = _pose_ops(xf)
        prev = None
        for f, t, q in zip(track.frame_indices, track.translations, track.quaternions_xyzw):
            q = np.asarray(q, dtype=np.float64)
            if prev is not None and np.dot(q, prev) < 0:  # shortest-arc interpolation between samples
                q = -q
            _set_pose(translate, orient, t, q, Usd.TimeCode(float(f)))
            prev = q
        vis = xf.CreateVisibilityAttr()
        for f, visible in visibility_keys(track.frame_indices, scene.frame_indices):
            vis.Set(UsdGeom.Tokens.inherited if visible else UsdGeom.Tokens.invisible, Usd.TimeCode(float(f)))


def populate_stage(stage: Usd.Stage, scene: TrafficScene, asset_usd: dict[int, str],
                   cfg: UsdSceneConfig = UsdSceneConfig()) -> Usd.Prim:
    """Author the scene on ``stage``; ``asset_usd`` maps track id to the asset path to reference
    (relative to the stage's root layer). Returns /World."""
    world = UsdGeom.Xform.Define(stage, "/World").GetPrim()
    Usd.ModelAPI(world).SetKind(Kind.Tokens.assembly)
    if scene.source:
        world.SetCustomDataByKey("permo:source", scene.source)
    set_stage_metadata(stage, world)
    stage.SetTimeCodesPerSecond(float(scene.fps))
    stage.SetFramesPerSecond(float(scene.fps))
    stage.SetStartTimeCode(float(scene.frame_indices[0]))
    stage.SetEndTimeCode(float(scene.frame_indices[-1]))
    _define_ground(stage, Sdf.Path("/World/Ground"), scene, cfg)
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(cfg.sun_intensity)
    sun.CreateAngleAttr(0.53)
    sun.AddRotateXYZOp().Set(Gf.Vec3f(40.0, 0.0, 30.0))  # from above and to the side, not head-on
    _define_camera(stage, Sdf.Path("/World/Camera"), scene, cfg)
    vehicles = UsdGeom.Xform.Define(stage, "/World/Vehicles").GetPrim()
    Usd.ModelAPI(vehicles).SetKind(Kind.Tokens.group)
    _define_vehicles(stage, vehicles.GetPath(), scene, asset_usd)
    return world


def _relativise_asset_paths(layer: Sdf.Layer, folder: Path) -> None:
    """Flattening anchors asset paths as absolute; make the ones under ``folder`` relative again."""
    def fix(path: Sdf.Path) -> None:
        spec = layer.GetAttributeAtPath(path) if path.IsPropertyPath() else None
        if spec is None or spec.typeName != Sdf.ValueTypeNames.Asset:
            return
        value = spec.default
        if isinstance(value, Sdf.AssetPath) and os.path.isabs(value.path):
            rel = os.path.relpath(value.path, folder)
            if not rel.startswith(".."):
                spec.default = Sdf.AssetPath("./" + rel.replace(os.sep, "/"))
    layer.Traverse(Sdf.Path.absoluteRootPath, fix)


def write_usd_scene(scene: TrafficScene, out_path: str | os.PathLike, asset_usd: dict[int, str],
                    overwrite: bool = False, flatten: bool = False, cfg: UsdSceneConfig = UsdSceneConfig()) -> Path:
    """Write the scene stage atomically; ``asset_usd`` maps track id to the asset path relative to
    the scene file's folder (the assets must already exist when ``flatten`` is set)."""
    out = check_output_file(out_path, overwrite=overwrite)
    if out.suffix.lower() not in USD_SUFFIXES:
        raise ValueError(f"not a USD suffix: {out.suffix}")
    refs = {k: (v if v.startswith(("./", "../", "/")) else "./" + v) for k, v in asset_usd.items()}
    with atomic_path(out) as tmp:
        # The temporary file sits in the final folder, so relative references resolve as they will.
        stage = Usd.Stage.CreateNew(str(tmp))
        populate_stage(stage, scene, refs, cfg)
        if flatten:
            flat = stage.Flatten()
            _relativise_asset_paths(flat, out.parent.resolve())
            flat.documentation = f"{out.name}: flattened traffic scene written by permo-capture"
            del stage
            flat.Export(str(tmp))
        else:
            stage.GetRootLayer().Save()
            del stage
    return out
