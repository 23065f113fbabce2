"""A small stand-in vehicle model with the API of ``perceive.vehicle_model`` (template mesh with 18
parts and a UV atlas, shape coefficients, keypoints), so the synthetic-data tests control mesh size
and do not depend on the real model's build time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from core.types import PART_NAMES, VEHICLE_TYPES, VehicleMesh

P = {n: i for i, n in enumerate(PART_NAMES)}


def _box(lo, hi, subdiv):
    b = trimesh.creation.box(bounds=np.array([lo, hi], dtype=float))
    v, f = b.vertices, b.faces
    for _ in range(subdiv):
        v, f = trimesh.remesh.subdivide(v, f)
    return np.asarray(v), np.asarray(f)


def _wheel(cx, cy, r, w, sections):
    c = trimesh.creation.cylinder(radius=r, height=w, sections=sections)
    c.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    c.apply_translation([cx, cy, r])
    return np.asarray(c.vertices), np.asarray(c.faces)


@dataclass(frozen=True)
class StandinTemplate:
    mesh: VehicleMesh
    prior_atlas: np.ndarray
    atlas_part: np.ndarray
    keypoint_names: tuple[str, ...]


class StandinModel:
    """Car of length 4.2 m, width 1.8 m, height 1.45 m; 3 shape coefficients scale x, y, z."""

    def __init__(self, subdiv: int = 2, sections: int = 12, atlas_size: int = 256):
        L, W = 4.2, 1.8
        parts_v, parts_f, parts_p = [], [], []
        nv = 0

        def add(v, f, part_of_face):
            nonlocal nv
            parts_v.append(v)
            parts_f.append(f + nv)
            parts_p.append(part_of_face)
            nv += len(v)

        v, f = _box([-L / 2, -W / 2 + 0.02, 0.3], [L / 2, W / 2 - 0.02, 1.0], subdiv)
        c = v[f].mean(1)
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        ax = np.argmax(np.abs(n), 1)
        sg = np.sign(n[np.arange(len(n)), ax])
        part = np.full(len(f), P["chassis"])
        part[(ax == 0) & (sg > 0)] = P["front_face"]
        part[(ax == 0) & (sg < 0)] = P["rear_face"]
        top = (ax == 2) & (sg > 0)
        part[top & (c[:, 0] >= 0)] = P["hood"]
        part[top & (c[:, 0] < 0)] = P["trunk"]
        for side, s in (("left", 1), ("right", -1)):
            m = (ax == 1) & (sg == s)
            part[m & (c[:, 0] > L / 4)] = P[f"{side}_front_fender"]
            part[m & (c[:, 0] < -L / 4)] = P[f"{side}_rear_quarter"]
            part[m & (np.abs(c[:, 0]) <= L / 4)] = P[f"{side}_doors"]
        add(v, f, part)
        v, f = _box([-1.2, -W / 2 + 0.15, 1.0], [0.8, W / 2 - 0.15, 1.45], subdiv)
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        ax = np.argmax(np.abs(n), 1)
        sg = np.sign(n[np.arange(len(n)), ax])
        part = np.full(len(f), P["roof"])
        part[(ax == 0) & (sg > 0)] = P["front_windshield"]
        part[(ax == 0) & (sg < 0)] = P["rear_windshield"]
        part[(ax == 1) & (sg > 0)] = P["left_doors"]
        part[(ax == 1) & (sg < 0)] = P["right_doors"]
        keep = ~((ax == 2) & (sg < 0))  # no bottom: it would be coplanar with the body's top
        add(v, f[keep], part[keep])
        for name, x, y in (("wheel_front_left", 1.3, 0.8), ("wheel_front_right", 1.3, -0.8),
                           ("wheel_rear_left", -1.3, 0.8), ("wheel_rear_right", -1.3, -0.8)):
            v, f = _wheel(x, y, 0.32, 0.22, sections)
            add(v, f, np.full(len(f), P[name]))
        V = np.concatenate(parts_v).astype(np.float32)
        F = np.concatenate(parts_f).astype(np.int32)
        FP = np.concatenate(parts_p).astype(np.int16)
        # UV: per part, planar projection onto the two axes across the part's mean normal, packed in a
        # 5 x 4 grid of cells.
        uv = np.zeros((len(F) * 3, 2), np.float32)
        uv_faces = np.arange(len(F) * 3, dtype=np.int32).reshape(-1, 3)
        atlas_part = np.full((atlas_size, atlas_size), -1, np.int16)
        prior = np.zeros((atlas_size, atlas_size, 3), np.uint8)
        cell = 1.0 / 5.0
        for p in range(len(PART_NAMES)):
            fi = np.nonzero(FP == p)[0]
            tri = V[F[fi]].astype(np.float64)
            nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]).sum(0)
            a = int(np.argmax(np.abs(nrm)))
            axes = [i for i in range(3) if i != a]
            q = tri[:, :, axes].reshape(-1, 2)
            lo, hi = q.min(0), q.max(0)
            q = (q - lo) / np.maximum(hi - lo, 1e-6)
            col, row = p % 5, p // 5
            q = (np.array([col, row]) + 0.05 + 0.9 * q) * cell
            uv[uv_faces[fi].reshape(-1)] = q
            r0, r1 = int(row * cell * atlas_size), int((row + 1) * cell * atlas_size)
            c0, c1 = int(col * cell * atlas_size), int((col + 1) * cell * atlas_size)
            atlas_part[r0:r1, c0:c1] = p
            name = PART_NAMES[p]
            colour = (150, 150, 150)
            if "windshield" in name:
                colour = (30, 40, 50)
            elif name.startswith("wheel"):
                colour = (25, 25, 25)
            elif name == "chassis":
                colour = (40, 40, 40)
            prior[r0:r1, c0:c1] = colour
            if name == "front_face":
                prior[r0 + 5:r0 + 15, c0 + 5:c0 + 15] = (240, 240, 230)
            if name == "rear_face":
                prior[r0 + 5:r0 + 15, c0 + 5:c0 + 15] = (200, 20, 20)
        self.template = StandinTemplate(
            mesh=VehicleMesh(vertices=V, faces=F, face_part=FP, uv=uv, uv_faces=uv_faces),
            prior_atlas=prior, atlas_part=atlas_part,
            keypoint_names=("wheel_fl", "wheel_fr", "wheel_rl", "wheel_rr", "roof_front_left",
                            "roof_rear_right"))
        self._kp_idx = []
        for name in ("wheel_front_left", "wheel_front_right", "wheel_rear_left", "wheel_rear_right"):
            fi = np.nonzero(FP == P[name])[0]
            self._kp_idx.append(F[fi[0], 0])
        self._kp_idx += [int(np.argmax(V[:, 0] + V[:, 1] + V[:, 2])), int(np.argmax(-V[:, 0] - V[:, 1] + V[:, 2]))]
        self.num_coeffs = 3

    def keypoints(self, vertices: np.ndarray) -> np.ndarray:
        return np.asarray(vertices)[self._kp_idx].astype(np.float64)

    def sample_coeffs(self, vehicle_type: str, rng: np.random.Generator) -> np.ndarray:
        base = {"suv": [0.5, 0.8, 2.0], "van": [1.0, 0.8, 3.0], "coupe": [0.0, 0.0, -1.0]}.get(vehicle_type, [0, 0, 0])
        assert vehicle_type in VEHICLE_TYPES
        return (np.asarray(base) + rng.normal(0, 0.5, 3)).astype(np.float32)

    def vertices(self, coeffs: np.ndarray) -> np.ndarray:
        s = 1.0 + 0.05 * np.asarray(coeffs, np.float64)
        return (self.template.mesh.vertices * s).astype(np.float32)

    def mesh(self, coeffs: np.ndarray) -> VehicleMesh:
        m = self.template.mesh
        return VehicleMesh(vertices=self.vertices(coeffs), faces=m.faces, face_part=m.face_part, uv=m.uv,
                           uv_faces=m.uv_faces)

    def dimensions(self, vertices: np.ndarray) -> np.ndarray:
        v = np.asarray(vertices)
        return (v.max(0) - v.min(0)).astype(np.float32)
