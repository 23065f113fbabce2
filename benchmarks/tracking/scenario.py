"""Scripted traffic scenarios with ground truth and noisy detections, and the end-to-end measurement
of the tracker on them (``measure_scenario``): the numbers the tracking targets refer to.

World frame Z up; the road runs along +X. The camera is 1.6 m above the ground looking along +X,
static or driving along the road (ego motion). Each vehicle follows a scripted path (parked,
straight, turning, crossing); a detection is produced where the vehicle is in the camera's view,
with Gaussian position and yaw noise, missed detections, 180-degree yaw flips, and one-frame false
positives.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from benchmarks.tracking.metrics import TrackingMetrics, evaluate
from core.geometry import R_WORLD_FROM_CAM_LEVEL
from core.types import CameraIntrinsics, Track, VehicleMesh
from perceive.formats.kitti_tracking import KittiTrackingRow, pose_row, row_T_cam_from_vehicle, tracks_to_rows
from tracking.config import DEFAULT, TrackerConfig
from tracking.finalize import finalize
from tracking.tracker import Tracker
from tracking.types import T_from_xyz_yaw, TrackObservation

CAMERA = CameraIntrinsics(fx=721.5, fy=721.5, cx=609.6, cy=172.9, width=1242, height=375)
"""KITTI-like intrinsics used for the 2D boxes."""


@dataclass(frozen=True)
class ScriptedVehicle:
    """One vehicle's ground truth: a pose function of time over [t_start, t_end]."""

    vid: int
    kind: str
    """'parked', 'straight', 'turning' or 'crossing'."""
    pose: Callable[[float], tuple[np.ndarray, float]]
    """t -> (position (3,), yaw)."""
    t_start: float
    t_end: float
    dims_lwh: np.ndarray = field(default_factory=lambda: np.array([4.4, 1.8, 1.5]))
    shape_coeffs: np.ndarray = field(default_factory=lambda: np.zeros(4))
    vehicle_type: str = "notchback"


@dataclass(frozen=True)
class NoiseModel:
    pos_std_m: float = 0.3
    """Per-axis (X, Y) position noise, metres."""
    z_std_m: float = 0.05
    yaw_std_deg: float = 5.0
    miss_rate: float = 0.10
    flip_rate: float = 0.05
    false_positive_rate: float = 0.05
    """Probability per frame of one spurious one-frame detection."""
    box_std_px: float = 3.0


@dataclass(frozen=True)
class Scenario:
    fps: float
    frame_indices: np.ndarray
    times_s: np.ndarray
    T_world_from_cam: np.ndarray
    """(N, 4, 4) camera poses."""
    vehicles: tuple[ScriptedVehicle, ...]
    observations: tuple[tuple[TrackObservation, ...], ...]
    """Per frame, the noisy detections (payload = vehicle id, -1 for false positives)."""
    gt_rows: tuple[KittiTrackingRow, ...]
    """Ground truth of the vehicles in view, KITTI rows in each frame's camera frame."""
    camera: CameraIntrinsics = CAMERA
    max_depth_m: float = 60.0
    """View: depth in (2, max_depth_m] metres and inside the image."""


def camera_pose(t: float, ego_speed: float, ego_yaw_rate: float = 0.0) -> np.ndarray:
    """(4, 4) T_world_from_cam of a camera 1.6 m up, driving along +X (optionally turning slowly)."""
    yaw = ego_yaw_rate * t
    if abs(ego_yaw_rate) < 1e-9:
        pos = np.array([ego_speed * t, 0.0, 1.6])
    else:
        r = ego_speed / ego_yaw_rate
        pos = np.array([r * np.sin(yaw), r * (1 - np.cos(yaw)), 1.6])
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = Rz @ R_WORLD_FROM_CAM_LEVEL
    T[:3, 3] = pos
    return T


def _straight(p0, yaw, speed):
    p0 = np.asarray(p0, dtype=np.float64)
    d = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    return lambda t: (p0 + d * speed * t, yaw)


def _turning(p0, yaw0, speed, yaw_rate, t_turn, turn_angle=np.pi / 2):
    """Straight until ``t_turn``, then a constant-rate turn by ``turn_angle``, then straight again."""
    p0 = np.asarray(p0, dtype=np.float64)
    t_arc = abs(turn_angle / yaw_rate)

    def heading(y):
        return np.array([np.cos(y), np.sin(y), 0.0])

    def pose(t):
        if t <= t_turn:
            return p0 + speed * t * heading(yaw0), yaw0
        p1 = p0 + speed * t_turn * heading(yaw0)
        tau = min(t - t_turn, t_arc)
        yaw = yaw0 + yaw_rate * tau
        r = speed / yaw_rate
        p2 = p1 + np.array([r * (np.sin(yaw) - np.sin(yaw0)), -r * (np.cos(yaw) - np.cos(yaw0)), 0.0])
        return p2 + speed * max(t - t_turn - t_arc, 0.0) * heading(yaw), yaw
    return pose


def default_vehicles(ego_speed: float, duration: float) -> tuple[ScriptedVehicle, ...]:
    """Ten vehicles that stay in view of a camera moving at ``ego_speed`` along +X for a while:
    three parked, three straight (both directions), two turning, two crossing each other's path."""
    e = ego_speed
    V = []

    def add(kind, pose, t0, t1, dims=(4.4, 1.8, 1.5), vtype="notchback"):
        vid = len(V) + 1
        coeffs = np.array([0.1 * vid, -0.05 * vid, 0.3, 0.0])
        V.append(ScriptedVehicle(vid, kind, pose, t0, t1, np.array(dims), coeffs, vtype))

    # parked on the right kerb and the left kerb
    add("parked", _straight([18 + 0.5 * e * 10, -5.0, 0.0], 0.0, 0.0), 0.0, duration)
    add("parked", _straight([30 + 1.0 * e * 10, 5.5, 0.0], np.pi, 0.0), 0.0, duration, (4.8, 1.9, 1.7), "suv")
    add("parked", _straight([24 + 1.5 * e * 10, -5.2, 0.0], np.pi / 2, 0.0), 0.0, duration, (3.9, 1.7, 1.5), "hatchback")
    # same direction, ahead, slightly faster / slower than the ego vehicle
    add("straight", _straight([15.0, -1.8, 0.0], 0.0, e + 1.5), 0.0, duration)
    add("straight", _straight([35.0, 1.8, 0.0], 0.0, max(e - 1.0, 3.0)), 0.0, duration, (5.2, 2.0, 2.0), "van")
    # oncoming
    add("straight", _straight([40.0 + 2.0 * e * 10, 1.9, 0.0], np.pi, 9.0), 0.0, duration, (4.6, 1.8, 1.45), "coupe")
    # turning into a side road and out of one
    add("turning", _turning([20.0, 1.8, 0.0], 0.0, e + 2.0, 0.35, 4.0), 0.0, duration, (4.5, 1.85, 1.6), "mpv")
    add("turning", _turning([45.0 + 0.6 * e * 10, -12.0, 0.0], np.pi / 2, 5.0, -0.3, 1.5, np.pi / 2), 0.0, duration,
        (5.3, 1.9, 1.8), "pickup")
    # two vehicles crossing the road at an intersection, 0.7 s apart
    xc = 28.0 + 3.1 * e
    add("crossing", _straight([xc - 1.0, -25.0, 0.0], np.pi / 2, 8.0), 0.0, duration)
    add("crossing", _straight([xc + 1.5, 25.0, 0.0], -np.pi / 2, 8.0), -0.7, duration)
    return tuple(V)


def in_view(T_cam_from_vehicle: np.ndarray, max_depth_m: float, camera: CameraIntrinsics) -> bool:
    p = T_cam_from_vehicle[:3, 3]
    if not (2.0 < p[2] <= max_depth_m):
        return False
    u = camera.fx * p[0] / p[2] + camera.cx
    return -0.05 * camera.width <= u <= 1.05 * camera.width


def make_scenario(n_frames: int = 200, fps: float = 10.0, ego_speed: float = 0.0, seed: int = 0,
                  noise: NoiseModel = NoiseModel(), vehicles: tuple[ScriptedVehicle, ...] | None = None,
                  max_depth_m: float = 60.0, camera: CameraIntrinsics = CAMERA) -> Scenario:
    """A scenario with ground truth and noisy detections (deterministic for a seed)."""
    rng = np.random.default_rng(seed)
    times = np.arange(n_frames) / fps
    vehicles = default_vehicles(ego_speed, n_frames / fps) if vehicles is None else vehicles
    T_wc = np.stack([camera_pose(t, ego_speed) for t in times])
    obs_all, gt = [], []
    for f, t in enumerate(times):
        T_cw = np.linalg.inv(T_wc[f])
        obs = []
        for v in vehicles:
            if not (v.t_start <= t <= v.t_end):
                continue
            pos, yaw = v.pose(t - v.t_start) if v.t_start < 0 else v.pose(t)
            T_wv = T_from_xyz_yaw(pos, yaw)
            T_cv = T_cw @ T_wv
            if not in_view(T_cv, max_depth_m, camera):
                continue
            row = pose_row(f, v.vid, T_cv, v.dims_lwh, "Van" if v.vehicle_type == "van" else "Car", camera)
            if not row.has_box:
                continue
            gt.append(row)
            if rng.random() < noise.miss_rate:
                continue
            npos = pos + np.array([rng.normal(0, noise.pos_std_m), rng.normal(0, noise.pos_std_m),
                                   rng.normal(0, noise.z_std_m)])
            nyaw = yaw + np.radians(rng.normal(0, noise.yaw_std_deg))
            if rng.random() < noise.flip_rate:
                nyaw += np.pi
            box = row.bbox_xyxy + rng.normal(0, noise.box_std_px, 4)
            obs.append(TrackObservation(
                T_world_from_vehicle=T_from_xyz_yaw(npos, nyaw), confidence=float(rng.uniform(0.6, 1.0)),
                box_xyxy=box, shape_coeffs=v.shape_coeffs + rng.normal(0, 0.2, len(v.shape_coeffs)),
                dimensions_lwh=v.dims_lwh + rng.normal(0, 0.1, 3), vehicle_type=v.vehicle_type, payload=v.vid))
        if rng.random() < noise.false_positive_rate:
            depth, lateral = rng.uniform(8, 40), rng.uniform(-10, 10)
            p_cam = np.array([lateral, 1.6, depth])
            p_w = T_wc[f][:3, :3] @ p_cam + T_wc[f][:3, 3]
            obs.append(TrackObservation(T_world_from_vehicle=T_from_xyz_yaw(p_w, rng.uniform(-np.pi, np.pi)),
                                        confidence=float(rng.uniform(0.3, 0.7)), vehicle_type="notchback",
                                        payload=-1))
        rng.shuffle(obs)
        obs_all.append(tuple(obs))
    return Scenario(fps, np.arange(n_frames), times, T_wc, tuple(vehicles), tuple(obs_all), tuple(gt), camera,
                    max_depth_m)


def run_tracker(scenario: Scenario, config: TrackerConfig = DEFAULT,
                mesh_fn: Callable[[np.ndarray], VehicleMesh] | None = None) -> tuple[Track, ...]:
    """Track a scenario's detections and finalize the tracks."""
    tr = Tracker(config)
    for f, t, obs in zip(scenario.frame_indices, scenario.times_s, scenario.observations):
        tr.update(list(obs), int(f), float(t))
    return finalize(tr, mesh_fn or box_mesh)


def box_mesh(shape_coeffs: np.ndarray) -> VehicleMesh:
    """A 12-triangle box standing in for the vehicle model's mesh (tests and scripted scenarios)."""
    l, w, h = 4.4, 1.8, 1.5
    xs, ys, zs = np.meshgrid([-l / 2, l / 2], [-w / 2, w / 2], [0.0, h], indexing="ij")
    v = np.stack([xs.ravel(), ys.ravel(), zs.ravel()], axis=1)  # index = 4 i + 2 j + k
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = np.array([[a, b, c] for a, b, c, d in quads] + [[a, c, d] for a, b, c, d in quads])
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    uv_faces = np.array([[0, 1, 2]] * 6 + [[0, 2, 3]] * 6)
    return VehicleMesh(vertices=v, faces=faces, face_part=np.full(len(faces), 13), uv=uv, uv_faces=uv_faces)


def measure_scenario(n_frames: int = 200, ego_speed: float = 0.0, seed: int = 0, config: TrackerConfig = DEFAULT,
                     noise: NoiseModel = NoiseModel(), similarity: str = "bev", max_range_m: float = 30.0
                     ) -> TrackingMetrics:
    """Make a scenario, track it, and score the result (MOTA, IDF1, HOTA, trajectory RMS)."""
    sc = make_scenario(n_frames=n_frames, ego_speed=ego_speed, seed=seed, noise=noise)
    tracks = run_tracker(sc, config)
    pred = tracks_to_rows(tracks, sc.T_world_from_cam, sc.camera, max_depth_m=None)
    pred = [r for r in pred if in_view(row_T_cam_from_vehicle(r), sc.max_depth_m, sc.camera)]
    return evaluate(list(sc.gt_rows), pred, similarity=similarity, max_range_m=max_range_m)
