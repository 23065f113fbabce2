"""A traffic scene as one glTF binary (.glb) with animation.

Nodes: ``World`` (identity) with children ``Ground``, ``Camera`` and ``Vehicles``; ``Vehicles`` has
one child node per track (``track_N``) carrying that vehicle's mesh (per-part primitives, see
:mod:`assets_out.gltf_asset`) and its metadata in ``extras.permo``. One animation ``capture`` has,
per vehicle, LINEAR ``translation`` and ``rotation`` channels sampled at the track's frames
(time = frame index / fps, as in the USD scene) and a STEP ``scale`` channel that is 0 outside the
track's life (glTF core has no visibility; scale 0 is the portable way to hide a node). A moving
camera gets translation and rotation channels at every scene frame.

Everything is converted from our Z-up world to glTF's Y-up by :mod:`assets_out.axes`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from assets_out.axes import camera_quat_zup_to_yup, quat_zup_to_yup, zup_to_yup
from assets_out.gltf_asset import add_vehicle_mesh
from assets_out.gltf_builder import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, GltfBuilder
from assets_out.metadata import asset_metadata, asset_name
from core.fsio import check_output_file, write_bytes_atomic
from core.geometry import quat_from_matrix
from core.types import TrafficScene
from scenes.scene_math import T_CV_FROM_GLCAM, camera_is_static, scene_extent_xy, time_s, visibility_keys

ANIMATION_NAME = "capture"


@dataclass(frozen=True)
class GltfSceneConfig:
    """Options of the glTF scene writer."""

    ground_margin_m: float = 30.0
    """How far the ground square reaches beyond the tracks and camera path, metres."""
    ground_rgba: tuple[float, float, float, float] = (0.35, 0.35, 0.36, 1.0)
    """Base colour of the ground."""
    znear_m: float = 0.1
    """Camera near plane, metres."""
    zfar_m: float = 1000.0
    """Camera far plane, metres."""


def _hemisphere_continuous(q: np.ndarray) -> np.ndarray:
    """Flip quaternion signs so neighbours have a positive dot product (shortest-arc LINEAR slerp)."""
    q = np.array(q, dtype=np.float64)
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q


def _ground_mesh(b: GltfBuilder, scene: TrafficScene, cfg: GltfSceneConfig) -> int:
    lo, hi = scene_extent_xy(scene)
    lo, hi = lo - cfg.ground_margin_m, hi + cfg.ground_margin_m
    z = float(scene.ground_z)
    pts = np.array([(lo[0], lo[1], z), (hi[0], lo[1], z), (hi[0], hi[1], z), (lo[0], hi[1], z)])
    pos = zup_to_yup(pts).astype(np.float32)
    nrm = np.tile(zup_to_yup(np.array([0.0, 0.0, 1.0])), (4, 1)).astype(np.float32)
    mat = b.add_material({"name": "ground", "pbrMetallicRoughness": {
        "baseColorFactor": list(cfg.ground_rgba), "metallicFactor": 0.0, "roughnessFactor": 0.9}})
    idx = np.array([0, 1, 2, 0, 2, 3], dtype=np.uint32)  # counter-clockwise seen from above
    return b.add_mesh({"name": "ground", "primitives": [{
        "attributes": {"POSITION": b.add_accessor(pos, ARRAY_BUFFER, minmax=True),
                       "NORMAL": b.add_accessor(nrm, ARRAY_BUFFER)},
        "indices": b.add_accessor(idx, ELEMENT_ARRAY_BUFFER), "material": mat, "mode": 4}]})


def _trs(t_zup: np.ndarray, q_zup: np.ndarray) -> dict:
    return {"translation": [float(v) for v in zup_to_yup(t_zup)],
            "rotation": [float(v) for v in quat_zup_to_yup(q_zup)]}


def scene_glb_bytes(scene: TrafficScene, cfg: GltfSceneConfig = GltfSceneConfig()) -> bytes:
    """The whole scene as GLB bytes (see the module docstring for the node layout)."""
    b = GltfBuilder(asset_extras={"permo": {"fps": float(scene.fps), "source": scene.source,
                                            "frame_range": [int(scene.frame_indices[0]), int(scene.frame_indices[-1])]}})
    world = b.add_node({"name": "World"})
    b.add_node({"name": "Ground", "mesh": _ground_mesh(b, scene, cfg)}, parent=world)

    cam = scene.camera
    camera = b.add_camera({"name": "Camera", "type": "perspective", "perspective": {
        "yfov": float(2.0 * np.arctan(cam.height / (2.0 * cam.fy))), "aspectRatio": cam.width / cam.height,
        "znear": cfg.znear_m, "zfar": cfg.zfar_m}})
    T_gl = np.asarray(scene.T_world_from_cam) @ T_CV_FROM_GLCAM
    q_cam = camera_quat_zup_to_yup(np.array([quat_from_matrix(T[:3, :3]) for T in T_gl]))  # Y-up already
    cam_node = b.add_node({"name": "Camera", "camera": camera,
                           "translation": [float(v) for v in zup_to_yup(T_gl[0, :3, 3])],
                           "rotation": [float(v) for v in q_cam[0]]}, parent=world)

    vehicles = b.add_node({"name": "Vehicles"}, parent=world)
    channels = []
    if not camera_is_static(scene.T_world_from_cam):
        times = time_s(scene.frame_indices, scene.fps)
        channels += [(cam_node, "translation", times, zup_to_yup(T_gl[:, :3, 3]), "LINEAR"),
                     (cam_node, "rotation", times, q_cam, "LINEAR")]
    for track in scene.tracks:
        name = asset_name(track)
        q = _hemisphere_continuous(track.quaternions_xyzw)
        node = b.add_node({"name": name, "mesh": add_vehicle_mesh(b, track.mesh, track.texture, name),
                           "extras": {"permo": asset_metadata(track)},
                           **_trs(track.translations[0], q[0])}, parent=vehicles)
        times = time_s(track.frame_indices, scene.fps)
        channels += [(node, "translation", times, zup_to_yup(track.translations), "LINEAR"),
                     (node, "rotation", times, quat_zup_to_yup(q), "LINEAR")]
        keys = visibility_keys(track.frame_indices, scene.frame_indices)
        if len(keys) > 1:
            channels.append((node, "scale", time_s([k for k, _ in keys], scene.fps),
                             np.array([[1.0] * 3 if vis else [0.0] * 3 for _, vis in keys]), "STEP"))
    if channels:
        b.add_animation(ANIMATION_NAME, channels)
    b.add_scene([world])
    return b.to_glb()


def write_gltf_scene(scene: TrafficScene, out_path: str | os.PathLike, overwrite: bool = False,
                     cfg: GltfSceneConfig = GltfSceneConfig()) -> Path:
    """Write the scene as one self-contained .glb, atomically."""
    out = check_output_file(out_path, overwrite=overwrite)
    return write_bytes_atomic(out, scene_glb_bytes(scene, cfg))
