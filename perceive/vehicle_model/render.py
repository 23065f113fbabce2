"""Part-coloured renders of vehicle meshes (pyrender, offscreen through OSMesa by default).

Used by ``permo template render`` for the paper's PCA figure (mean, +-2 sigma of the top
components) and for debugging. Flat shading, one colour per part (atlas.PART_RGB).
"""

from __future__ import annotations

import os

import numpy as np

from core.types import VehicleMesh
from perceive.vehicle_model.atlas import PART_RGB

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


def _look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """4x4 camera pose (OpenGL convention: camera looks along its -z) at ``eye`` facing ``target``."""
    f = target - eye
    f = f / np.linalg.norm(f)
    r = np.cross(f, up)
    r = r / np.linalg.norm(r)
    u = np.cross(r, f)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = r, u, -f, eye
    return T


VIEWS = {
    # (azimuth from +x towards +y in degrees, elevation in degrees)
    "front_left": (35.0, 20.0),
    "rear_right": (215.0, 20.0),
    "left": (90.0, 5.0),
    "top": (0.0, 89.0),
}


class PartRenderer:
    """Reusable offscreen renderer (creating the GL context is the slow part)."""

    def __init__(self, width: int = 640, height: int = 420) -> None:
        import pyrender

        self._pr = pyrender
        self.width, self.height = width, height
        self._r = pyrender.OffscreenRenderer(width, height)

    def render(self, mesh: VehicleMesh, view: str = "front_left", distance: float = 8.0,
               target: np.ndarray | None = None) -> np.ndarray:
        """(H, W, 3) uint8 RGB image of ``mesh`` coloured by part, white background."""
        import trimesh

        pr = self._pr
        verts = np.asarray(mesh.vertices, np.float64)
        tm = trimesh.Trimesh(verts, np.asarray(mesh.faces), process=False)
        rgba = np.concatenate([PART_RGB[np.asarray(mesh.face_part)], np.full((len(mesh.faces), 1), 255,
                                                                               np.uint8)], axis=1)
        tm.visual.face_colors = rgba
        scene = pr.Scene(bg_color=[255, 255, 255, 255], ambient_light=[0.45, 0.45, 0.45])
        scene.add(pr.Mesh.from_trimesh(tm, smooth=False))
        az, el = (np.radians(a) for a in VIEWS[view])
        if target is None:
            target = np.array([0.0, 0.0, 0.7])
        eye = target + distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        up = (1.0, 0.0, 0.0) if view == "top" else (0.0, 0.0, 1.0)
        pose = _look_at(eye, target, up)
        scene.add(pr.PerspectiveCamera(yfov=np.radians(40.0), aspectRatio=self.width / self.height), pose=pose)
        scene.add(pr.DirectionalLight(color=np.ones(3), intensity=2.5), pose=pose)
        scene.add(pr.DirectionalLight(color=np.ones(3), intensity=1.5),
                  pose=_look_at(target + np.array([2.0, -3.0, 6.0]), target))
        color, _ = self._r.render(scene)
        return np.ascontiguousarray(color[..., :3])

    def close(self) -> None:
        self._r.delete()


def label_image(img: np.ndarray, text: str) -> np.ndarray:
    """Copy of ``img`` with ``text`` written in its top-left corner."""
    import cv2

    out = img.copy()
    cv2.putText(out, text, (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 2, cv2.LINE_AA)
    return out


def grid_image(rows: list[list[np.ndarray]]) -> np.ndarray:
    """Tile equally sized images row by row."""
    return np.concatenate([np.concatenate(r, axis=1) for r in rows], axis=0)


def write_png(path, rgb: np.ndarray) -> None:
    """Write an RGB uint8 image as PNG atomically."""
    import cv2

    from core.fsio import atomic_path

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)):
            raise OSError(f"could not write {path}")
