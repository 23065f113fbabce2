"""Axis and quaternion conversions at the export edge (conventions in :mod:`core.types`).

Inside the code the world is Z up and quaternions are xyzw. Two foreign conventions meet here:

* USD stores quaternions as ``Gf.Quatd(w, x, y, z)`` / ``Gf.Quatf`` (real part first); our stages declare
  ``upAxis = Z`` so points and translations pass through unchanged.
* glTF 2.0 is Y up (+Y up, right-handed, metres). We map a Z-up point ``(x, y, z)`` to the Y-up
  point ``(x, z, -y)``: a rotation of -90 degrees about X. This is the mapping Blender's glTF
  importer inverts, so a glTF written here arrives in Blender with our world coordinates.
"""

from __future__ import annotations

import numpy as np

R_YUP_FROM_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""(3, 3) proper rotation taking Z-up coordinates to glTF's Y-up ones: (x, y, z) -> (x, z, -y)."""


def zup_to_yup(points: np.ndarray) -> np.ndarray:
    """Z-up points or vectors (..., 3) -> glTF Y-up (..., 3), same dtype family (float64 out)."""
    p = np.asarray(points, dtype=np.float64)
    return p @ R_YUP_FROM_ZUP.T


def quat_zup_to_yup(q_xyzw: np.ndarray) -> np.ndarray:
    """Rotations (..., 4) xyzw expressed in Z-up axes -> the same rotations in glTF Y-up axes.

    Conjugating a rotation by the proper rotation C (R' = C R C^T) rotates its axis by C and keeps
    its angle, so the quaternion's vector part is mapped like a point and w is unchanged.
    """
    q = np.asarray(q_xyzw, dtype=np.float64)
    out = np.empty_like(q)
    out[..., :3] = zup_to_yup(q[..., :3])
    out[..., 3] = q[..., 3]
    return out


def camera_quat_zup_to_yup(q_xyzw: np.ndarray) -> np.ndarray:
    """World <- camera rotations (..., 4) xyzw in the Z-up world -> the same in the Y-up world.

    Unlike a mesh node, a camera's local axes are fixed by glTF itself (looking along local -z,
    +y up, as in USD), so only the world side is converted: R' = C R, not C R C^T.
    """
    from scipy.spatial.transform import Rotation

    q = np.asarray(q_xyzw, dtype=np.float64)
    R = Rotation.from_quat(q.reshape(-1, 4)).as_matrix()
    out = Rotation.from_matrix(R_YUP_FROM_ZUP @ R).as_quat()
    # keep each quaternion in the hemisphere of its predecessor (continuous for LINEAR slerp)
    for i in range(1, len(out)):
        if np.dot(out[i], out[i - 1]) < 0:
            out[i] = -out[i]
    return out.reshape(q.shape)


def yup_to_zup(points: np.ndarray) -> np.ndarray:
    """Inverse of :func:`zup_to_yup` (used when reading a glTF back)."""
    return np.asarray(points, dtype=np.float64) @ R_YUP_FROM_ZUP


def quat_yup_to_zup(q_xyzw: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quat_zup_to_yup`."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    out = np.empty_like(q)
    out[..., :3] = yup_to_zup(q[..., :3])
    out[..., 3] = q[..., 3]
    return out


def quat_xyzw_to_wxyz(q_xyzw: np.ndarray) -> tuple[float, float, float, float]:
    """One xyzw quaternion -> the (w, x, y, z) tuple USD's ``Gf.Quatf``/``Gf.Quatd`` take, normalised."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    q = q / np.linalg.norm(q)
    return (float(q[3]), float(q[0]), float(q[1]), float(q[2]))
