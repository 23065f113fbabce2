"""A vehicle as glTF: one mesh with one primitive per part, written as a standalone .glb.

Per-part primitives let a user pick a door or the trunk: each primitive has its own material
(``<asset>_<part>``, all sharing the one atlas texture) because importers such as Blender merge the
primitives of a mesh and keep them apart only as material slots. Geometry is converted to glTF's
Y-up axes with :func:`assets_out.axes.zup_to_yup`; UVs need no change (both top-left, v down).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from assets_out.axes import zup_to_yup
from assets_out.gltf_builder import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, GltfBuilder
from assets_out.metadata import asset_metadata, asset_name
from core.errors import InputError
from core.fsio import check_output_file, write_bytes_atomic
from core.types import PART_NAMES, Track, VehicleMesh, VehicleTexture

UNTEXTURED_RGBA = (0.55, 0.56, 0.58, 1.0)
"""Base colour of a vehicle without a texture (neutral grey)."""


def encode_png(rgb: np.ndarray) -> bytes:
    """RGB uint8 (H, W, 3) -> PNG bytes (OpenCV's BGR handled here, at the edge)."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
    if not ok:
        raise InputError("could not encode the texture atlas as PNG")
    return buf.tobytes()


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) float32 unit area-weighted vertex normals (zero-area neighbourhoods get +z)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 * area
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    out = np.where(norm > 1e-12, n / np.maximum(norm, 1e-12), np.array([0.0, 0.0, 1.0]))
    return out.astype(np.float32)


def split_part_corners(mesh: VehicleMesh, part: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices of one part as glTF needs them: one vertex per distinct (position, uv) pair.

    Returns (vertex ids (n,) into mesh.vertices, uv ids (n,) into mesh.uv, triangles (m, 3) uint32
    indexing the n new vertices).
    """
    sel = np.flatnonzero(mesh.face_part == part)
    pairs = np.stack([mesh.faces[sel].reshape(-1), mesh.uv_faces[sel].reshape(-1)], axis=1)
    uniq, inverse = np.unique(pairs, axis=0, return_inverse=True)
    return uniq[:, 0], uniq[:, 1], inverse.reshape(-1, 3).astype(np.uint32)


def add_vehicle_mesh(builder: GltfBuilder, mesh: VehicleMesh, texture: VehicleTexture | None, name: str) -> int:
    """Add a vehicle mesh (vehicle frame, converted to Y up) with per-part primitives; return its index."""
    if texture is not None:
        tex = builder.add_texture(builder.add_image_png(encode_png(texture.atlas), name=f"{name}_atlas"))
        pbr = {"baseColorTexture": {"index": tex, "texCoord": 0}, "metallicFactor": 0.0, "roughnessFactor": 0.6}
    else:
        pbr = {"baseColorFactor": list(UNTEXTURED_RGBA), "metallicFactor": 0.0, "roughnessFactor": 0.6}
    normals = vertex_normals(mesh.vertices, mesh.faces)
    positions = zup_to_yup(mesh.vertices).astype(np.float32)
    normals_yup = zup_to_yup(normals).astype(np.float32)
    primitives = []
    for part in np.unique(mesh.face_part):
        part = int(part)
        vid, uid, tris = split_part_corners(mesh, part)
        mat = builder.add_material({"name": f"{name}_{PART_NAMES[part]}", "pbrMetallicRoughness": pbr,
                                    "extras": {"part": PART_NAMES[part]}})
        attrs = {"POSITION": builder.add_accessor(positions[vid], ARRAY_BUFFER, minmax=True),
                 "NORMAL": builder.add_accessor(normals_yup[vid], ARRAY_BUFFER),
                 "TEXCOORD_0": builder.add_accessor(np.asarray(mesh.uv[uid], dtype=np.float32), ARRAY_BUFFER)}
        primitives.append({"attributes": attrs, "indices": builder.add_accessor(tris.reshape(-1), ELEMENT_ARRAY_BUFFER),
                           "material": mat, "mode": 4,
                           "extras": {"part": PART_NAMES[part], "part_index": part}})
    return builder.add_mesh({"name": name, "primitives": primitives,
                             "extras": {"parts": [p["extras"]["part"] for p in primitives]}})


def vehicle_glb_bytes(track: Track) -> bytes:
    """A standalone .glb of a track's vehicle: one node at the origin (vehicle frame), metadata in extras."""
    name = asset_name(track)
    meta = asset_metadata(track)
    b = GltfBuilder(asset_extras={"permo": meta})
    mesh = add_vehicle_mesh(b, track.mesh, track.texture, name)
    node = b.add_node({"name": name, "mesh": mesh, "extras": {"permo": meta}})
    b.add_scene([node], name=name)
    return b.to_glb()


def write_vehicle_glb(track: Track, path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write a track's vehicle asset as .glb, atomically; refuses to replace a file unless ``overwrite``."""
    out = check_output_file(path, overwrite=overwrite)
    return write_bytes_atomic(out, vehicle_glb_bytes(track))
