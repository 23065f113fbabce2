"""A traffic scene as one USD stage (.usd, .usda or .usdc by suffix).

Layout (``/World`` is the defaultPrim; Z up, metres; time code = frame index)::

    /World                      Xform, kind=assembly
        Ground                  Mesh: a square at z = ground_z covering every track, grey; a collider
        PhysicsScene            gravity -Z, 9.81 m/s2
        Sun                     DistantLight
        Camera                  Camera: 36 mm film back from the intrinsics (in tenths of a metre, as
                                UsdGeomCamera specifies); xformOp:translate + orient
                                (time samples when the camera moves)
        Vehicles                Xform, kind=group
            track_N             references the asset's defaultPrim; xformOp:translate + xformOp:orient
                                sampled at the track's frames; visibility invisible outside its life;
                                physics:kinematicEnabled (the trajectory moves the rigid body)

``flatten=True`` composes the references into one layer (Blender imports that best). Texture paths
in the flattened layer are rewritten relative to the scene file so the folder stays movable.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt

from assets_out.axes import quat_xyzw_to_wxyz
from assets_out.metadata import asset_name, own_vehicle_class
from assets_out.simready import define_physics_scene, make_kinematic
from assets_out.usd_asset import set_stage_metadata
from core.errors import InputError
from core.fsio import atomic_path, check_output_file
from core.geometry import make_T, matrix_from_quat, quat_from_matrix
from core.types import (
    PART_NAMES,
    VEHICLE_TEMPLATES,
    CameraIntrinsics,
    Track,
    TrafficScene,
    VehicleMesh,
    VehicleTexture,
)
from scenes.scene_math import T_CV_FROM_GLCAM, camera_is_static, film_camera, scene_extent_xy, visibility_keys

USD_SUFFIXES = (".usd", ".usda", ".usdc")

INTRINSICS_KEY = "permo:intrinsics"
"""customData key of /World/Camera: JSON of the pixel intrinsics (fx, fy, cx, cy, width, height, dist)."""
FRAMES_ATTR = "permo:frameIndices"
"""Int array attribute of /World: the scene's frame indices."""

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
    # The film back keeps only ratios; the pixel intrinsics let a reader rebuild the capture.
    c = scene.camera
    cam.GetPrim().SetCustomDataByKey(INTRINSICS_KEY, json.dumps(
        {"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "width": c.width, "height": c.height,
         "dist": list(c.dist) if c.dist else None}))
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
        make_kinematic(xf.GetPrim())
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
    world.CreateAttribute(FRAMES_ATTR, Sdf.ValueTypeNames.IntArray, custom=True).Set(
        Vt.IntArray([int(f) for f in scene.frame_indices]))
    set_stage_metadata(stage, world)
    stage.SetTimeCodesPerSecond(float(scene.fps))
    stage.SetFramesPerSecond(float(scene.fps))
    stage.SetStartTimeCode(float(scene.frame_indices[0]))
    stage.SetEndTimeCode(float(scene.frame_indices[-1]))
    _define_ground(stage, Sdf.Path("/World/Ground"), scene, cfg)
    define_physics_scene(stage, Sdf.Path("/World/PhysicsScene"), stage.GetPrimAtPath("/World/Ground"))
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


# --------------------------------------------------------------------------------------------
# Reading a scene back (``permo scene convert``)
# --------------------------------------------------------------------------------------------


def read_vehicle_mesh(body: Usd.Prim) -> VehicleMesh:
    """The VehicleMesh of a vehicle's ``Body`` (what :func:`assets_out.usd_asset.define_vehicle` wrote)."""
    mesh = UsdGeom.Mesh(body)
    vertices = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float32)
    faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int32).reshape(-1, 3)
    face_part = np.zeros(len(faces), np.int16)
    for subset in UsdGeom.Subset.GetGeomSubsets(mesh, UsdGeom.Tokens.face, "part"):
        name = subset.GetPrim().GetName()
        if name in PART_NAMES:
            face_part[np.asarray(subset.GetIndicesAttr().Get(), dtype=np.int64)] = PART_NAMES.index(name)
    pv = UsdGeom.PrimvarsAPI(body).GetPrimvar("st")
    st = np.asarray(pv.Get(), dtype=np.float32).reshape(-1, 2).copy()
    st[:, 1] = 1.0 - st[:, 1]  # USD st -> our atlas uv (v down)
    idx = pv.GetIndices() if pv.IsIndexed() else np.arange(3 * len(faces))
    return VehicleMesh(vertices=vertices, faces=faces, face_part=face_part, uv=st,
                       uv_faces=np.asarray(idx, dtype=np.int32).reshape(-1, 3))


def vehicle_atlas_path(root: Usd.Prim) -> Path | None:
    """Resolved path of a vehicle's atlas PNG (its ``Looks/Material/Atlas`` shader), None if untextured."""
    shader = root.GetPrimAtPath("Looks/Material/Atlas")
    if not shader.IsValid():
        return None
    value = UsdShade.Shader(shader).GetInput("file").Get()
    if value is None:
        return None
    resolved = value.resolvedPath or value.path
    return Path(resolved) if resolved else None


def _samples(attr: Usd.Attribute) -> list[tuple[float, object]]:
    times = attr.GetTimeSamples()
    if times:
        return [(t, attr.Get(t)) for t in times]
    return [(None, attr.Get())]


def _quat_xyzw(q) -> np.ndarray:
    im = q.GetImaginary()
    return np.array([im[0], im[1], im[2], q.GetReal()], dtype=np.float64)


def open_stage(path: str | os.PathLike, what: str = "USD file") -> Usd.Stage:
    """An existing USD file opened with usd-core; InputError (one line, not usd-core's C++ error text)
    for one it cannot read."""
    from pxr import Tf

    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException:
        stage = None
    if stage is None:
        raise InputError(f"{what} {path} cannot be read as USD (not a USD file, or damaged)")
    return stage


def read_usd_scene(path: str | os.PathLike,
                   load_texture: Callable[[Path], VehicleTexture | None] | None = None) -> TrafficScene:
    """The TrafficScene of a USD scene written by :func:`write_usd_scene` (referencing or flattened).

    Poses come from the time samples (double precision, so they are the written ones); type, shape
    coefficients, class, dimensions, confidence, motion model (``'moving'`` where an older file has none) and
    observed frames from each vehicle's ``permo:metadata``;
    the mesh from its ``Body``. ``load_texture(atlas_png)`` turns an atlas path into the vehicle's
    texture (None: untextured scene). Raises InputError for a stage this project did not write.
    """
    p = Path(path)
    stage = open_stage(p, "scene")
    world = stage.GetPrimAtPath("/World")
    cam_prim = stage.GetPrimAtPath("/World/Camera")
    frames_attr = world.GetAttribute(FRAMES_ATTR) if world.IsValid() else None
    intr = cam_prim.GetCustomDataByKey(INTRINSICS_KEY) if cam_prim.IsValid() else None
    if not frames_attr or not frames_attr.IsValid() or intr is None:
        raise InputError(f"{p}: not a traffic scene with capture data written by permo-capture "
                         "(no /World/Camera intrinsics or frame indices); convert its .permo.json instead")
    frames = np.asarray(frames_attr.Get(), dtype=np.int64)
    fps = float(stage.GetTimeCodesPerSecond())
    c = json.loads(intr)
    cam = CameraIntrinsics(fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"], width=c["width"], height=c["height"],
                           dist=tuple(c["dist"]) if c.get("dist") else None)

    def pose_at(prim: Usd.Prim) -> dict:
        tr = _samples(prim.GetAttribute("xformOp:translate"))
        ori = dict(_samples(prim.GetAttribute("xformOp:orient")))
        return {t: make_T(matrix_from_quat(_quat_xyzw(ori[t])), np.asarray(v, dtype=np.float64)) for t, v in tr}

    cam_poses = pose_at(cam_prim)
    if None in cam_poses:
        T_cam = np.repeat(cam_poses[None][None], len(frames), axis=0)
    else:
        T_cam = np.stack([cam_poses[float(f)] for f in frames])
    T_cam = T_cam @ T_CV_FROM_GLCAM
    ground = stage.GetPrimAtPath("/World/Ground")
    ground_z = float(np.asarray(UsdGeom.Mesh(ground).GetPointsAttr().Get())[0, 2]) if ground.IsValid() else 0.0
    tracks = []
    vehicles = stage.GetPrimAtPath("/World/Vehicles")
    for prim in (vehicles.GetChildren() if vehicles.IsValid() else []):
        meta = prim.GetCustomDataByKey("permo:metadata")
        if meta is None:
            continue
        meta = json.loads(meta)
        tr = _samples(prim.GetAttribute("xformOp:translate"))
        ori = dict(_samples(prim.GetAttribute("xformOp:orient")))
        f_idx = np.asarray([round(t) for t, _ in tr], dtype=np.int64)
        atlas = vehicle_atlas_path(prim)
        template = meta.get("template", "car")  # assets written before the heavy templates: cars
        if template not in VEHICLE_TEMPLATES:
            raise InputError(f"{prim.GetPath()}: unknown template {template!r}; expected one of "
                             f"{', '.join(VEHICLE_TEMPLATES)}")
        tracks.append(Track(
            track_id=int(meta["track_id"]), frame_indices=f_idx, times_s=f_idx / fps,
            translations=np.asarray([v for _, v in tr], dtype=np.float64).reshape(-1, 3),
            quaternions_xyzw=np.stack([_quat_xyzw(ori[t]) for t, _ in tr]),
            observed=np.isin(f_idx, np.asarray(meta["source_frames"], dtype=np.int64)),
            vehicle_type=meta["vehicle_type"],
            vehicle_class=own_vehicle_class(meta["vehicle_type"], meta.get("vehicle_class")), shape_coeffs=np.asarray(meta["shape_coeffs"], np.float32),
            dimensions_lwh=np.asarray(meta["dimensions_lwh_m"], np.float32),
            mesh=read_vehicle_mesh(prim.GetPrimAtPath("Body")),
            texture=load_texture(atlas) if (atlas is not None and load_texture is not None) else None,
            confidence=float(meta["confidence"]), motion=meta.get("motion", "moving"), template=template))
    source = world.GetCustomDataByKey("permo:source") or ""
    return TrafficScene(fps=fps, frame_indices=frames, camera=cam, T_world_from_cam=T_cam,
                        tracks=tuple(sorted(tracks, key=lambda t: t.track_id)), ground_z=ground_z, source=source)
