"""A vehicle as a USD asset: a Mesh with part GeomSubsets and a textured UsdPreviewSurface.

Layout (the root prim is the defaultPrim, so a scene can reference the file without a prim path)::

    /track_N                 Xform, kind=component, customData permo metadata, permo:* attributes;
                             SemanticsLabelsAPI (class: vehicle + car/van/truck/bus, vehicle_type),
                             PhysicsRigidBodyAPI, PhysicsMassAPI (kg, from class and size)
        Body                 Mesh (vehicle frame, Z up, metres, origin on the ground at the vehicle's
                             centre), primvars:st faceVarying (indexed); PhysicsCollisionAPI (convex hull)
            <part name>      GeomSubset, elementType face, familyName "part" (a partition);
                             SemanticsLabelsAPI (class: wheel/door/window/body/chassis, part: its name)
        Looks/Material       Material <- Surface (UsdPreviewSurface) <- Atlas (UsdUVTexture)
                                                                   <- StReader (UsdPrimvarReader_float2 "st")

The atlas PNG sits next to the .usd and is referenced by a relative path, so the asset folder can
be moved as a whole. UVs are flipped to USD's st convention here: st = (u, 1 - v). The labels and
physics are described in :mod:`assets_out.simready`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdShade, Vt

from assets_out.gltf_asset import UNTEXTURED_RGBA, encode_png
from assets_out.metadata import asset_metadata, asset_name
from assets_out.simready import add_vehicle_physics, label_vehicle
from core.fsio import atomic_path, check_output_file, write_bytes_atomic
from core.types import PART_NAMES, Track

PART_FAMILY = "part"
"""familyName of the per-part GeomSubsets."""


def set_stage_metadata(stage: Usd.Stage, default_prim: Usd.Prim) -> None:
    """Metres, Z up and a defaultPrim: what UsdValidation's stage checks require."""
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    stage.SetDefaultPrim(default_prim)


def define_vehicle(stage: Usd.Stage, root: Sdf.Path, track: Track, texture_asset: str | None) -> Usd.Prim:
    """Author a track's vehicle under ``root`` (an Xform) and return the root prim.

    ``texture_asset`` is the atlas path as written into the shader (relative to the layer), or None
    for an untextured grey material.
    """
    mesh = track.mesh
    meta = asset_metadata(track)
    xform = UsdGeom.Xform.Define(stage, root)
    prim = xform.GetPrim()
    Usd.ModelAPI(prim).SetKind(Kind.Tokens.component)
    prim.SetCustomDataByKey("permo:metadata", json.dumps(meta, sort_keys=True))
    prim.CreateAttribute("permo:trackId", Sdf.ValueTypeNames.Int, custom=True).Set(int(track.track_id))
    prim.CreateAttribute("permo:vehicleType", Sdf.ValueTypeNames.String, custom=True).Set(track.vehicle_type)
    prim.CreateAttribute("permo:dimensionsLWH", Sdf.ValueTypeNames.Float3, custom=True).Set(
        Gf.Vec3f(*[float(d) for d in track.dimensions_lwh]))
    prim.CreateAttribute("permo:confidence", Sdf.ValueTypeNames.Float, custom=True).Set(float(track.confidence))
    prim.CreateAttribute("permo:sourceFrames", Sdf.ValueTypeNames.IntArray, custom=True).Set(
        Vt.IntArray([int(f) for f in meta["source_frames"]]))

    body = UsdGeom.Mesh.Define(stage, root.AppendChild("Body"))
    points = np.asarray(mesh.vertices, dtype=np.float32)
    body.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
    body.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(mesh.faces), 3, dtype=np.int32)))
    body.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(mesh.faces, dtype=np.int32).reshape(-1)))
    body.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*points.min(axis=0).tolist()),
                                         Gf.Vec3f(*points.max(axis=0).tolist())]))
    # The template is a render mesh, not a subdivision cage.
    body.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    body.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    st = np.asarray(mesh.uv, dtype=np.float32).copy()
    st[:, 1] = 1.0 - st[:, 1]
    pv = UsdGeom.PrimvarsAPI(body).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.faceVarying)
    pv.Set(Vt.Vec2fArray.FromNumpy(st))
    pv.SetIndices(Vt.IntArray.FromNumpy(np.asarray(mesh.uv_faces, dtype=np.int32).reshape(-1)))

    subsets = []
    for part in np.unique(mesh.face_part):
        faces = np.flatnonzero(mesh.face_part == part).astype(np.int32)
        subsets.append(UsdGeom.Subset.CreateGeomSubset(body, PART_NAMES[int(part)], UsdGeom.Tokens.face,
                                                       Vt.IntArray.FromNumpy(faces), PART_FAMILY,
                                                       UsdGeom.Tokens.partition))
    label_vehicle(prim, subsets, track)
    add_vehicle_physics(prim, body, track)

    looks = UsdGeom.Scope.Define(stage, root.AppendChild("Looks"))
    material = UsdShade.Material.Define(stage, looks.GetPath().AppendChild("Material"))
    surface = UsdShade.Shader.Define(stage, material.GetPath().AppendChild("Surface"))
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.6)
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    if texture_asset is not None:
        reader = UsdShade.Shader.Define(stage, material.GetPath().AppendChild("StReader"))
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
        tex = UsdShade.Shader.Define(stage, material.GetPath().AppendChild("Atlas"))
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(texture_asset))
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    else:
        surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*UNTEXTURED_RGBA[:3]))
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(body.GetPrim()).Bind(material)
    return prim


def texture_file_name(track: Track) -> str:
    """File name of a track's atlas PNG, written next to its .usd."""
    return f"{asset_name(track)}_atlas.png"


def write_vehicle_usd(track: Track, path: str | os.PathLike, overwrite: bool = False) -> list[Path]:
    """Write a track's vehicle asset as USD (format by suffix) plus its atlas PNG, atomically.

    Returns the written paths (the .usd first). Refuses to replace existing files unless ``overwrite``.
    """
    out = check_output_file(path, overwrite=overwrite)
    written = []
    tex_name = None
    if track.texture is not None:
        tex_name = texture_file_name(track)
        tex_path = check_output_file(out.parent / tex_name, overwrite=overwrite)
        written.append(write_bytes_atomic(tex_path, encode_png(track.texture.atlas)))
    with atomic_path(out) as tmp:
        stage = Usd.Stage.CreateNew(str(tmp))
        root = define_vehicle(stage, Sdf.Path("/" + asset_name(track)), track,
                              None if tex_name is None else "./" + tex_name)
        set_stage_metadata(stage, root)
        stage.GetRootLayer().Save()
        del stage
    return [out, *written]
