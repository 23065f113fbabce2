"""Render an edited scene over the original video (the paper's image-editing application).

For every frame of the capture:

1. **What goes.** Every track the edits removed or changed is rendered at its captured pose; its
   silhouette, plus its footprint on the ground grown by ``shadow_margin_m`` (contact shadow), dilated
   by ``dilate_px``, is the region to fill.
2. **From neighbouring frames** (the median of up to ``samples`` views, nearest frames first, which
   drops a passing shadow). Where another captured vehicle was behind the removed one, its surface
   point is followed through that vehicle's own motion into the frames where it is visible (same
   track id and depth there). Elsewhere the background is followed through the camera motion: rays
   that meet the ground in front of the camera through the ground plane, the others (far
   background, sky) through the rotation alone, into frames where no captured vehicle covers that
   spot. With a static camera this is the same pixel of another frame, once the vehicle has moved on.
3. **Inpainting** (OpenCV Telea) for what no frame saw (a parked car's footprint).
4. **What comes.** The edited and inserted vehicles are rendered with their textures (occluded by
   the captured vehicles in front of them), with a soft contact shadow on the ground below them;
   model vehicles (the deformable model's prior look) are scaled to the frame's exposure (median
   brightness of the road around them against a mid-grey road).

:func:`measure_fill` renders a synthetic clip with and without one vehicle (``synth.video``)
and reports the PSNR of the filled region against the true background.

Fill PSNR: docs/design.md#fill-psnr.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError
from core.geometry import invert_T, make_T, matrix_from_quat
from core.log import get_logger, progress
from core.types import CameraIntrinsics, Track, TrafficScene

log = get_logger(__name__)

ROAD_GREY = 110.0
"""Brightness (0-255) a model vehicle's prior look was made for: a mid-grey road in daylight."""


@dataclass(frozen=True)
class FillConfig:
    window: int = 30
    """Frames searched on each side for background."""
    samples: int = 5
    """Views of each background spot whose median fills a pixel."""
    dilate_px: int = 3
    """Growth of the region to fill (the captured mesh never matches the video to the pixel)."""
    shadow_margin_m: float = 0.5
    """The removed vehicle's ground footprint grown by this much is filled too (its shadow)."""
    inpaint_radius: int = 5
    """OpenCV inpainting radius, pixels."""
    contact_shadow: float = 0.45
    """Darkening (0-1) at the centre of an inserted vehicle's contact shadow."""


# ------------------------------------------------------------------------------------------------
# Rendering tracks
# ------------------------------------------------------------------------------------------------


def _pose(track: Track, frame: int) -> np.ndarray | None:
    k = int(np.searchsorted(track.frame_indices, frame))
    if k >= len(track.frame_indices) or track.frame_indices[k] != frame:
        return None
    return make_T(matrix_from_quat(track.quaternions_xyzw[k]), track.translations[k])


def render_tracks(scene: TrafficScene, i: int, cam: CameraIntrinsics, textured: set[int] | None = None):
    """Render the vehicles of the scene's ``i``-th frame: ((H, W) int32 track id per pixel, 0 none;
    (H, W, 3) uint8 texture colour of the ``textured`` tracks' pixels; [(track, T_cam_from_vehicle)];
    (H, W) float32 camera z of the visible vehicle surface, 0 elsewhere)."""
    from perceive.render.scene import RenderVehicle, SceneGeometry
    from perceive.texture.visible import bilinear

    frame = int(scene.frame_indices[i])
    T_cw = invert_T(np.asarray(scene.T_world_from_cam[i]))
    posed = [(t, T_cw @ T) for t in scene.tracks if (T := _pose(t, frame)) is not None]
    ids = np.zeros((cam.height, cam.width), np.int32)
    rgb = np.zeros((cam.height, cam.width, 3), np.uint8)
    if not posed:
        return ids, rgb, posed, np.zeros(ids.shape, np.float32)
    geo = SceneGeometry(cam, [RenderVehicle(t.mesh, T) for t, T in posed])
    lab = geo.labels(geo.hits(geo.rasterize()))
    lut = np.array([0] + [t.track_id for t, _ in posed], np.int32)
    ids = lut[lab.instance]
    depth = np.where(ids > 0, lab.depth, 0.0).astype(np.float32)
    for k, (t, _) in enumerate(posed):
        if textured is None or t.track_id not in textured:
            continue
        m = lab.instance == k + 1
        if not m.any():
            continue
        if t.texture is None:
            rgb[m] = (128, 128, 132)
            continue
        atlas = np.asarray(t.texture.atlas)
        S = atlas.shape[0]
        uv = lab.uv[m].astype(np.float64)
        rgb[m] = np.clip(np.round(bilinear(atlas, uv[:, 0] * S - 0.5, uv[:, 1] * S - 0.5)), 0, 255)
    return ids, rgb, posed, depth


def footprint_polygon(track: Track, T_cam_from_vehicle: np.ndarray, cam: CameraIntrinsics,
                      margin_m: float) -> np.ndarray | None:
    """(4, 2) pixel corners of the vehicle's ground footprint grown by ``margin_m``, or None when a
    corner is behind the camera."""
    v = np.asarray(track.mesh.vertices, np.float64)
    lo, hi = v.min(0) - margin_m, v.max(0) + margin_m
    corners = np.array([[lo[0], lo[1], 0.0], [hi[0], lo[1], 0.0], [hi[0], hi[1], 0.0], [lo[0], hi[1], 0.0]])
    pc = corners @ T_cam_from_vehicle[:3, :3].T + T_cam_from_vehicle[:3, 3]
    if np.any(pc[:, 2] < 0.3):
        return None
    return pc[:, :2] / pc[:, 2:3] * [cam.fx, cam.fy] + [cam.cx, cam.cy]


def changed_tracks(scene: TrafficScene, edited: TrafficScene) -> tuple[set[int], set[int]]:
    """(ids of ``scene`` that the edits removed or changed, ids of ``edited`` that are changed or new).
    A track the edits did not touch is the same object in both (the edit functions keep it)."""
    before = {t.track_id: t for t in scene.tracks}
    after = {t.track_id: t for t in edited.tracks}
    gone = {i for i, t in before.items() if after.get(i) is not t}
    new = {i for i, t in after.items() if before.get(i) is not t}
    return gone, new


# ------------------------------------------------------------------------------------------------
# Background from neighbouring frames
# ------------------------------------------------------------------------------------------------


def map_pixels(pix: np.ndarray, T_wi: np.ndarray, T_wj: np.ndarray, cam: CameraIntrinsics,
               ground_z: float) -> np.ndarray:
    """(N, 2) positions in frame j of pixels (N, 2) of frame i: through the ground plane where the
    ray meets the ground in front of camera i, through the rotation (points at infinity) elsewhere;
    NaN where the point is behind camera j."""
    rays = np.column_stack([(pix[:, 0] - cam.cx) / cam.fx, (pix[:, 1] - cam.cy) / cam.fy, np.ones(len(pix))])
    d = rays @ T_wi[:3, :3].T
    c = T_wi[:3, 3]
    s = np.where(d[:, 2] < -1e-6, (ground_z - c[2]) / np.minimum(d[:, 2], -1e-6), np.inf)
    ground = np.isfinite(s) & (s > 0) & (s < 500.0)
    s = np.where(ground, s, 0.0)
    R_jw = T_wj[:3, :3].T
    pc = np.where(ground[:, None], (c + s[:, None] * d - T_wj[:3, 3]) @ R_jw.T, d @ R_jw.T)
    out = np.full((len(pix), 2), np.nan)
    ok = pc[:, 2] > 1e-6
    out[ok] = pc[ok, :2] / pc[ok, 2:3] * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    return out


def fill_from_neighbours(frames: list[np.ndarray], occluded: list[np.ndarray], i: int, hole: np.ndarray,
                         scene: TrafficScene, cam: CameraIntrinsics, window: int, samples: int = 5,
                         base: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``i`` with each ``hole`` pixel replaced by the median of its first ``samples`` views in
    the nearest frames where that spot is not ``occluded`` (the median drops a passing shadow or a
    vehicle the masks missed); returns (image, (H, W) bool still unfilled)."""
    from perceive.texture.visible import bilinear

    img = np.array(frames[i] if base is None else base, copy=True)
    pix = np.argwhere(hole)[:, ::-1].astype(np.float64)  # (N, 2) u, v
    if not len(pix):
        return img, np.zeros_like(hole)
    T_wi = np.asarray(scene.T_world_from_cam[i])
    H, W = hole.shape
    got = np.full((len(pix), samples, 3), np.nan, np.float32)
    count = np.zeros(len(pix), np.int64)
    order = sorted((j for j in range(max(0, i - window), min(len(frames), i + window + 1)) if j != i),
                   key=lambda j: (abs(j - i), j))
    for j in order:
        need = np.flatnonzero(count < samples)
        if not len(need):
            break
        q = map_pixels(pix[need], T_wi, np.asarray(scene.T_world_from_cam[j]), cam, scene.ground_z)
        inside = np.isfinite(q[:, 0]) & (q[:, 0] >= 0) & (q[:, 0] <= W - 1) & (q[:, 1] >= 0) & (q[:, 1] <= H - 1)
        r = np.clip(np.round(np.nan_to_num(q[:, 1])).astype(int), 0, H - 1)
        c = np.clip(np.round(np.nan_to_num(q[:, 0])).astype(int), 0, W - 1)
        ok = inside & ~occluded[j][r, c]
        if not ok.any():
            continue
        vals = bilinear(np.asarray(frames[j]), q[ok, 0], q[ok, 1])
        idx = need[ok]
        got[idx, count[idx]] = vals
        count[idx] += 1
    seen = count > 0
    tu, tv = pix[seen, 0].astype(int), pix[seen, 1].astype(int)
    img[tv, tu] = np.clip(np.round(np.nanmedian(got[seen], axis=1)), 0, 255).astype(np.uint8)
    left = np.zeros_like(hole)
    left[pix[~seen, 1].astype(int), pix[~seen, 0].astype(int)] = True
    return img, left


# ------------------------------------------------------------------------------------------------
# The whole edit of a clip
# ------------------------------------------------------------------------------------------------


def check_renderable(scene: TrafficScene, edited: TrafficScene) -> None:
    """Render-over keeps the video's camera: edits that move it (mirror) cannot be drawn over it."""
    if (edited.camera != scene.camera or len(edited.frame_indices) != len(scene.frame_indices)
            or not np.allclose(edited.T_world_from_cam, scene.T_world_from_cam)):
        raise InputError("render-over draws over the original video, whose camera cannot change; "
                         "mirror the exported scene instead (permo scene edit, then Blender)")


def render_over(frames: list[np.ndarray], scene: TrafficScene, edited: TrafficScene,
                cfg: FillConfig = FillConfig()):
    """Yield (edited (H, W, 3) uint8 frame, (H, W) bool filled region, (H, W) bool part of it that
    was inpainted) per scene frame; ``frames`` are the video frames of ``scene.frame_indices``, in order."""
    check_renderable(scene, edited)
    cam = scene.camera
    if len(frames) != len(scene.frame_indices):
        raise InputError(f"the video gave {len(frames)} frames of the capture's {len(scene.frame_indices)}")
    gone, new = changed_tracks(scene, edited)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * cfg.dilate_px + 1, 2 * cfg.dilate_px + 1))
    occluded, holes, views = [], [], []
    for i in range(len(frames)):  # captured vehicles everywhere: never a source of background
        ids, _, posed, depth = render_tracks(scene, i, cam)
        views.append((ids, depth, {t.track_id: T for t, T in posed}))
        occ = (ids > 0).astype(np.uint8)
        hole = np.isin(ids, list(gone)).astype(np.uint8) if gone else np.zeros_like(occ)
        for t, T in posed:
            if t.track_id in gone:
                poly = footprint_polygon(t, T, cam, cfg.shadow_margin_m)
                if poly is not None:
                    cv2.fillPoly(hole, [np.round(poly).astype(np.int32)], 1)
                    cv2.fillPoly(occ, [np.round(poly).astype(np.int32)], 1)
        occluded.append(cv2.dilate(occ, kernel).astype(bool))
        holes.append(cv2.dilate(hole, kernel).astype(bool))
    kept = replace(scene, tracks=tuple(t for t in scene.tracks if t.track_id not in gone))
    for i in range(len(frames)):
        img = np.asarray(frames[i])
        hole = holes[i]
        left = np.zeros_like(hole)
        if hole.any():
            # behind a removed vehicle: another captured vehicle (followed through its own motion)
            # or the background (followed through the camera's)
            ids_k, _, _, depth_k = render_tracks(kept, i, cam)
            behind = hole & (ids_k > 0)
            img, left_v = fill_vehicle_pixels(frames, views, i, behind, ids_k, depth_k, cam, cfg.window, cfg.samples,
                                              base=img)
            img, left_b = fill_from_neighbours(frames, occluded, i, hole & ~behind, scene, cam, cfg.window,
                                               cfg.samples, base=img)
            left = left_v | left_b
            if left.any():
                img = cv2.inpaint(img, left.astype(np.uint8), cfg.inpaint_radius, cv2.INPAINT_TELEA)
        if new:
            img = _draw_new(img, edited, i, cam, new, cfg)
        yield img, hole, left


def fill_vehicle_pixels(frames: list[np.ndarray], views: list, i: int, pixels: np.ndarray, ids: np.ndarray,
                        depth: np.ndarray, cam: CameraIntrinsics, window: int, samples: int = 5,
                        base: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``i`` with ``pixels`` showing captured vehicle ``ids`` (at camera depth ``depth``)
    replaced by the median of the same surface point in the nearest frames where it is visible
    (``views[j]`` = (track id map, depth map, {track id: T_cam_from_vehicle}) of frame j); returns
    (image, pixels still unfilled)."""
    from perceive.texture.visible import bilinear

    img = np.array(frames[i] if base is None else base, copy=True)
    left = np.zeros_like(pixels)
    H, W = pixels.shape
    order = sorted((j for j in range(max(0, i - window), min(len(frames), i + window + 1)) if j != i),
                   key=lambda j: (abs(j - i), j))
    for m in np.unique(ids[pixels]):
        rows, cols = np.nonzero(pixels & (ids == m))
        T_i = views[i][2].get(int(m))
        if T_i is None:
            left[rows, cols] = True
            continue
        z = depth[rows, cols].astype(np.float64)
        p_cam = np.column_stack([(cols - cam.cx) / cam.fx * z, (rows - cam.cy) / cam.fy * z, z])
        p_veh = (p_cam - T_i[:3, 3]) @ T_i[:3, :3]
        got = np.full((len(rows), samples, 3), np.nan, np.float32)
        count = np.zeros(len(rows), np.int64)
        for j in order:
            T_j = views[j][2].get(int(m))
            need = np.flatnonzero(count < samples)
            if T_j is None or not len(need):
                if not len(need):
                    break
                continue
            pj = p_veh[need] @ T_j[:3, :3].T + T_j[:3, 3]
            front = pj[:, 2] > 0.3
            u = np.where(front, pj[:, 0] / np.where(front, pj[:, 2], 1.0) * cam.fx + cam.cx, -1.0)
            v = np.where(front, pj[:, 1] / np.where(front, pj[:, 2], 1.0) * cam.fy + cam.cy, -1.0)
            inside = front & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
            r, c = np.clip(np.round(v).astype(int), 0, H - 1), np.clip(np.round(u).astype(int), 0, W - 1)
            ids_j, depth_j, _ = views[j]
            # the same vehicle's visible surface there (not hidden by another vehicle or itself)
            ok = inside & (ids_j[r, c] == m) & (np.abs(depth_j[r, c] - pj[:, 2]) < 0.05 * pj[:, 2] + 0.1)
            if not ok.any():
                continue
            idx = need[ok]
            got[idx, count[idx]] = bilinear(np.asarray(frames[j]), u[ok], v[ok])
            count[idx] += 1
        seen = count > 0
        img[rows[seen], cols[seen]] = np.clip(np.round(np.nanmedian(got[seen], axis=1)), 0, 255).astype(np.uint8)
        left[rows[~seen], cols[~seen]] = True
    return img, left


def _draw_new(img: np.ndarray, edited: TrafficScene, i: int, cam: CameraIntrinsics, new: set[int],
              cfg: FillConfig) -> np.ndarray:
    ids, rgb, posed, _ = render_tracks(edited, i, cam, textured=new)
    out = img.astype(np.float32)
    for t, T in posed:
        if t.track_id not in new:
            continue
        poly = footprint_polygon(t, T, cam, 0.15)
        if poly is None:
            continue
        shadow = np.zeros(ids.shape, np.float32)
        cv2.fillPoly(shadow, [np.round(poly).astype(np.int32)], 1.0)
        size = max(2.0, 0.08 * float(np.ptp(poly[:, 0])))
        shadow = cv2.GaussianBlur(shadow, (0, 0), size)
        out *= 1.0 - cfg.contact_shadow * shadow[..., None]
        m = ids == t.track_id
        if not m.any():
            continue
        colour = rgb[m].astype(np.float32)
        if _is_model_look(t):  # the prior's look: scaled to the frame's exposure
            under = (shadow > 0.05).astype(np.uint8)
            ring = (cv2.dilate(under, np.ones((15, 15), np.uint8)) > 0) & ~(under > 0) & (ids == 0)
            road = float(np.median(img[ring].mean(axis=1))) if ring.sum() > 20 else ROAD_GREY
            colour *= float(np.clip(road / ROAD_GREY, 0.5, 1.6))
        out[m] = colour
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def _is_model_look(t: Track) -> bool:
    """A texture filled entirely from the prior, never observed (scenes.edit.model_asset's)."""
    if t.texture is None:
        return True
    return not np.asarray(t.texture.confidence).any() and bool(np.all(np.asarray(t.texture.source) == 4))


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio (dB, peak 255) of two equally long pixel arrays (NaN when empty)."""
    if np.asarray(a).size == 0:
        return float("nan")
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0 ** 2 / mse)


# ------------------------------------------------------------------------------------------------
# Measuring the background fill on a synthetic clip
# ------------------------------------------------------------------------------------------------


def clip_scene(world) -> TrafficScene:
    """The ground-truth TrafficScene of a :class:`synth.video.ClipWorld`: every agent as a
    track (id = agent index + 1) over the frames where it is in view, with the rendered mesh."""
    from core.geometry import quat_from_matrix, rot_z
    from core.types import VehicleTexture
    from synth import layout as lay
    from synth.sample import pose_in_view

    cfg = world.cfg
    cam = cfg.rig.intrinsics
    n = cfg.frames
    poses = np.stack([world.T_world_from_cam(f) for f in range(n)])
    tracks = []
    for k, ag in enumerate(world.agents):
        frames, trans, quats = [], [], []
        for f in range(n):
            x, y, yaw, v = world.states[f, k]
            p = lay.Placement(float(x), float(y), float(yaw), float(ag.spec.dims[0]), float(ag.spec.dims[1]),
                              "parked" if ag.parked else "moving", float(v), None, {"index": k})
            if pose_in_view(ag.spec, p, invert_T(poses[f]), cam) is None:
                continue
            frames.append(f)
            trans.append([x, y, 0.0])
            quats.append(quat_from_matrix(rot_z(float(yaw))))
        if not frames:
            continue
        grey = np.full((8, 8, 3), 128, np.uint8)
        tracks.append(Track(
            track_id=k + 1, frame_indices=np.array(frames), times_s=np.array(frames) / cfg.fps,
            translations=np.array(trans), quaternions_xyzw=np.array(quats), observed=np.ones(len(frames), bool),
            vehicle_type=ag.spec.vehicle_type,
            shape_coeffs=np.zeros(1, np.float32) if ag.spec.coeffs is None else np.asarray(ag.spec.coeffs),
            dimensions_lwh=np.asarray(ag.spec.dims, np.float32), mesh=ag.spec.mesh,
            texture=VehicleTexture(atlas=grey, confidence=np.ones((8, 8), np.float32), source=np.ones((8, 8), np.uint8)),
            confidence=1.0))
    return TrafficScene(fps=cfg.fps, frame_indices=np.arange(n), camera=cam, T_world_from_cam=poses,
                        tracks=tuple(tracks), ground_z=0.0, source=f"synthetic clip seed {cfg.seed}")


@dataclass(frozen=True)
class FillMeasurement:
    vehicle: int
    """Track id (agent index + 1) of the removed vehicle."""
    frames: int
    """Frames where it was visible."""
    region_px: int
    """Pixels filled, over all those frames."""
    from_neighbours: float
    """Share of them taken from neighbouring frames (the rest inpainted)."""
    psnr_db: float
    """PSNR of the filled region against the clip rendered without the vehicle."""
    psnr_inpaint_only_db: float
    """The same with OpenCV inpainting of the whole region (no neighbouring frames)."""
    psnr_unedited_db: float
    """The same for the unedited frames (vehicle still there): what the fill starts from."""
    psnr_vehicle_px_db: float
    """PSNR over the vehicle's own silhouette pixels only."""

    def to_json(self) -> dict:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def measure_fill(seed: int = 0, frames: int = 40, fps: float = 10.0, ego_motion: bool = False,
                 camera: str = "kitti", vehicle: int | None = None, cfg: FillConfig = FillConfig(),
                 model_factory=None) -> FillMeasurement:
    """Render the synthetic clip ``seed`` with and without one vehicle (``vehicle``: agent index + 1;
    default the moving one covering most pixels), remove it from the ground-truth scene with
    :func:`render_over`, and compare the filled region with the true background."""
    from scenes.edit import remove
    from synth.dataset import camera_rig, default_model_factory
    from synth.video import ClipWorld, VideoConfig

    vcfg = VideoConfig(camera_rig(camera), seed, frames, fps, ego_motion)
    world = ClipWorld((model_factory or default_model_factory)(), vcfg)
    with_rgb, inst, counts = [], [], {}
    for f in progress(range(frames), total=frames, desc="render", unit="frame"):
        s = world.render_frame(f)
        with_rgb.append(np.asarray(s.rgb))
        lab = np.zeros(s.labels.instance.shape, np.int32)
        for v in s.vehicles:
            k = int(v.placement.extra["index"])
            lab[s.labels.instance == v.instance_id] = k + 1
            counts[k + 1] = counts.get(k + 1, 0) + int(v.visible_px)
        inst.append(lab)
    if vehicle is None:
        moving = {k: c for k, c in counts.items() if not world.agents[k - 1].parked}
        if not moving:
            raise InputError(f"clip seed {seed} has no moving vehicle in view")
        vehicle = max(moving, key=moving.get)
    if vehicle not in counts:
        raise InputError(f"vehicle {vehicle} is never visible in clip seed {seed}")
    scene = clip_scene(world)
    edited = remove(scene, vehicle)
    k = vehicle - 1
    world.agents = [a for j, a in enumerate(world.agents) if j != k]
    world.states = np.delete(world.states, k, axis=1)
    truth = [np.asarray(world.render_frame(f).rgb) for f in progress(range(frames), total=frames, desc="render without",
                                                                      unit="frame")]
    got, want, inp, orig, veh_got, veh_want = [], [], [], [], [], []
    inpainted = total = used = 0
    for f, (img, hole, left) in enumerate(render_over(with_rgb, scene, edited, cfg)):
        if not (inst[f] == vehicle).any():
            continue
        used += 1
        got.append(img[hole])
        want.append(truth[f][hole])
        orig.append(with_rgb[f][hole])
        inp.append(cv2.inpaint(with_rgb[f], hole.astype(np.uint8), cfg.inpaint_radius, cv2.INPAINT_TELEA)[hole])
        vm = inst[f] == vehicle
        veh_got.append(img[vm])
        veh_want.append(truth[f][vm])
        total += int(hole.sum())
        inpainted += int(left.sum())
    cat = np.concatenate
    return FillMeasurement(
        vehicle=int(vehicle), frames=used, region_px=total, from_neighbours=1.0 - inpainted / max(total, 1),
        psnr_db=psnr(cat(got), cat(want)), psnr_inpaint_only_db=psnr(cat(inp), cat(want)),
        psnr_unedited_db=psnr(cat(orig), cat(want)), psnr_vehicle_px_db=psnr(cat(veh_got), cat(veh_want)))


# ------------------------------------------------------------------------------------------------
# The command: video + capture + edits -> edited video
# ------------------------------------------------------------------------------------------------


def check_video_output(path: str | os.PathLike, overwrite: bool) -> Path:
    from core.fsio import check_output_file

    p = Path(path)
    if p.suffix.lower() != ".mp4":
        raise InputError(f"--out {p}: the edited video is an H.264 .mp4; give a name ending in .mp4")
    return check_output_file(p, overwrite=overwrite)


def read_scene_frames(video: str | os.PathLike, scene: TrafficScene) -> list[np.ndarray]:
    """The video's frames of ``scene.frame_indices`` (RGB), checked against the capture's camera."""
    from core.frames import FrameReader

    reader = FrameReader(video)
    want = {int(f): k for k, f in enumerate(scene.frame_indices)}
    out: list[np.ndarray | None] = [None] * len(want)
    cam = scene.camera
    for index, _, rgb in reader:
        k = want.get(int(index))
        if k is None:
            continue
        if rgb.shape[:2] != (cam.height, cam.width):
            raise InputError(f"{video}: frames are {rgb.shape[1]}x{rgb.shape[0]}, the capture's camera "
                             f"{cam.width}x{cam.height}; give the video the capture was made from")
        out[k] = rgb
        if all(o is not None for o in out):
            break
    missing = [int(scene.frame_indices[k]) for k, o in enumerate(out) if o is None]
    if missing:
        raise InputError(f"{video}: has no frame {missing[0]} of the capture ({len(missing)} missing); "
                         "give the video the capture was made from")
    return out


def write_video(path: Path, frames, fps: float, total: int) -> Path:
    """H.264 yuv420p .mp4 (odd sizes padded by one black row/column), written atomically."""
    import imageio_ffmpeg

    from core.fsio import atomic_path

    writer = None
    with atomic_path(path) as tmp:
        try:
            for img in progress(frames, total=total, desc="render-over", unit="frame"):
                h, w = img.shape[:2]
                if writer is None:
                    writer = imageio_ffmpeg.write_frames(
                        str(tmp), (w + w % 2, h + h % 2), fps=float(fps), codec="libx264", pix_fmt_out="yuv420p",
                        quality=None, macro_block_size=1, ffmpeg_log_level="error",
                        output_params=["-crf", "18", "-f", "mp4", "-movflags", "+faststart"])
                    writer.send(None)
                if h % 2 or w % 2:
                    pad = np.zeros((h + h % 2, w + w % 2, 3), np.uint8)
                    pad[:h, :w] = img
                    img = pad
                writer.send(np.ascontiguousarray(img))
        finally:
            if writer is not None:
                writer.close()
    return path


def render_over_video(video: str | os.PathLike, capture: str | os.PathLike, edits_path: str | os.PathLike,
                      out: str | os.PathLike, allow_overlap: bool = False, overwrite: bool = False,
                      cfg: FillConfig = FillConfig(), frames_dir: str | os.PathLike | None = None) -> dict:
    """``permo scene render-over``: every input checked before the frames are read; returns a summary.
    ``frames_dir``: also write each edited frame as PNG there."""
    from core.fsio import check_inputs_outputs, check_output_dir
    from scenes.capture_file import read_scene_file
    from scenes.edit import apply_edits, track_ids
    from scenes.edit_file import load_edits

    # By path and inode: --out onto the source video, or --frames-dir onto its frame folder, destroys it.
    check_inputs_outputs({"VIDEO": video, "CAPTURE": capture, "--edits": edits_path},
                         {"--out": out, "--frames-dir": frames_dir})
    out = check_video_output(out, overwrite)
    if frames_dir is not None:
        check_output_dir(frames_dir)
    edits = load_edits(edits_path)
    scene = read_scene_file(capture)
    ed = apply_edits(scene, edits, allow_overlap=allow_overlap)
    check_renderable(scene, ed.scene)
    frames = read_scene_frames(video, scene)
    gone, new = changed_tracks(scene, ed.scene)
    stats = {"filled_px": 0, "inpainted_px": 0}
    fdir = None
    if frames_dir is not None:
        from core.fsio import ensure_dir

        fdir = ensure_dir(frames_dir)

    def frames_out():
        for k, (img, hole, left) in enumerate(render_over(frames, scene, ed.scene, cfg)):
            stats["filled_px"] += int(hole.sum())
            stats["inpainted_px"] += int(left.sum())
            if fdir is not None:
                from core.fsio import write_bytes_atomic

                _, png = cv2.imencode(".png", img[:, :, ::-1])
                write_bytes_atomic(fdir / f"{int(scene.frame_indices[k]):06d}.png", png.tobytes())
            yield img

    write_video(out, frames_out(), scene.fps, len(frames))
    return {"out": str(out), "frames": len(frames), "tracks_before": track_ids(scene), "tracks_after": track_ids(ed.scene),
            "removed_or_changed": sorted(gone), "drawn": sorted(new), **stats}
