"""Loading external CAD vehicle meshes into the vehicle frame (input of template-to-CAD alignment).

Formats
-------
- OBJ / GLB / glTF / PLY / STL / OFF through trimesh: every geometry of a scene is merged with its
  scene-graph transform applied; degenerate faces (repeated indices or zero area) and unreferenced
  vertices are dropped.
- ApolloCar3D ``car_models_json`` files: a JSON object with ``car_type``, ``vertices`` (metres) and
  ``faces`` (**1-based** vertex indices).

Axes
----
Output vertices are in the vehicle frame of :mod:`core.types`: x forward, y left, z up, metres,
origin at the centre of the bottom face of the axis-aligned box.

ApolloCar3D axes were checked on the 60 meshes of ``../shared/testdata/apollocar3d_models``: x to
the car's right, y down, z forward (the camera convention). Evidence: the extent is always
width x height x length along x, y, z (aodi-a6: 2.10 x 1.52 x 5.22 m); the points at the largest y
are four small patches at z = +-1.2..1.6 m (the tyre contact patches, so +y is down); the end at
the largest z is always the lower one (the hood, so +z is forward) and the roof's peak lies behind
the middle; and with this reading the faces wind counter-clockwise seen from outside (positive
signed volume) in a right-handed frame for 59 of 60 meshes, which fixes x as right, not left
(one mesh, yiqi-benteng-b50, has every face reversed and is re-oriented on load). The conversion
is (x, y, z)_vehicle = (z, -x, -y)_apollo.

Generic meshes (OBJ/GLB/PLY) default to glTF's convention: +Y up and the front of the asset facing
+Z (glTF 2.0 spec, "the front of a glTF asset faces +Z"); pass ``up``/``forward`` (``--up`` and
``--forward`` on the command line: one of +x -x +y -y +z -z) for other sources (many OBJ exports
are Z up, Y or -Y forward). A mesh that comes out wider than long, or taller than long, is rejected
with a message naming the options, since that means the axes are wrong.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.log import get_logger

log = get_logger(__name__)

MESH_SUFFIXES: tuple[str, ...] = (".obj", ".glb", ".gltf", ".ply", ".stl", ".off")
"""File suffixes loaded through trimesh."""
JSON_SUFFIX = ".json"
"""ApolloCar3D ``car_models_json`` files."""

DEFAULT_UP = "+y"
"""Up axis assumed for OBJ/GLB/PLY files (glTF convention)."""
DEFAULT_FORWARD = "+z"
"""Forward axis assumed for OBJ/GLB/PLY files (glTF: the front of an asset faces +Z)."""

R_VEHICLE_FROM_APOLLO = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""(3, 3) rotation ApolloCar3D model frame (x right, y down, z forward) -> vehicle frame."""

_AXES = {"+x": (0, 1.0), "-x": (0, -1.0), "+y": (1, 1.0), "-y": (1, -1.0), "+z": (2, 1.0), "-z": (2, -1.0)}


@dataclass(frozen=True)
class CadMesh:
    """An external CAD vehicle mesh in the vehicle frame (no part labels, arbitrary topology)."""

    name: str
    """File stem, used in reports."""
    vertices: np.ndarray
    """(V, 3) float64 vehicle frame, metres, origin at the bottom-face centre of the box."""
    faces: np.ndarray
    """(F, 3) int64 0-based vertex indices, non-degenerate."""
    car_type: str | None = None
    """Type label from the source if it has one (ApolloCar3D: 'SUV', '2x', '3x'), else None."""
    source: str = ""
    """Path the mesh was read from."""

    def __post_init__(self) -> None:
        for name, dt in (("vertices", np.float64), ("faces", np.int64)):
            a = np.array(getattr(self, name), dtype=dt)
            a.flags.writeable = False
            object.__setattr__(self, name, a)

    @property
    def dimensions_lwh(self) -> np.ndarray:
        """(3,) length, width, height of the axis-aligned box, metres."""
        return np.ptp(self.vertices, axis=0)


def axis_rotation(up: str, forward: str) -> np.ndarray:
    """(3, 3) rotation taking source coordinates with the given ``up``/``forward`` axes to the vehicle frame.

    ``up`` and ``forward`` are signed axis names ('+x', '-z', ...); the vehicle's left axis is
    up x forward, so the result is always a proper rotation (no mirroring).
    """
    for name, val in (("up", up), ("forward", forward)):
        if val not in _AXES:
            raise InputError(f"--{name} must be one of {' '.join(_AXES)}, got {val!r}")
    iu, su = _AXES[up]
    iff, sf = _AXES[forward]
    if iu == iff:
        raise InputError(f"--up {up} and --forward {forward} must be different axes")
    fwd = np.zeros(3)
    fwd[iff] = sf
    upv = np.zeros(3)
    upv[iu] = su
    left = np.cross(upv, fwd)
    return np.stack([fwd, left, upv])  # rows: vehicle x, y, z expressed in source coordinates


def to_bottom_centre(vertices: np.ndarray) -> np.ndarray:
    """Translate (V, 3) vehicle-frame vertices so the origin is at the bottom-face centre of their box."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    off = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    return vertices - off


def clean_faces(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop degenerate faces (repeated index or zero area) and unreferenced vertices."""
    faces = np.asarray(faces, dtype=np.int64)
    ok = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    scale = max(float(np.ptp(vertices, axis=0).max()), 1e-9)
    ok &= area2 > 1e-14 * scale * scale
    faces = faces[ok]
    used = np.unique(faces)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces]


def _orient_outward(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Reverse every face when the signed volume is negative (a mesh wound inside out)."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    vol = float(np.einsum("ij,ij->i", a - vertices.mean(0), np.cross(b - a, c - a)).sum()) / 6.0
    return faces[:, ::-1].copy() if vol < 0 else faces


def check_proportions(name: str, vertices: np.ndarray, hint: str) -> None:
    """Raise InputError when the box is wider or taller than long (the axes were read wrongly)."""
    length, width, height = np.ptp(vertices, axis=0)
    if not (length > width and length > height):
        raise InputError(
            f"{name}: after axis conversion the mesh is {length:.2f} m long, {width:.2f} m wide and "
            f"{height:.2f} m high (length must be the largest); {hint}")


def front_is_lower(vertices: np.ndarray) -> bool:
    """Heuristic: True when the front 12% of the length is lower than the rear 12% (hood vs. tail).

    Holds for sedans, hatchbacks, SUVs and vans in the ApolloCar3D set; used to warn about a
    reversed forward axis, never to change it.
    """
    x, z = vertices[:, 0], vertices[:, 2]
    lo, hi = x.min(), x.max()
    L = max(hi - lo, 1e-9)
    front, rear = z[x > hi - 0.12 * L], z[x < lo + 0.12 * L]
    if len(front) == 0 or len(rear) == 0:
        return True
    return bool(front.max() <= rear.max() + 1e-6)


def load_apollo_json(path: str | os.PathLike) -> CadMesh:
    """Read an ApolloCar3D ``car_models_json`` file (1-based faces) into the vehicle frame."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{p}: not a readable JSON file ({e.__class__.__name__}: {e})") from None
    if not isinstance(data, dict) or "vertices" not in data or "faces" not in data:
        raise InputError(f"{p}: expected an ApolloCar3D car model (JSON object with 'vertices' and 'faces')")
    try:
        v = np.asarray(data["vertices"], dtype=np.float64)
        f = np.asarray(data["faces"], dtype=np.int64)
    except (TypeError, ValueError):
        raise InputError(f"{p}: 'vertices' and 'faces' must be numeric N x 3 arrays") from None
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
        raise InputError(f"{p}: 'vertices' and 'faces' must be N x 3 arrays (got {v.shape} and {f.shape})")
    if not np.all(np.isfinite(v)):
        raise InputError(f"{p}: 'vertices' holds non-finite values")
    if f.min() < 1 or f.max() > len(v):
        raise InputError(f"{p}: face indices must be 1-based in 1..{len(v)}, got {f.min()}..{f.max()}")
    v = v @ R_VEHICLE_FROM_APOLLO.T
    v, f = clean_faces(v, f - 1)
    if len(f) == 0:
        raise InputError(f"{p}: every face is degenerate")
    f = _orient_outward(v, f)
    v = to_bottom_centre(v)
    check_proportions(p.name, v, "this does not look like an ApolloCar3D car model")
    car_type = data.get("car_type")
    return CadMesh(name=p.stem, vertices=v, faces=f, car_type=None if car_type is None else str(car_type),
                   source=str(p))


def load_mesh_file(path: str | os.PathLike, up: str = DEFAULT_UP, forward: str = DEFAULT_FORWARD) -> CadMesh:
    """Read an OBJ/GLB/glTF/PLY/STL/OFF file through trimesh (scene geometry merged) into the vehicle frame."""
    import trimesh

    p = Path(path)
    R = axis_rotation(up, forward)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    try:
        loaded = trimesh.load(str(p), process=False)
    except Exception as e:  # noqa: BLE001 -- trimesh raises many exception types for malformed files
        raise InputError(f"{p}: cannot read mesh ({e.__class__.__name__}: {e})") from None
    if isinstance(loaded, trimesh.Scene):
        meshes = []
        for node in loaded.graph.nodes_geometry:
            T, geom_name = loaded.graph[node]
            g = loaded.geometry.get(geom_name)
            if isinstance(g, trimesh.Trimesh) and len(g.faces):
                meshes.append((np.asarray(g.vertices, float) @ T[:3, :3].T + T[:3, 3], np.asarray(g.faces)))
    elif isinstance(loaded, trimesh.Trimesh):
        meshes = [(np.asarray(loaded.vertices, float), np.asarray(loaded.faces))] if len(loaded.faces) else []
    else:
        meshes = []
    if not meshes:
        raise InputError(f"{p}: holds no triangle mesh")
    verts, faces, off = [], [], 0
    for v, f in meshes:
        verts.append(v)
        faces.append(np.asarray(f, dtype=np.int64) + off)
        off += len(v)
    v = np.concatenate(verts) @ R.T
    if not np.all(np.isfinite(v)):
        raise InputError(f"{p}: vertices hold non-finite values")
    v, f = clean_faces(v, np.concatenate(faces))
    if len(f) == 0:
        raise InputError(f"{p}: every face is degenerate")
    v = to_bottom_centre(v)
    check_proportions(p.name, v, f"pass --up/--forward (now --up {up} --forward {forward})")
    if not front_is_lower(v):
        log.warning("%s: the front end is higher than the rear end; if the car faces backwards pass "
                    "--forward with the other sign (now %s)", p.name, forward)
    return CadMesh(name=p.stem, vertices=v, faces=f, car_type=None, source=str(p))


def load_cad(path: str | os.PathLike, up: str = DEFAULT_UP, forward: str = DEFAULT_FORWARD) -> CadMesh:
    """Load one CAD vehicle (format by suffix: ApolloCar3D JSON or a trimesh format) in the vehicle frame."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == JSON_SUFFIX:
        return load_apollo_json(p)
    if suffix in MESH_SUFFIXES:
        return load_mesh_file(p, up=up, forward=forward)
    raise InputError(f"{p}: unsupported mesh format {suffix!r} (use {', '.join(MESH_SUFFIXES)} or ApolloCar3D .json)")


def find_cad_files(folder: str | os.PathLike) -> list[Path]:
    """Sorted CAD files (JSON and mesh formats) directly inside ``folder``; InputError if there are none."""
    d = Path(folder)
    if not d.exists():
        raise InputError(f"CAD folder {d} does not exist")
    if not d.is_dir():
        raise InputError(f"{d} is not a folder; --cad takes a folder of .json/.obj/.glb/.ply files")
    files = sorted(q for q in d.iterdir()
                   if q.is_file() and not q.name.startswith(".")
                   and q.suffix.lower() in (JSON_SUFFIX, *MESH_SUFFIXES))
    if not files:
        raise InputError(f"CAD folder {d} holds no meshes (.json ApolloCar3D models or {', '.join(MESH_SUFFIXES)})")
    return files
