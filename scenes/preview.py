"""``--preview PATH.mp4``: the source video beside the captured scene rendered from the captured camera.

Each output frame is two panels of the source frame's size, side by side:

* left, the source frame with the rendered vehicles blended over it (half strength), each track's
  3D box and id: where the capture and the video disagree, the overlay shows it at a glance;
* right, the scene alone as the exporters have it: textured vehicles (untextured ones in their
  track colour) on a grey ground with a 5 m grid and the ground's horizon, boxes and ids.

Vehicles are rendered with the project's own exact rasteriser (:class:`perceive.render.scene.SceneGeometry`,
the one that renders the synthetic data), texels looked up like :func:`perceive.texture.render.render_atlas`.
H.264 (yuv420p, the widest-played profile) through imageio-ffmpeg, one video frame per source frame,
at the source's frame rate.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError
from core.fsio import atomic_path, check_output_file
from core.geometry import invert_T
from core.log import get_logger, progress
from core.types import CameraIntrinsics, TrafficScene

log = get_logger(__name__)

BOX_EDGES = ((0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7))
GROUND_RGB = (118, 118, 122)
SKY_RGB = (200, 214, 230)
GRID_STEP_M = 5.0


def track_colour(track_id: int) -> tuple[int, int, int]:
    """A bright, stable RGB colour per track id (golden-angle hues)."""
    hue = int((track_id * 137.508) % 180)
    hsv = np.uint8([[[hue, 200, 255]]])
    return tuple(int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0])


def _pose_at(track, frame: int) -> np.ndarray | None:
    from core.geometry import make_T, matrix_from_quat

    k = np.searchsorted(track.frame_indices, frame)
    if k >= len(track.frame_indices) or track.frame_indices[k] != frame:
        return None
    return make_T(matrix_from_quat(track.quaternions_xyzw[k]), track.translations[k])


def _box_corners(mesh) -> np.ndarray:
    """(8, 3) corners of the mesh's axis-aligned box in the vehicle frame (bit i of the index picks max)."""
    v = np.asarray(mesh.vertices, np.float64)
    lo, hi = v.min(0), v.max(0)
    return np.array([[hi[0] if i & 4 else lo[0], hi[1] if i & 2 else lo[1], hi[2] if i & 1 else lo[2]]
                     for i in range(8)])


def _project(points_cam: np.ndarray, cam: CameraIntrinsics) -> np.ndarray:
    z = points_cam[:, 2:3]
    return np.concatenate([cam.fx * points_cam[:, :1] / z + cam.cx, cam.fy * points_cam[:, 1:2] / z + cam.cy], 1)


def _draw_segment(img: np.ndarray, a: np.ndarray, b: np.ndarray, cam: CameraIntrinsics, rgb, thickness: int,
                  near: float = 0.1) -> None:
    """A 3D segment in camera coordinates, clipped at the near plane, drawn on ``img``."""
    if a[2] < near and b[2] < near:
        return
    if a[2] < near or b[2] < near:
        t = (near - a[2]) / (b[2] - a[2])
        c = a + t * (b - a)
        a, b = (c, b) if a[2] < near else (a, c)
    p = _project(np.stack([a, b]), cam)
    if not np.all(np.isfinite(p)) or np.max(np.abs(p)) > 1e5:
        return
    cv2.line(img, tuple(round(x) for x in p[0]), tuple(round(x) for x in p[1]), rgb, thickness,
             cv2.LINE_AA)


def draw_ground(img: np.ndarray, T_cam_from_world: np.ndarray, cam: CameraIntrinsics, ground_z: float,
                centre_xy: np.ndarray, reach_m: float = 80.0) -> None:
    """Grey ground below the horizon, sky above, a grid every GRID_STEP_M metres around ``centre_xy``."""
    H, W = img.shape[:2]
    # Ground pixels: rays that meet z = ground_z in front of the camera.
    R = T_cam_from_world[:3, :3]
    T_wc = invert_T(T_cam_from_world)
    cz = T_wc[2, 3] - ground_z
    us, vs = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(us - cam.cx) / cam.fx, (vs - cam.cy) / cam.fy, np.ones_like(us, dtype=np.float64)], -1)
    down = -(rays @ R[:, 2])  # world z component of each ray, negated: > 0 looks down
    ground = (down > 1e-6) if cz > 0 else (down < -1e-6)
    img[:] = SKY_RGB
    img[ground] = GROUND_RGB
    c = np.floor(np.asarray(centre_xy) / GRID_STEP_M) * GRID_STEP_M
    n = int(reach_m / GRID_STEP_M)
    for k in range(-n, n + 1):
        for axis in (0, 1):
            a = np.array([c[0], c[1], ground_z], float)
            b = a.copy()
            a[axis] += k * GRID_STEP_M
            b[axis] += k * GRID_STEP_M
            a[1 - axis] -= reach_m
            b[1 - axis] += reach_m
            pa, pb = (T_cam_from_world @ np.append(a, 1.0))[:3], (T_cam_from_world @ np.append(b, 1.0))[:3]
            _draw_segment(img, pa, pb, cam, (150, 150, 156), 1)


def posed_vehicles(scene: TrafficScene, i: int) -> list:
    """[(track, T_cam_from_vehicle)] of the tracks with a state at the scene's ``i``-th frame."""
    frame = int(scene.frame_indices[i])
    T_cw = invert_T(np.asarray(scene.T_world_from_cam[i]))
    out = []
    for t in scene.tracks:
        T_wv = _pose_at(t, frame)
        if T_wv is not None:
            out.append((t, T_cw @ T_wv))
    return out


def render_instances(posed: list, cam: CameraIntrinsics) -> np.ndarray:
    """(H, W) int32 silhouettes of the posed vehicles: k + 1 where vehicle k is the nearest surface."""
    from perceive.render.scene import RenderVehicle, SceneGeometry

    inst = np.zeros(cam.height * cam.width, np.int32)
    if posed:
        geo = SceneGeometry(cam, [RenderVehicle(t.mesh, T) for t, T in posed])
        hits = geo.hits(geo.rasterize())
        inst[hits.pix[hits.veh]] = hits.vi + 1
    return inst.reshape(cam.height, cam.width)


def render_frame(scene: TrafficScene, i: int, cam: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray, list]:
    """Render the scene at its ``i``-th frame: ((H, W, 3) uint8 RGB of the vehicles over the ground,
    (H, W) bool vehicle mask, [(track, T_cam_from_vehicle)] of the vehicles in that frame)."""
    from perceive.render.scene import RenderVehicle, SceneGeometry
    from perceive.texture.visible import bilinear

    posed = posed_vehicles(scene, i)
    T_cw = invert_T(np.asarray(scene.T_world_from_cam[i]))
    img = np.zeros((cam.height, cam.width, 3), np.uint8)
    centre = np.asarray(scene.T_world_from_cam[i])[:2, 3]
    draw_ground(img, T_cw, cam, float(scene.ground_z), centre)
    mask = np.zeros((cam.height, cam.width), bool)
    if posed:
        geo = SceneGeometry(cam, [RenderVehicle(t.mesh, T) for t, T in posed])
        hits = geo.hits(geo.rasterize())
        lab = geo.labels(hits)
        mask = lab.instance > 0
        for k, (t, _) in enumerate(posed):
            m = lab.instance == k + 1
            if not m.any():
                continue
            if t.texture is not None:
                atlas = np.asarray(t.texture.atlas)
                S = atlas.shape[0]
                uv = lab.uv[m].astype(np.float64)
                img[m] = np.clip(np.round(bilinear(atlas, uv[:, 0] * S - 0.5, uv[:, 1] * S - 0.5)), 0, 255)
            else:
                part = lab.part[m].astype(np.float32)
                img[m] = np.clip(np.asarray(track_colour(t.track_id), np.float32) * (0.75 + 0.25 * (part[:, None] % 3) / 2), 0,
                                 255).astype(np.uint8)
    return img, mask, posed


def draw_tracks(img: np.ndarray, posed: list, cam: CameraIntrinsics) -> None:
    """Each posed vehicle's 3D box (its mesh's box) and ``#id`` above it, in its track colour."""
    for t, T in posed:
        corners = (T[:3, :3] @ _box_corners(t.mesh).T).T + T[:3, 3]
        rgb = track_colour(t.track_id)
        for a, b in BOX_EDGES:
            _draw_segment(img, corners[a], corners[b], cam, rgb, 2)
        top = corners[[1, 3, 5, 7]]
        if np.all(top[:, 2] > 0.5):
            p = _project(top, cam)
            x, y = int(p[:, 0].mean()), int(p[:, 1].min()) - 6
            if -50 < x < cam.width + 50 and -50 < y < cam.height + 50:
                label = f"#{t.track_id}"
                cv2.putText(img, label, (x - 12, y), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 4, cv2.LINE_AA)
                cv2.putText(img, label, (x - 12, y), cv2.FONT_HERSHEY_SIMPLEX, 0.6, rgb, 2, cv2.LINE_AA)


def preview_frame(scene: TrafficScene, i: int, image: np.ndarray, cam: CameraIntrinsics) -> np.ndarray:
    """(H, 2W, 3) uint8 RGB: the source frame with the scene blended over it | the scene alone."""
    render, mask, posed = render_frame(scene, i, cam)
    left = np.array(image, copy=True)
    left[mask] = ((left[mask].astype(np.uint16) + render[mask]) // 2).astype(np.uint8)
    draw_tracks(left, posed, cam)
    right = render
    draw_tracks(right, posed, cam)
    frame = int(scene.frame_indices[i])
    for img, text in ((left, f"video + scene  frame {frame}"), (right, f"scene: {len(posed)} vehicles")):
        cv2.putText(img, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 4, cv2.LINE_AA)
        cv2.putText(img, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([left, right], axis=1)


def check_preview_path(path: str | os.PathLike, overwrite: bool) -> Path:
    p = Path(path)
    if p.suffix.lower() != ".mp4":
        raise InputError(f"--preview {p}: the preview is an H.264 .mp4; give a name ending in .mp4")
    return check_output_file(p, overwrite=overwrite)


def write_preview(path: str | os.PathLike, scene: TrafficScene, frames, overwrite: bool = False,
                  max_width: int = 1920) -> Path:
    """Write the preview video of ``scene`` from ``frames`` (core.types.Frame, the capture's
    source frames; those not in the scene are skipped). Panels are scaled down so the video is at
    most ``max_width`` wide; sizes are rounded to even numbers, as yuv420p needs."""
    import imageio_ffmpeg

    out = check_preview_path(path, overwrite)
    index = {int(f): i for i, f in enumerate(scene.frame_indices)}
    writer = None
    n = 0
    with atomic_path(out) as tmp:
        try:
            for frame in progress(frames, total=len(index), desc="preview", unit="frame"):
                i = index.get(int(frame.index))
                if i is None:
                    continue
                img = preview_frame(scene, i, np.asarray(frame.image), frame.camera)
                scale = min(1.0, max_width / img.shape[1])
                w, h = int(img.shape[1] * scale) // 2 * 2, int(img.shape[0] * scale) // 2 * 2
                if (w, h) != img.shape[1::-1]:
                    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
                if writer is None:
                    writer = imageio_ffmpeg.write_frames(
                        str(tmp), (w, h), fps=float(scene.fps), codec="libx264", pix_fmt_out="yuv420p",
                        quality=None, macro_block_size=1, ffmpeg_log_level="error",
                        output_params=["-crf", "20", "-f", "mp4", "-movflags", "+faststart"])
                    writer.send(None)
                writer.send(np.ascontiguousarray(img))
                n += 1
        finally:
            if writer is not None:
                writer.close()
        if n == 0:
            raise InputError(f"--preview {out}: no frame of the capture could be read again")
    log.info("wrote the preview %s (%d frames)", out, n)
    return out
