"""Read ApolloCar3D-style pose files: one JSON per image, a list of cars.

Format (ApolloScape dataset-api ``car_instance/README.md``, "Submission of data format", extended
with meshes as docs/design.md#a3dp describes)::

    [{"car_id": 12, "pose": [roll, pitch, yaw, x, y, z], "score": 0.93, "area": 10432}, ...]

- ``pose``: radians and metres, R = Rz(yaw) Ry(pitch) Rx(roll), camera frame (required).
- ``car_id``: ApolloCar3D model id; or instead ``mesh``: either an object
  ``{"vertices": [[x, y, z], ...], "faces": [[i, j, k], ...], "face_base": 0}`` or a path (relative to
  the JSON file's folder) to a mesh file: ``.json`` with ``vertices``/``faces`` (like the
  ApolloCar3D model JSONs) or anything trimesh reads (``.obj``, ``.ply``, ``.glb``...).
  Face indices are 0-based unless ``face_base`` is 1; without ``face_base`` a face list whose largest
  index equals the vertex count is taken as 1-based (the ApolloCar3D model JSONs are).
- ``score``: confidence (predictions; default 1.0); ``area``: rendered area in pixels (default 0).

Ground truth folders use the same format (``score`` unused). Image names are the file stems.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import InputError


def _readonly(a: np.ndarray) -> np.ndarray:
    """Read-only view, so a frozen dataclass is frozen all the way down."""
    v = a.view()
    v.flags.writeable = False
    return v


@dataclass(frozen=True)
class CarInstance:
    """One car of one image, ground truth or prediction (ApolloCar3D JSON entry)."""

    pose: np.ndarray
    """(6,) float64 ``[roll, pitch, yaw, x, y, z]``: radians, and metres in the camera frame;
    R = Rz(yaw) Ry(pitch) Rx(roll)."""
    car_id: int | None = None
    """ApolloCar3D car model id, or None when a mesh is given instead."""
    vertices: np.ndarray | None = None
    """(V, 3) float64 mesh vertices in the car's canonical frame (metres), or None."""
    faces: np.ndarray | None = None
    """(F, 3) int64 0-based triangle indices, or None."""
    score: float = 1.0
    """Detection confidence (ground truth: unused)."""
    area: float = 0.0
    """Image area of the rendered car, pixels (only used with a non-default ``area_range``)."""

    def __post_init__(self) -> None:
        pose = np.asarray(self.pose, dtype=np.float64).reshape(-1)
        if pose.shape != (6,) or not np.isfinite(pose).all():
            raise ValueError(f"pose must be 6 finite numbers [roll, pitch, yaw, x, y, z], got {self.pose!r}")
        object.__setattr__(self, "pose", _readonly(pose))
        if (self.vertices is None) != (self.faces is None):
            raise ValueError("a mesh needs both vertices and faces")
        if self.vertices is not None:
            object.__setattr__(self, "vertices", _readonly(np.asarray(self.vertices, dtype=np.float64)))
            object.__setattr__(self, "faces", _readonly(np.asarray(self.faces, dtype=np.int64)))
        if self.car_id is None and self.vertices is None:
            raise ValueError("a car needs a car_id or a mesh")
        object.__setattr__(self, "score", float(self.score))
        object.__setattr__(self, "area", float(self.area))

    @property
    def has_mesh(self) -> bool:
        return self.vertices is not None


def _faces_zero_based(faces: np.ndarray, n_vertices: int, face_base: int | None) -> np.ndarray:
    if face_base is None:
        face_base = 1 if len(faces) and faces.min() >= 1 and faces.max() == n_vertices else 0
    return faces - int(face_base)


def load_mesh_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64 0-based) from a mesh JSON or a trimesh-readable file."""
    if not path.is_file():
        raise InputError(f"mesh file {path} not found")
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise InputError(f"cannot read mesh {path}: {e}") from None
        return _mesh_from_dict(data, f"mesh {path}")
    import trimesh

    try:
        m = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # noqa: BLE001 - trimesh raises many exception types for unreadable files
        raise InputError(f"cannot read mesh {path}: {e}") from None
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def _mesh_from_dict(data, where: str) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(data, dict) or "vertices" not in data or "faces" not in data:
        raise InputError(f"{where}: a mesh needs 'vertices' and 'faces'")
    try:
        v = np.asarray(data["vertices"], dtype=np.float64)
        f = np.asarray(data["faces"], dtype=np.int64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: vertices/faces must be numeric lists") from None
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or not np.isfinite(v).all():
        raise InputError(f"{where}: vertices must be (V, 3) finite numbers and faces (F, 3) indices")
    f = _faces_zero_based(f, len(v), data.get("face_base"))
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise InputError(f"{where}: face index out of range for {len(v)} vertices")
    return v, f


def _parse_car(entry, where: str, base_dir: Path) -> CarInstance:
    if not isinstance(entry, dict):
        raise InputError(f"{where}: each car must be a JSON object")
    pose = entry.get("pose")
    try:
        pose_arr = np.asarray(pose, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        pose_arr = np.zeros(0)
    if pose_arr.shape != (6,) or not np.isfinite(pose_arr).all():
        raise InputError(f"{where}: 'pose' must be 6 numbers [roll, pitch, yaw, x, y, z], got {pose!r}")
    car_id = entry.get("car_id")
    if car_id is not None:
        if isinstance(car_id, bool) or not isinstance(car_id, (int, float)) or int(car_id) != car_id:
            raise InputError(f"{where}: 'car_id' must be an integer, got {car_id!r}")
        car_id = int(car_id)
    vertices = faces = None
    mesh = entry.get("mesh")
    if mesh is not None:
        if isinstance(mesh, str):
            vertices, faces = load_mesh_file(base_dir / mesh)
        else:
            vertices, faces = _mesh_from_dict(mesh, f"{where} mesh")
    if car_id is None and vertices is None:
        raise InputError(f"{where}: each car needs 'car_id' or 'mesh'")
    try:
        score = float(entry.get("score", 1.0))
        area = float(entry.get("area", 0.0))
    except (TypeError, ValueError):
        raise InputError(f"{where}: 'score' and 'area' must be numbers") from None
    return CarInstance(pose=pose_arr, car_id=car_id, vertices=vertices, faces=faces, score=score, area=area)


def read_pose_file(path: str | Path) -> list[CarInstance]:
    """Cars of one image file (raises InputError naming the file and entry on bad content)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(f"pose file {p} not found") from None
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise InputError(f"cannot read pose file {p}: {e}") from None
    if not isinstance(data, list):
        raise InputError(f"{p}: expected a JSON list of cars, got {type(data).__name__}")
    return [_parse_car(e, f"{p} car {i}", p.parent) for i, e in enumerate(data)]


def read_pose_folder(folder: str | Path) -> dict[str, list[CarInstance]]:
    """{image name (file stem): cars} for every ``*.json`` in ``folder``."""
    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"folder {d} not found (expected one JSON file per image)")
    return {f.stem: read_pose_file(f) for f in sorted(d.glob("*.json"))}


def read_pred_gt(pred_dir: str | Path, gt_dir: str | Path) -> tuple[dict, dict]:
    """Predictions and ground truth; every ground-truth image must have a prediction file and vice versa."""
    gts = read_pose_folder(gt_dir)
    if not gts:
        raise InputError(f"no ground-truth *.json files in {gt_dir}")
    preds = read_pose_folder(pred_dir)
    missing = sorted(set(gts) - set(preds))
    if missing:
        raise InputError(f"{len(missing)} ground-truth image(s) have no prediction file in {pred_dir} "
                         f"(e.g. {missing[0]}.json); write an empty list [] for images without detections")
    extra = sorted(set(preds) - set(gts))
    if extra:
        raise InputError(f"{len(extra)} prediction file(s) have no ground truth in {gt_dir} (e.g. {extra[0]}.json)")
    return preds, gts


def read_car_models(folder: str | Path) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """car_id -> (vertices, faces) from files named ``<car_id>.<ext>`` in ``folder``."""
    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"car model folder {d} not found")
    out = {}
    for f in sorted(d.iterdir()):
        if f.is_file() and f.stem.isdigit():
            out[int(f.stem)] = load_mesh_file(f)
    if not out:
        raise InputError(f"no car models named <car_id>.json (or .obj, .ply) in {d}")
    return out


def read_sim_matrix(path: str | Path) -> np.ndarray:
    """(K, K) car-id similarity matrix (whitespace text, like the dataset-api's ``sim_mat.txt``)."""
    p = Path(path)
    try:
        m = np.loadtxt(p, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read similarity matrix {p}: {e}") from None
    if m.shape[0] != m.shape[1]:
        raise InputError(f"similarity matrix {p} must be square, got {m.shape}")
    return m
