"""Tiny, exact fixtures for the exporters: box vehicles with 18 parts and a UV atlas, tracks on
known curves, and a traffic scene seen by a static or moving camera.

Imported by tests in tests/scenes and tests/assets_out (their conftest puts this folder on sys.path).
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from core.geometry import make_T
from core.types import NUM_PARTS, CameraIntrinsics, Track, TrafficScene, VehicleMesh, VehicleTexture

ATLAS_GRID = (3, 6)  # rows, cols: one atlas cell per part


def _planar_uv(v: np.ndarray, f: np.ndarray, face_part: np.ndarray) -> np.ndarray:
    """(3F, 2) corner UVs: each part's chart is one cell of a 3x6 grid; a face's corners get their
    planar coordinates (over the mesh's bounding box, on the two axes the face spans) in that cell."""
    rows, cols = ATLAS_GRID
    lo, ext = v.min(axis=0), np.maximum(np.ptp(v, axis=0), 1e-9)
    uv = np.zeros((len(f) * 3, 2), dtype=np.float64)
    for i, (tri, part) in enumerate(zip(f, face_part)):
        r, c = divmod(int(part), cols)
        normal = np.cross(v[tri[1]] - v[tri[0]], v[tri[2]] - v[tri[0]])
        axes = [a for a in range(3) if a != int(np.argmax(np.abs(normal)))]
        local = (v[tri][:, axes] - lo[axes]) / ext[axes]
        uv[3 * i: 3 * i + 3, 0] = (c + 0.05 + 0.9 * local[:, 0]) / cols
        uv[3 * i: 3 * i + 3, 1] = (r + 0.05 + 0.9 * local[:, 1]) / rows
    return uv


def _vehicle_mesh(v: np.ndarray, f: np.ndarray, face_part: np.ndarray) -> VehicleMesh:
    n_f = len(f)
    return VehicleMesh(vertices=v.astype(np.float32), faces=f.astype(np.int32), face_part=face_part.astype(np.int16),
                       uv=_planar_uv(v, f, face_part).astype(np.float32),
                       uv_faces=np.arange(n_f * 3, dtype=np.int32).reshape(n_f, 3))


def box_vehicle_mesh(length: float = 4.2, width: float = 1.8, height: float = 1.5, subdivisions: int = 1) -> VehicleMesh:
    """A box in the vehicle frame (bottom face centred on the origin) with every part used.

    Faces are assigned to parts in contiguous runs (index * 18 // F); each part's UV chart is one
    cell of a 3x6 grid, the corner UVs being the face's planar coordinates squeezed into that cell.
    """
    box = trimesh.creation.box(extents=(length, width, height))
    for _ in range(subdivisions):
        box = box.subdivide()
    v = np.asarray(box.vertices, dtype=np.float64) + np.array([0.0, 0.0, height / 2])
    f = np.asarray(box.faces, dtype=np.int64)
    return _vehicle_mesh(v, f, np.arange(len(f)) * NUM_PARTS // len(f))


def toy_car_mesh(length: float = 4.4, width: float = 1.8, height: float = 1.45) -> VehicleMesh:
    """A recognisable toy car for pictures and multi-component tests: body and cabin boxes and four
    wheel cylinders, faces labelled with the 18 parts by position and normal."""
    from core.types import PART_NAMES

    P = {n: i for i, n in enumerate(PART_NAMES)}
    r_wheel = 0.33
    body = trimesh.creation.box(extents=(length, width, 0.62 * height - 0.18)).subdivide().subdivide()
    body.apply_translation([0, 0, 0.18 + (0.62 * height - 0.18) / 2])
    cabin = trimesh.creation.box(extents=(0.5 * length, 0.86 * width, 0.38 * height)).subdivide()
    cabin.apply_translation([-0.06 * length, 0, 0.62 * height + 0.19 * height])
    pieces = [(body, "body"), (cabin, "cabin")]
    for sx, sy, name in ((1, 1, "wheel_front_left"), (1, -1, "wheel_front_right"), (-1, 1, "wheel_rear_left"),
                         (-1, -1, "wheel_rear_right")):
        w = trimesh.creation.cylinder(radius=r_wheel, height=0.22, sections=20)
        w.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
        w.apply_translation([sx * 0.31 * length, sy * (width / 2 - 0.1), r_wheel])
        pieces.append((w, name))
    verts, faces, parts, off = [], [], [], 0
    for mesh, kind in pieces:
        v = np.asarray(mesh.vertices, dtype=np.float64)
        f = np.asarray(mesh.faces, dtype=np.int64)
        c = v[f].mean(axis=1)
        n = np.asarray(mesh.face_normals)
        axis = np.argmax(np.abs(n), axis=1)
        sign = np.sign(n[np.arange(len(n)), axis])
        part = np.empty(len(f), dtype=np.int64)
        for i in range(len(f)):
            a, s, x = axis[i], sign[i], c[i, 0]
            if kind not in ("body", "cabin"):
                part[i] = P[kind]
            elif a == 2 and s < 0:
                part[i] = P["chassis"]
            elif kind == "cabin":
                part[i] = (P["roof"] if a == 2 else (P["front_windshield"] if s > 0 else P["rear_windshield"]) if a == 0
                           else P["left_doors"] if s > 0 else P["right_doors"])
            elif a == 0:
                part[i] = P["front_face"] if s > 0 else P["rear_face"]
            elif a == 2:
                part[i] = P["hood"] if x > 0 else P["trunk"]
            else:
                side = "left" if s > 0 else "right"
                part[i] = (P[f"{side}_front_fender"] if x > 0.2 * length else
                           P[f"{side}_rear_quarter"] if x < -0.25 * length else P[f"{side}_doors"])
        verts.append(v)
        faces.append(f + off)
        parts.append(part)
        off += len(v)
    return _vehicle_mesh(np.concatenate(verts), np.concatenate(faces), np.concatenate(parts))


def toy_car_texture(body_rgb=(180, 30, 30), size: int = 96) -> VehicleTexture:
    """An atlas for :func:`toy_car_mesh`: body colour, dark glass (windshields and the upper door
    band), black tyres, light bands on the front and rear faces."""
    from core.types import PART_NAMES

    rows, cols = ATLAS_GRID
    atlas = np.zeros((size, size, 3), dtype=np.uint8)
    ch, cw = size // rows, size // cols
    for p, name in enumerate(PART_NAMES):
        r, c = divmod(p, cols)
        cell = atlas[r * ch:(r + 1) * ch, c * cw:(c + 1) * cw]
        cell[:] = body_rgb
        if name.endswith("windshield"):
            cell[:] = (25, 32, 40)
        elif name.startswith("wheel") or name == "chassis":
            cell[:] = (20, 20, 22)
        elif name.endswith("doors"):
            cell[int(0.62 * ch):] = (25, 32, 40)  # planar v grows with height: the cabin's side windows
        elif name in ("front_face", "rear_face"):
            cell[int(0.5 * ch):int(0.7 * ch)] = (235, 225, 190) if name == "front_face" else (200, 20, 20)
    conf = np.ones((size, size), dtype=np.float32)
    return VehicleTexture(atlas=atlas, confidence=conf, source=np.ones((size, size), dtype=np.uint8))


def part_colour_texture(size: int = 48) -> VehicleTexture:
    """An atlas where each part's cell has its own colour (and the top-left texel is pure red)."""
    rows, cols = ATLAS_GRID
    atlas = np.zeros((size, size, 3), dtype=np.uint8)
    for p in range(NUM_PARTS):
        r, c = divmod(p, cols)
        colour = np.array([(37 * p) % 256, (91 * p + 60) % 256, (53 * p + 120) % 256], dtype=np.uint8)
        atlas[r * size // rows:(r + 1) * size // rows, c * size // cols:(c + 1) * size // cols] = colour
    atlas[0, 0] = (255, 0, 0)
    conf = np.ones((size, size), dtype=np.float32)
    conf[size // 2:] = 0.0
    return VehicleTexture(atlas=atlas, confidence=conf, source=np.where(conf > 0, 1, 4).astype(np.uint8))


def straight_track(track_id: int, frames: np.ndarray, fps: float, start_xy=(8.0, -3.0), speed: float = 8.0,
                   heading: float = 0.0, **kw) -> Track:
    """A vehicle driving straight at ``speed`` m/s along ``heading`` (yaw, rad) from ``start_xy``."""
    frames = np.asarray(frames, dtype=np.int64)
    t = frames / fps
    d = np.array([np.cos(heading), np.sin(heading), 0.0])
    trans = np.array([*start_xy, 0.0]) + (t - t[0])[:, None] * speed * d
    q = np.tile(Rotation.from_euler("z", heading).as_quat(), (len(frames), 1))
    return _track(track_id, frames, t, trans, q, **kw)


def arc_track(track_id: int, frames: np.ndarray, fps: float, centre=(15.0, 6.0), radius: float = 7.0,
              omega: float = 0.35, phase: float = -np.pi / 2, **kw) -> Track:
    """A vehicle on a circle (counter-clockwise, ``omega`` rad/s), heading along the tangent, with
    a small pitch so every rotation axis is exercised."""
    frames = np.asarray(frames, dtype=np.int64)
    t = frames / fps
    a = phase + omega * (t - t[0])
    trans = np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), 0.02 * np.sin(a)], axis=1)
    yaw = a + np.pi / 2
    q = Rotation.from_euler("zyx", np.stack([yaw, 0.03 * np.cos(a), np.zeros_like(a)], axis=1)).as_quat()
    return _track(track_id, frames, t, trans, q, **kw)


def _track(track_id, frames, t, trans, q, vehicle_type="suv", textured=True, observed=None, mesh=None) -> Track:
    mesh = box_vehicle_mesh() if mesh is None else mesh
    lwh = np.ptp(np.asarray(mesh.vertices, dtype=np.float64), axis=0)
    obs = np.ones(len(frames), dtype=bool) if observed is None else observed
    return Track(track_id=track_id, frame_indices=frames, times_s=t, translations=trans, quaternions_xyzw=q,
                 observed=obs, vehicle_type=vehicle_type, shape_coeffs=np.linspace(-0.5, 0.5, 4),
                 dimensions_lwh=lwh, mesh=mesh, texture=part_colour_texture() if textured else None,
                 confidence=0.8)


R_WORLD_FROM_CAM_FORWARD_X = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""OpenCV camera looking along world +x, level: cam x = world -y, cam y = world -z, cam z = world +x."""


def demo_scene(n_frames: int = 30, fps: float = 10.0, moving_camera: bool = False) -> TrafficScene:
    """Three tracks: straight (whole clip), arc (starts and ends inside the clip), untextured van."""
    frames = np.arange(n_frames, dtype=np.int64)
    cam = CameraIntrinsics(fx=400.0, fy=400.0, cx=319.5, cy=179.5, width=640, height=360)
    poses = []
    for f in frames:
        x = 1.0 * f / fps if moving_camera else 0.0
        poses.append(make_T(R_WORLD_FROM_CAM_FORWARD_X, [x, 0.0, 1.5]))
    tracks = (
        straight_track(1, frames, fps),
        arc_track(2, frames[5:n_frames - 6], fps),
        straight_track(3, frames[2:n_frames - 2:2], fps, start_xy=(30.0, 3.5), speed=5.0, heading=np.pi,
                       vehicle_type="van", textured=False),
    )
    return TrafficScene(fps=fps, frame_indices=frames, camera=cam, T_world_from_cam=np.stack(poses),
                        tracks=tracks, ground_z=0.0, source="scripted test clip")


def read_xodr_road(path) -> tuple[tuple[float, float], float, tuple[tuple[float, float], ...], float]:
    """Start (x, y), start heading, (length, curvature) pieces and elevation of the one road of an
    .xodr file, parsed from its planView (lines and arcs) and elevationProfile."""
    import xml.etree.ElementTree as ET

    road = ET.parse(str(path)).getroot().find("road")
    geoms = road.findall("./planView/geometry")
    segments = []
    for g in geoms:
        arc = g.find("arc")
        segments.append((float(g.get("length")), float(arc.get("curvature")) if arc is not None else 0.0))
    elevation = float(road.find("./elevationProfile/elevation").get("a"))
    first = geoms[0]
    return (float(first.get("x")), float(first.get("y"))), float(first.get("hdg")), tuple(segments), elevation


def read_xosc_trajectories(xosc_path) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Entity name -> (times s, world translations (K, 3), quaternions xyzw (K, 4)) of every track's
    trajectory in an .xosc: its RoadPositions mapped to the world through the road file it names
    (z: the road's elevation; the heading relative to the road made absolute)."""
    import xml.etree.ElementTree as ET
    from pathlib import Path

    from core.road import arc_chain_world

    root = ET.parse(str(xosc_path)).getroot()
    road_file = Path(xosc_path).parent / root.find("./RoadNetwork/LogicFile").get("filepath")
    start, heading, segments, elevation = read_xodr_road(road_file)
    out = {}
    for group in root.findall(".//ManeuverGroup"):
        name = group.find("./Actors/EntityRef").get("entityRef")
        verts = group.findall(".//Trajectory/Shape/Polyline/Vertex")
        times = np.array([float(v.get("time")) for v in verts])
        road_pos = [v.find("./Position/RoadPosition") for v in verts]
        assert all(p.find("Orientation").get("type") == "relative" for p in road_pos)
        st = np.array([[float(p.get("s")), float(p.get("t"))] for p in road_pos])
        hpr = np.array([[float(p.find("Orientation").get(k)) for k in "hpr"] for p in road_pos])
        world = arc_chain_world(start, heading, segments, st)
        hpr[:, 0] += world[:, 2]
        trans = np.concatenate([world[:, :2], np.full((len(st), 1), elevation)], axis=1)
        out[name] = (times, trans, Rotation.from_euler("ZYX", hpr).as_quat())
    return out
