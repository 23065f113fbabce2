"""Rigid-transform maths on numpy arrays (conventions in :mod:`core.types`).

Pure functions; quaternions are xyzw, transforms are 4x4 ``T_a_from_b``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) transform from a (3, 3) rotation and a (3,) translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform (or a stack (..., 4, 4))."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    Ti[..., 3, 3] = 1.0
    return Ti


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3) points."""
    points = np.asarray(points, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


def surface_points(vertices: np.ndarray, triangles: np.ndarray, faces: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(N, 3) points of a triangle mesh ((V, 3) ``vertices``, (F, 3) ``triangles``) at (N,) ``faces``
    with (N, 3) barycentric coordinates ``bary``."""
    tri = np.asarray(vertices, np.float64)[np.asarray(triangles)[np.asarray(faces)]]  # (N, 3, 3)
    return np.einsum("nk,nkd->nd", np.asarray(bary, np.float64), tri)


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """(4,) xyzw unit quaternion (w >= 0) of a (3, 3) rotation."""
    q = Rotation.from_matrix(R).as_quat()
    return q if q[3] >= 0 else -q


def matrix_from_quat(q_xyzw: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of an xyzw quaternion (normalised first)."""
    return Rotation.from_quat(np.asarray(q_xyzw, dtype=np.float64)).as_matrix()


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


R_WORLD_FROM_CAM_LEVEL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""A level camera looking along world +X: camera z (forward) -> world X, camera x (right) -> world -Y,
camera y (down) -> world -Z."""


R_CAM_FROM_VEHICLE_RY0 = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
"""Rotation camera <- vehicle at KITTI ``ry = 0``: vehicle x (forward) -> camera +x, vehicle z (up)
-> camera -y, hence vehicle y (left) = z cross x -> (-y_c) cross x_c = camera +z."""


def kitti_box_to_T_cam_from_vehicle(location: np.ndarray, ry: float) -> np.ndarray:
    """Vehicle pose in the camera frame from a KITTI box (bottom-centre ``location``, yaw ``ry``).

    KITTI rotates the object by ``ry`` about camera +y (down) with R = rot_y(ry); at ``ry = 0`` the
    box length lies along camera +x. The vehicle heading in the camera is (cos ry, 0, -sin ry).
    """
    R = rot_y(ry) @ R_CAM_FROM_VEHICLE_RY0
    return make_T(R, np.asarray(location, dtype=np.float64))


def T_cam_from_vehicle_to_kitti(T: np.ndarray) -> tuple[np.ndarray, float]:
    """Inverse of :func:`kitti_box_to_T_cam_from_vehicle`: (location (3,), ry in [-pi, pi]).

    Any roll or pitch is dropped: KITTI boxes only carry yaw about the camera y axis.
    """
    heading = T[:3, :3] @ np.array([1.0, 0.0, 0.0])
    ry = float(np.arctan2(-heading[2], heading[0]))
    return T[:3, 3].copy(), ry


def box_area(boxes: np.ndarray) -> np.ndarray:
    """(N,) areas of (N, 4) xyxy boxes, image pixels (0 for degenerate boxes)."""
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    return np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)


def box_intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) intersection areas of (N, 4) and (M, 4) xyxy boxes."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    w = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    h = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    return np.clip(w, 0, None) * np.clip(h, 0, None)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) IoU of (N, 4) and (M, 4) xyxy boxes (0 where both are empty): the project's one box IoU."""
    inter = box_intersection(a, b)
    union = box_area(a)[:, None] + box_area(b)[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def kitti_bev_corners(x: float, z: float, length: float, width: float, ry: float) -> np.ndarray:
    """(4, 2) counter-clockwise (in the x-z plane) footprint corners of a KITTI box, camera (x, z), metres.

    The box length lies along (cos ry, -sin ry) in (x, z), as in :func:`kitti_box_to_T_cam_from_vehicle`;
    the corners are counter-clockwise for any ``ry`` (the map from the box's own axes is a rotation).
    """
    return np.array(_bev_corners(float(x), float(z), float(length), float(width), float(ry)))


def _bev_corners(x: float, z: float, length: float, width: float, ry: float) -> list[tuple[float, float]]:
    c, s = math.cos(ry), math.sin(ry)
    hl, hw = 0.5 * length, 0.5 * width
    return [(c * px + s * pz + x, -s * px + c * pz + z)
            for px, pz in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))]


def polygon_signed_area(pts: np.ndarray) -> float:
    """Signed area of a simple polygon (K, 2) by the shoelace formula (positive counter-clockwise)."""
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def convex_intersection_area(a: np.ndarray, b: np.ndarray) -> float:
    """Area of the intersection of two counter-clockwise convex polygons (K, 2) and (L, 2).

    Sutherland-Hodgman: ``a`` is clipped by each edge of ``b`` in turn.
    """
    # plain floats: this runs for every box pair, and numpy scalars cost ten times more here
    poly = [tuple(p) for p in np.asarray(a, dtype=np.float64).tolist()] if isinstance(a, np.ndarray) else list(a)
    b = np.asarray(b, dtype=np.float64).tolist() if isinstance(b, np.ndarray) else b
    for k in range(len(b)):
        if not poly:
            return 0.0
        p0, p1 = b[k], b[(k + 1) % len(b)]
        ex, ey = p1[0] - p0[0], p1[1] - p0[1]
        side = [ex * (q[1] - p0[1]) - ey * (q[0] - p0[0]) for q in poly]
        out = []
        for i, q in enumerate(poly):
            r, sr = poly[i - 1], side[i - 1]
            if side[i] >= 0:
                if sr < 0:
                    out.append(_cross_point(r, q, sr, side[i]))
                out.append(q)
            elif sr >= 0:
                out.append(_cross_point(r, q, sr, side[i]))
        poly = out
    return max(_shoelace(poly), 0.0) if len(poly) >= 3 else 0.0


def _shoelace(poly) -> float:
    """Signed area of a polygon given as a list of (x, y) floats."""
    return 0.5 * sum(poly[i - 1][0] * q[1] - q[0] * poly[i - 1][1] for i, q in enumerate(poly))


def _cross_point(r, q, sr: float, sq: float) -> tuple[float, float]:
    """Where the segment r -> q crosses the clipping line (signed sides sr and sq of its ends)."""
    t = sr / (sr - sq)
    return (r[0] + t * (q[0] - r[0]), r[1] + t * (q[1] - r[1]))


def kitti_box3d_iou(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(3D IoU, 3D GIoU) of two KITTI boxes ``(h, w, l, x, y, z, ry)`` (camera frame, y down,
    bottom-centre location, metres): footprints in the x-z plane times the overlap along y.

    GIoU (Rezatofighi et al. 2019) in the form AB3DMOT associates with: I / U - (C - U) / C, with C
    the convex hull of both footprints times the extent of both boxes along y.
    """
    ha, wa, la, xa, ya, za, ra = (float(v) for v in a)
    hb, wb, lb, xb, yb, zb, rb = (float(v) for v in b)
    pa, pb = _bev_corners(xa, za, la, wa, ra), _bev_corners(xb, zb, lb, wb, rb)
    overlap_h = max(0.0, min(ya, yb) - max(ya - ha, yb - hb))
    extent_h = max(ya, yb) - min(ya - ha, yb - hb)
    inter = convex_intersection_area(pa, pb) * overlap_h if overlap_h > 0 else 0.0
    union = ha * wa * la + hb * wb * lb - inter
    hull = convex_hull_area(pa + pb) * extent_h
    iou = inter / union if union > 0 else 0.0
    return iou, (iou - (hull - union) / hull if hull > 0 else iou)


def convex_hull_area(pts: np.ndarray) -> float:
    """Area of the convex hull of a few 2D points (K, 2) (Andrew's monotone chain; a handful of
    points, where qhull's set-up costs far more than the hull)."""
    p = sorted(map(tuple, np.asarray(pts, dtype=np.float64).tolist() if isinstance(pts, np.ndarray) else pts))

    def half(seq):
        h = []
        for q in seq:
            while len(h) >= 2 and ((h[-1][0] - h[-2][0]) * (q[1] - h[-2][1])
                                   - (h[-1][1] - h[-2][1]) * (q[0] - h[-2][0])) <= 0:
                h.pop()
            h.append(q)
        return h

    hull = half(p)[:-1] + half(p[::-1])[:-1]
    return _shoelace(hull) if len(hull) >= 3 else 0.0


def footprint_corners(centre_xy: np.ndarray, yaw: float, length: float, width: float) -> np.ndarray:
    """(4, 2) ground-footprint corners of a vehicle box (world XY, metres), counter-clockwise from
    front-left; ``centre_xy`` is the vehicle-frame origin (the box's bottom centre), ``yaw`` the
    direction of its x axis about world Z (radians)."""
    c, s = np.cos(yaw), np.sin(yaw)
    fwd, left = np.array([c, s]) * (length / 2.0), np.array([-s, c]) * (width / 2.0)
    o = np.asarray(centre_xy, np.float64).reshape(2)
    return np.stack([o + fwd + left, o - fwd + left, o - fwd - left, o + fwd - left])


def footprint_penetration(a: np.ndarray, b: np.ndarray) -> tuple[float, np.ndarray]:
    """Overlap of two convex ground footprints ((4, 2) corners each, e.g. :func:`footprint_corners`) by
    the separating-axis test: (depth, axis). ``depth`` (metres) is the smallest push that separates
    them, 0 where they do not overlap; moving ``b`` by ``depth * axis`` (unit (2,), pointing from ``a``
    to ``b``) separates them. The project's one oriented-box overlap."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    best, best_axis = np.inf, np.zeros(2)
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for e in edges:
            n = np.array([-e[1], e[0]])
            norm = np.linalg.norm(n)
            if norm < 1e-12:
                continue
            n /= norm
            pa, pb = a @ n, b @ n
            depth = min(pa.max() - pb.min(), pb.max() - pa.min())
            if depth <= 0.0:
                return 0.0, np.zeros(2)
            if depth < best:
                best, best_axis = depth, n
    if not np.isfinite(best):
        return 0.0, np.zeros(2)
    # Orient the axis from a's centre to b's, so the push moves b away from a.
    if (b.mean(axis=0) - a.mean(axis=0)) @ best_axis < 0:
        best_axis = -best_axis
    return float(best), best_axis


def footprint_push_along(a: np.ndarray, b: np.ndarray, direction: np.ndarray) -> float:
    """Smallest t >= 0 (metres) such that footprint ``b`` moved by ``t * direction`` (unit (2,)) no
    longer overlaps footprint ``a`` (both convex, (4, 2) corners as :func:`footprint_corners`): the
    separating-axis test of :func:`footprint_penetration` with the push held to one direction
    (0 where they do not overlap; inf where no push along it separates them)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    u = np.asarray(direction, np.float64).reshape(2)
    best = np.inf
    for poly in (a, b):
        for e in np.roll(poly, -1, axis=0) - poly:
            n = np.array([-e[1], e[0]])
            norm = np.linalg.norm(n)
            if norm < 1e-12:
                continue
            n /= norm
            pa, pb, un = a @ n, b @ n, float(u @ n)
            if pb.min() >= pa.max() or pa.min() >= pb.max():
                return 0.0
            if abs(un) > 1e-9:
                # Moving b by t shifts its projection by t * un: past a's far end, or its near end.
                best = min(best, ((pa.max() - pb.min()) if un > 0 else (pa.min() - pb.max())) / un)
    return float(best)
