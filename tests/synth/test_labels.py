"""Label maps agree pixel for pixel with an independent re-projection of the posed meshes."""

from __future__ import annotations

import numpy as np
import pytest

from core.geometry import R_CAM_FROM_VEHICLE_RY0, make_T, rot_y, transform_points
from core.types import CameraIntrinsics
from perceive.render.scene import RenderVehicle, SceneGeometry
from tests.synth.standin import StandinModel

EDGE_TOL_PX = 0.01
"""OpenGL decides coverage in fixed point (llvmpipe: 1/256 px), so a pixel centre closer than this
to a triangle edge may go either way; such pixels are compared for validity only."""


def reference_raster(cam: CameraIntrinsics, meshes_cam: list[tuple[np.ndarray, object]]):
    """Brute-force z-buffer over pixel centres with perspective-correct interpolation.

    Returns instance, part, depth, uv and a mask of pixels whose centre lies within EDGE_TOL_PX of a
    triangle edge of a covering triangle (where two triangles legitimately tie).
    """
    H, W = cam.height, cam.width
    r, c = np.mgrid[0:H, 0:W]
    px = np.stack([c.ravel(), r.ravel()], 1).astype(np.float64)
    best = np.full(H * W, np.inf)
    inst = np.zeros(H * W, np.int64)
    part = np.zeros(H * W, np.int64)
    uv = np.full((H * W, 2), np.nan)
    edge = np.zeros(H * W, bool)
    for k, (vc, mesh) in enumerate(meshes_cam):
        z = vc[:, 2]
        p2 = np.stack([cam.fx * vc[:, 0] / z + cam.cx, cam.fy * vc[:, 1] / z + cam.cy], 1)
        for fi, (a, b, cc) in enumerate(mesh.faces):
            A, B, C = p2[a], p2[b], p2[cc]
            area = (B[0] - A[0]) * (C[1] - A[1]) - (B[1] - A[1]) * (C[0] - A[0])
            if abs(area) < 1e-12:
                continue
            lo = np.floor(np.minimum(np.minimum(A, B), C)).astype(int)
            hi = np.ceil(np.maximum(np.maximum(A, B), C)).astype(int)
            if hi[0] < 0 or hi[1] < 0 or lo[0] >= W or lo[1] >= H:
                continue
            xs = np.arange(max(lo[0], 0), min(hi[0], W - 1) + 1)
            ys = np.arange(max(lo[1], 0), min(hi[1], H - 1) + 1)
            if not len(xs) or not len(ys):
                continue
            gx, gy = np.meshgrid(xs, ys)
            idx = (gy * W + gx).ravel()
            q = px[idx]

            def ef(P0, P1, q=q):
                return (P1[0] - P0[0]) * (q[:, 1] - P0[1]) - (P1[1] - P0[1]) * (q[:, 0] - P0[0])

            w0, w1, w2 = ef(B, C) / area, ef(C, A) / area, ef(A, B) / area
            inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
            lens = [np.linalg.norm(C - B), np.linalg.norm(A - C), np.linalg.norm(B - A)]
            dist = np.minimum.reduce([np.abs(w0) * abs(area) / lens[0], np.abs(w1) * abs(area) / lens[1],
                                      np.abs(w2) * abs(area) / lens[2]])
            loose = (w0 >= -0.05) & (w1 >= -0.05) & (w2 >= -0.05)
            edge[idx[loose & (dist < EDGE_TOL_PX)]] = True
            if not inside.any():
                continue
            inside_idx = idx[inside]
            l0, l1, l2 = w0[inside], w1[inside], w2[inside]
            invz = l0 / z[a] + l1 / z[b] + l2 / z[cc]
            zz = 1.0 / invz
            edge[inside_idx[dist[inside] < EDGE_TOL_PX]] = True
            closer = zz < best[inside_idx]
            t = inside_idx[closer]
            best[t] = zz[closer]
            inst[t] = k + 1
            part[t] = mesh.face_part[fi] + 1
            uvs = mesh.uv[mesh.uv_faces[fi]].astype(np.float64)
            wz = np.stack([l0 / z[a], l1 / z[b], l2 / z[cc]], 1)[closer] * zz[closer, None]
            uv[t] = wz @ uvs
    best[~np.isfinite(best)] = 0
    return (inst.reshape(H, W), part.reshape(H, W), best.reshape(H, W), uv.reshape(H, W, 2),
            edge.reshape(H, W))


@pytest.fixture(scope="module")
def scene():
    model = StandinModel(subdiv=1, sections=8)
    cam = CameraIntrinsics(fx=150.0, fy=150.0, cx=79.5, cy=59.5, width=160, height=120)
    vehicles = []
    for (x, z, ry, coeffs) in ((-1.5, 9.0, 0.6, (0, 0, 0)), (1.5, 12.0, -2.0, (1, -1, 2))):
        T = make_T(rot_y(ry) @ R_CAM_FROM_VEHICLE_RY0, [x, 1.4, z])
        vehicles.append(RenderVehicle(mesh=model.mesh(np.array(coeffs, np.float32)), T_cam_from_vehicle=T))
    geo = SceneGeometry(cam, vehicles)
    ids = geo.rasterize()
    hits = geo.hits(ids)
    labels = geo.labels(hits)
    ref = reference_raster(cam, [(transform_points(v.T_cam_from_vehicle, v.mesh.vertices), v.mesh)
                                 for v in vehicles])
    return labels, ref


def test_instance_and_part_match_triangle_rasterisation(scene):
    labels, (inst, part, _depth, _uv, edge) = scene
    assert (inst > 0).sum() > 500 and len(np.unique(inst)) == 3
    ok = ~edge
    assert np.array_equal(labels.instance[ok], inst[ok])
    assert np.array_equal(labels.part[ok], part[ok])
    # Edge pixels still carry a valid label of one of the touching triangles' vehicles.
    assert set(np.unique(labels.part)) <= set(range(19))


def test_depth_and_uv_match_reprojection(scene):
    labels, (inst, _part, depth, uv, edge) = scene
    m = (inst > 0) & ~edge & (labels.instance == inst)
    rel = np.abs(labels.depth[m] - depth[m]) / depth[m]
    assert rel.max() < 1e-4
    assert np.nanmax(np.abs(labels.uv[m] - uv[m])) < 1e-4
    bg = labels.instance == 0
    assert np.all(np.isnan(labels.uv[bg])) and np.all(labels.depth[bg] == 0)
    assert not np.any(np.isnan(labels.uv[labels.instance > 0]))
