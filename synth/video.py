"""Synthetic traffic clips: vehicles on kinematic-bicycle trajectories, optional moving ego camera.

Each agent follows a path (lane centre line, a lane change, a turn at the crossing road) with a
pure-pursuit steering controller and a speed controller (desired speed, giving way to whatever
vehicle its path runs into first, stopping at the stop line while the light is red), integrated with the kinematic bicycle model::

    x' = v cos(yaw), y' = v sin(yaw), yaw' = v tan(delta) / wheelbase, v' = a
    |delta| <= 0.55 rad, |delta'| <= 0.8 rad/s, -6 <= a <= 2.5 m/s^2

Parked cars stay put. The simulation is fully determined by the seed; frames are then rendered
like single images (same layout, one sample per frame) and encoded to ``video.mp4`` (H.264).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError
from core.fsio import atomic_path, ensure_dir, write_text_atomic
from core.geometry import invert_T, transform_points
from core.log import get_logger, progress
from synth import LAYOUT_VERSION
from synth import background as bgm
from synth import kitti_export as kx
from synth import layout as lay
from synth.dataset import (
    CameraRig,
    camera_rig,
    default_model_factory,
    is_complete,
    remove_stale_temporaries,
    rig_json,
    stem,
    write_sample,
)
from synth.render import SensorSetup, draw_camera_response
from synth.sample import (
    Sample,
    ShapeSource,
    T_world_from_cam,
    pose_in_view,
    render_annotated,
    sample_rng,
)

log = get_logger(__name__)

MAX_STEER = 0.55
MAX_STEER_RATE = 0.8
A_MIN, A_MAX = -6.0, 2.5
SUBSTEPS = 4


@dataclass
class Agent:
    spec: object
    path: np.ndarray
    """(P, 2) dense polyline the agent follows (world x, y)."""
    x: float
    y: float
    yaw: float
    v: float
    v_des: float
    wheelbase: float
    parked: bool = False
    stops_at: float | None = None
    """x of the stop line this agent obeys (ego-direction lanes), or None."""
    delta: float = 0.0
    history: list = field(default_factory=list)
    centre_behind_m: float = 0.0
    """How far the footprint's centre lies behind (x, y) along the heading (the ego: its position is
    the camera's, ahead of the car's centre)."""


def _lane_path(y0: float, x0: float, x1: float, direction: int, change_at: float | None = None,
               y1: float | None = None) -> np.ndarray:
    xs = np.arange(x0, x1, 0.5) if direction > 0 else np.arange(x1, x0, -0.5)
    ys = np.full(len(xs), y0)
    if change_at is not None and y1 is not None:
        s = 1 / (1 + np.exp(-(xs - change_at) * direction / 4.0))
        ys = y0 + (y1 - y0) * s
    return np.stack([xs, ys], 1)


def _turn_path(y_lane: float, x_turn: float, y_out_dir: int, radius: float, x_start: float) -> np.ndarray:
    """Straight along +x in lane y_lane until x_turn, a quarter circle, then straight along +/-y."""
    a = np.stack([np.arange(x_start, x_turn, 0.5), np.full(int(np.ceil((x_turn - x_start) / 0.5)), y_lane)], 1)
    th = np.linspace(0, np.pi / 2, 30)
    cy = y_lane + y_out_dir * radius
    arc = np.stack([x_turn + radius * np.sin(th), cy - y_out_dir * radius * np.cos(th)], 1)
    end = arc[-1]
    b = np.stack([np.full(120, end[0]), end[1] + y_out_dir * np.arange(0.5, 60.5, 0.5)], 1)
    return np.concatenate([a, arc, b])


def pure_pursuit(ag: Agent, lookahead: float) -> float:
    d = np.hypot(ag.path[:, 0] - ag.x, ag.path[:, 1] - ag.y)
    i = int(np.argmin(d))
    ahead = ag.path[i:]
    dist = np.hypot(ahead[:, 0] - ag.x, ahead[:, 1] - ag.y)
    j = int(np.argmax(dist >= lookahead)) if np.any(dist >= lookahead) else len(ahead) - 1
    tx, ty = ahead[j]
    alpha = np.arctan2(ty - ag.y, tx - ag.x) - ag.yaw
    alpha = (alpha + np.pi) % (2 * np.pi) - np.pi
    return float(np.arctan2(2 * ag.wheelbase * np.sin(alpha), max(lookahead, 1e-3)))


# Car following looks along each agent's own path: the first point of it where the agent's footprint
# (half its width, plus CLEARANCE_M) would touch another vehicle's footprint is the conflict ahead.
# A leader-in-my-lane rule let turning, lane-changing and crossing vehicles run into each other, and
# the generated ground truth then had vehicles overlapping in 3D, which no capture may export.
CLEARANCE_M = 0.3
FOLLOW_GAP_M, FOLLOW_HEADWAY_S = 2.0, 1.5


def rectangle_distance(points: np.ndarray, x: float, y: float, yaw: float, half_lw: np.ndarray) -> np.ndarray:
    """(P,) distance (m) of BEV ``points`` (P, 2) from the rectangle of half length and width
    ``half_lw`` centred at (x, y) with heading ``yaw``; 0 inside it."""
    c, s = np.cos(yaw), np.sin(yaw)
    d = points - (x, y)
    local = np.stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c], 1)
    out = np.maximum(np.abs(local) - half_lw, 0.0)
    return np.hypot(out[:, 0], out[:, 1])


def _path_ahead(ag, length_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (P, 2), distance along (P,), heading (P,)) of the agent's path from its position on,
    ``length_m`` of it (at least its position)."""
    d = np.hypot(ag.path[:, 0] - ag.x, ag.path[:, 1] - ag.y)
    j = int(np.argmin(d))
    pts = np.concatenate([[[ag.x, ag.y]], ag.path[j + 1:]])
    seg = np.diff(pts, axis=0)
    along = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    heading = np.concatenate([[ag.yaw], np.arctan2(seg[:, 1], seg[:, 0])])
    keep = along <= length_m
    return pts[keep], along[keep], heading[keep]


def _zone(ag, horizon_s: float, spacing_m: float = 1.0) -> list[tuple[float, float, float]]:
    """Footprint centres (x, y, heading) the agent occupies now and over the next ``horizon_s`` at
    its speed: where another vehicle must not plan to be."""
    back = ag.centre_behind_m
    here = [(ag.x - back * np.cos(ag.yaw), ag.y - back * np.sin(ag.yaw), ag.yaw)]
    if ag.parked or ag.v * horizon_s < spacing_m:
        return here
    pts, along, heading = _path_ahead(ag, ag.v * horizon_s)
    take = np.unique(np.searchsorted(along, np.arange(spacing_m, along[-1] + 1e-9, spacing_m)).clip(0, len(pts) - 1))
    return here + [(float(pts[t, 0] - back * np.cos(heading[t])), float(pts[t, 1] - back * np.sin(heading[t])),
                    float(heading[t])) for t in take]


def conflict_distances(agents: list, lookahead_s: float = 2.5, lookahead_min_m: float = 8.0,
                       horizon_s: float = 1.5) -> np.ndarray:
    """(A, A) distance (m) along agent i's path, from its position, to where its centre line comes
    within half its width (plus CLEARANCE_M) of where agent k is or will be over ``horizon_s`` at
    its speed (:func:`_zone`); inf where it does not within i's lookahead (``lookahead_min_m`` +
    ``lookahead_s`` x speed) or where i does not drive. Looking at where the other will be, not only
    where it is, lets a vehicle give way before a crossing or turning one cuts in front of it."""
    n = len(agents)
    S = np.full((n, n), np.inf)
    zones = [_zone(a, horizon_s) for a in agents]
    for i, ag in enumerate(agents):
        if ag.parked:
            continue
        ahead, along, _ = _path_ahead(ag, lookahead_min_m + lookahead_s * ag.v)
        reach = float(ag.spec.dims[1]) / 2 + CLEARANCE_M
        for k, other in enumerate(agents):
            if k == i:
                continue
            half = np.asarray(other.spec.dims[:2], np.float64) / 2
            first = np.inf
            for ox, oy, oyaw in zones[k]:
                if np.hypot(ox - ag.x, oy - ag.y) > along[-1] + half.sum() + reach:
                    continue
                hit = rectangle_distance(ahead, ox, oy, oyaw, half) < reach
                if hit.any():
                    first = min(first, float(along[int(np.argmax(hit))]))
            S[i, k] = first
    return S


def front_m(ag) -> float:
    """How far the agent's front lies ahead of its (x, y): a conflict at distance s along its path
    leaves it a bumper gap of s minus this."""
    return float(ag.spec.dims[0]) / 2 - ag.centre_behind_m


def gap_ahead(S: np.ndarray, i: int, ag) -> float:
    """Bumper gap (m) of agent ``ag`` (index i of ``S``, :func:`conflict_distances`) to the nearest
    conflict it gives way at (:func:`yields_to`); inf where there is none."""
    ahead = [S[i, k] for k in range(len(S)) if yields_to(S, i, k)]
    return min(ahead) - front_m(ag) if ahead else np.inf


def yields_to(S: np.ndarray, i: int, k: int) -> bool:
    """Whether agent i gives way to agent k: k is in i's way and i is not nearer their conflict than
    k is (k does not see i, or reaches the conflict first; a tie goes to the lower index)."""
    if not np.isfinite(S[i, k]):
        return False
    return S[i, k] > S[k, i] or (S[i, k] == S[k, i] and i > k) or not np.isfinite(S[k, i])


def step(agents: list[Agent], dt: float, t: float, red: bool, obstacles: list[Agent] = ()) -> None:
    """Advance every agent by dt (sub-stepped); ``obstacles`` (a parked ego) are given way to and
    not moved."""
    h = dt / SUBSTEPS
    everyone = list(agents) + list(obstacles)
    for _ in range(SUBSTEPS):
        S = conflict_distances(everyone)
        for k, ag in enumerate(agents):
            if ag.parked:
                continue
            gap = gap_ahead(S, k, ag)
            v_target = ag.v_des
            if np.isfinite(gap):
                v_target = min(v_target, max(0.0, (gap - FOLLOW_GAP_M) / FOLLOW_HEADWAY_S))
            if red and ag.stops_at is not None:
                dx = ag.stops_at - (ag.x + ag.spec.dims[0] / 2)
                if -0.5 < dx < 40:
                    v_target = min(v_target, max(0.0, np.sqrt(max(0.0, 2 * 3.0 * (dx - 0.5)))))
            a = float(np.clip(1.2 * (v_target - ag.v), A_MIN, A_MAX))
            look = max(4.0, 1.0 * ag.v)
            d_target = float(np.clip(pure_pursuit(ag, look), -MAX_STEER, MAX_STEER))
            ag.delta += float(np.clip(d_target - ag.delta, -MAX_STEER_RATE * h, MAX_STEER_RATE * h))
            ag.x += ag.v * np.cos(ag.yaw) * h
            ag.y += ag.v * np.sin(ag.yaw) * h
            ag.yaw += ag.v * np.tan(ag.delta) / ag.wheelbase * h
            ag.v = max(0.0, ag.v + a * h)


def simulate(rng: np.random.Generator, shapes: ShapeSource, frames: int, fps: float, ego_motion: bool):
    """Road, agents (with per-frame states), ego states and the light phase for a whole clip.

    Returns (road, env, agents, states (frames, A, 4), ego_states (frames, 4), red_until): a state
    is (x, y, yaw, v) in the world frame (m, rad, m/s) at the start of each frame; the main road's
    light is red until ``red_until`` seconds (-1: never). Stages: the road, the agents (one random
    draw order, fixed by the seed), their initial overlaps removed, the ego, the integration.
    """
    road = _intersection_road(rng)
    env = bgm.sample_environment(rng)
    dt = 1.0 / fps
    T = frames * dt
    n = int(rng.integers(12, 22))
    red_until = float(rng.uniform(0.3, 0.9)) * T if rng.random() < 0.7 else -1.0
    ego_lane = 0 if road.lanes_ego == 1 else int(rng.integers(road.lanes_ego))
    ego_y = road.lane_center(ego_lane)
    ego_v = float(rng.uniform(6, 11)) if ego_motion else 0.0
    agents = []
    for _ in range(n):
        ag = _sample_agent(rng, road, shapes.sample(rng, env.night))
        if ag is not None:
            agents.append(ag)
    agents = _without_overlaps(agents, ego_y)
    ego = Agent(_EgoShape(), _lane_path(ego_y, -5, 600, 1), 0.0, ego_y, 0.0, ego_v, ego_v, 2.8,
                parked=not ego_motion, stops_at=road.stop_line_x, centre_behind_m=lay.EGO_CENTRE_BEHIND_CAMERA_M)
    _able_to_stop(agents + [ego])
    states, ego_states = _integrate(agents, ego, frames, dt, red_until, ego_motion)
    return road, env, agents, states, ego_states, red_until


def _able_to_stop(agents: list[Agent], decel_mps2: float = 3.0) -> None:
    """Slow each agent's initial speed (in place) to what lets it stop, at ``decel_mps2``, short of
    the first vehicle in its way: the clip starts in traffic that was already giving way."""
    S = conflict_distances(agents)
    for i, ag in enumerate(agents):
        gap = gap_ahead(S, i, ag)
        if np.isfinite(gap):
            ag.v = min(ag.v, float(np.sqrt(2 * decel_mps2 * max(0.0, gap - FOLLOW_GAP_M))))


class _EgoShape:
    """The ego vehicle's size (length, width, height, m) for the other agents' car following."""

    dims = np.array([4.6, 1.9, 1.5])


def _intersection_road(rng: np.random.Generator) -> lay.Road:
    """A sampled intersection road; one without a crossing road gets one 60 m ahead."""
    road = lay.sample_road(rng, "intersection")
    if road.cross_x is None:
        road = lay.Road(**{**road.__dict__, "cross_x": 60.0, "stop_line_x": 60.0 - road.lane_width - 2.0})
    return road


def _sample_agent(rng: np.random.Generator, road: lay.Road, spec) -> Agent | None:
    """One agent of vehicle ``spec``: parked at the kerb, in an ego-direction lane (possibly changing
    lanes or turning at the crossing), oncoming, or on the crossing road; None where its kind has no
    place on this road (the random draws made so far stay drawn)."""
    lw = road.lane_width
    wb = 0.6 * float(spec.dims[0])
    kind = rng.choice(["lane", "lane", "lane", "oncoming", "parked", "turn", "cross"])
    if kind == "parked" and (road.parking_right > 0 or road.parking_left > 0):
        side = -1 if road.parking_right > 0 else 1
        edge = road.y_right_edge if side < 0 else road.y_left_edge
        x = float(rng.uniform(5, 80))
        if road.cross_x is not None and abs(x - road.cross_x) < road.cross_half_width + 6:
            return None
        y = edge - side * (spec.dims[1] / 2 + 0.2)
        yaw = 0.0 if side < 0 else np.pi
        return Agent(spec, np.array([[x, y], [x + 1, y]]), x, y, yaw, 0.0, 0.0, wb, parked=True)
    if kind in ("lane", "turn") or (kind == "oncoming" and road.lanes_oncoming == 0):
        k = int(rng.integers(road.lanes_ego))
        y = road.lane_center(k)
        x = float(rng.uniform(-10, 55))
        v = float(rng.uniform(4, 13))
        if kind == "turn" and road.cross_x is not None and x < road.cross_x - road.cross_half_width - 8:
            out_dir = -1 if rng.random() < 0.5 else 1
            r = 6.0 + (k + 0.5) * lw if out_dir > 0 else 5.0
            path = _turn_path(y, road.cross_x - road.cross_half_width, out_dir, r, x - 5)
        else:
            change = None
            y1 = None
            if road.lanes_ego > 1 and rng.random() < 0.35:
                k2 = k + (1 if k + 1 < road.lanes_ego else -1)
                y1, change = road.lane_center(k2), x + float(rng.uniform(10, 40))
            path = _lane_path(y, x - 5, x + 400, 1, change, y1)
        return Agent(spec, path, x, y, 0.0, v, v, wb, stops_at=road.stop_line_x)
    if kind == "oncoming":
        k = int(rng.integers(road.lanes_oncoming))
        y = road.lane_center(-(k + 1))
        x = float(rng.uniform(10, 120))
        v = float(rng.uniform(5, 13))
        return Agent(spec, _lane_path(y, x - 400, x + 5, -1), x, y, np.pi, v, v, wb)
    # crossing road traffic (drives through while the main road has red)
    if road.cross_x is None:
        return None
    d = 1 if rng.random() < 0.5 else -1
    k = int(rng.integers(road.cross_lanes))
    x = road.cross_x + (k + 0.5) * lw * (1 if d > 0 else -1)
    y = float(-d * rng.uniform(10, 60))
    v = float(rng.uniform(5, 12))
    ys = np.arange(y, y + d * 200, d * 0.5)
    return Agent(spec, np.stack([np.full(len(ys), x), ys], 1), x, y, d * np.pi / 2, v, v, wb)


def _without_overlaps(agents: list[Agent], ego_y: float) -> list[Agent]:
    """The agents, in order, less those whose initial footprint (BEV) overlaps an earlier one or the
    ego's at (0, ``ego_y``)."""
    placer = lay.Placer((0.0, ego_y))
    kept = []
    for ag in agents:
        p = lay.Placement(ag.x, ag.y, ag.yaw, float(ag.spec.dims[0]), float(ag.spec.dims[1]), "agent")
        if placer.try_add(p):
            kept.append(ag)
    return kept


def _integrate(agents: list[Agent], ego: Agent, frames: int, dt: float, red_until: float, ego_motion: bool
               ) -> tuple[np.ndarray, np.ndarray]:
    """(states (frames, A, 4), ego_states (frames, 4)): (x, y, yaw, v) of every agent and the ego at
    the start of each frame, stepping them (the ego only with ``ego_motion``) by ``dt`` in place."""
    states = np.zeros((frames, len(agents), 4))
    ego_states = np.zeros((frames, 4))
    for f in range(frames):
        t = f * dt
        for k, ag in enumerate(agents):
            states[f, k] = (ag.x, ag.y, ag.yaw, ag.v)
        ego_states[f] = (ego.x, ego.y, ego.yaw, ego.v)
        red = t < red_until
        # A parked ego is in the road all the same: the traffic behind the camera must not drive through it.
        step(agents + ([ego] if ego_motion else []), dt, t, red, obstacles=[] if ego_motion else [ego])
    return states, ego_states


@dataclass(frozen=True)
class VideoConfig:
    rig: CameraRig
    seed: int
    frames: int
    fps: float
    ego_motion: bool
    heavy_share: float = 0.0
    """Share of the clip's vehicles drawn from the heavy templates (trucks and buses)."""


class ClipWorld:
    """Everything a clip's frames need, rebuilt identically from (seed, options) in every process."""

    def __init__(self, model, cfg: VideoConfig):
        self.cfg = cfg
        self.shapes = ShapeSource(model, heavy_share=cfg.heavy_share)
        self.kp = tuple(getattr(model.template, "keypoint_names", ()))
        rng = sample_rng(cfg.seed, 10**9)
        (self.road, self.env, self.agents, self.states, self.ego_states,
         self.red_until) = simulate(rng, self.shapes, cfg.frames, cfg.fps, cfg.ego_motion)
        x_end = 400.0 + (self.ego_states[-1, 0] if cfg.ego_motion else 0.0)
        self.bg = bgm.build_background(rng, self.road, -30.0, x_end)
        self.cam_yaw = float(rng.normal(0, np.radians(2)))
        # Lens and exposure are properties of the clip: a static camera must not flicker in focus,
        # brightness or vignetting. Motion blur follows the camera's own motion (sensor_setup).
        self.defocus_px = round(float(rng.uniform(0.3, 1.0)), 4) if rng.random() < 0.6 else 0.5
        self.shutter_s = float(rng.uniform(0.002, 0.012))
        self.gain = float(rng.uniform(0.8, 1.25))
        self.vignetting = round(float(rng.uniform(0.0, 0.25)), 4)
        self.response = draw_camera_response(rng)

    def T_world_from_cam(self, f: int) -> np.ndarray:
        ex, ey, eyaw, _ = self.ego_states[f]
        rig = self.cfg.rig
        return T_world_from_cam(ex + 1.5, ey, rig.height_m, eyaw + self.cam_yaw, np.radians(rig.pitch_deg), 0.0)

    def image_motion_px(self, f: int) -> np.ndarray:
        """Mean image displacement (dx, dy) in pixels per frame of scene points 20 m ahead, from the
        camera motion around frame ``f`` (zero for a static camera; the radial flow of pure forward
        motion averages out, rotation and sideways motion do not)."""
        n = self.cfg.frames
        if n < 2:
            return np.zeros(2)
        f0, f1 = (f, f + 1) if f + 1 < n else (f - 1, f)
        cam = self.cfg.rig.intrinsics
        u, v = np.meshgrid(np.linspace(0.1, 0.9, 3) * cam.width, np.linspace(0.1, 0.9, 3) * cam.height)
        rays = np.stack([(u.ravel() - cam.cx) / cam.fx, (v.ravel() - cam.cy) / cam.fy, np.ones(u.size)], 1)
        X = transform_points(self.T_world_from_cam(f0), rays * 20.0)
        Xc = transform_points(invert_T(self.T_world_from_cam(f1)), X)
        p = Xc[:, :2] / Xc[:, 2:3] * [cam.fx, cam.fy] + [cam.cx, cam.cy]
        return (p - np.stack([u.ravel(), v.ravel()], 1)).mean(0)

    def sensor_setup(self, f: int) -> SensorSetup:
        """The clip's gain, defocus and vignetting, with a motion streak as long as the image moves
        while the shutter is open (none while the camera stands still)."""
        dx, dy = self.image_motion_px(f) * self.shutter_s * self.cfg.fps
        length = float(np.hypot(dx, dy))
        if length >= 1.5:
            blur = {"kind": "motion", "length_px": 2 * round(length / 2) + 1,
                    "angle_rad": round(float(np.arctan2(dy, dx)), 4), "sigma_px": self.defocus_px}
        else:
            blur = {"kind": "gaussian", "sigma_px": self.defocus_px}
        return SensorSetup(gain=self.gain, blur=blur, vignetting=self.vignetting, **self.response)

    def render_frame(self, f: int) -> Sample:
        cfg, cam = self.cfg, self.cfg.rig.intrinsics
        Twc = self.T_world_from_cam(f)
        Tcw = invert_T(Twc)
        vehicles = []
        for k, ag in enumerate(self.agents):
            x, y, yaw, v = self.states[f, k]
            p = lay.Placement(float(x), float(y), float(yaw), float(ag.spec.dims[0]), float(ag.spec.dims[1]),
                              "parked" if ag.parked else "moving", float(v), None, {"index": k})
            posed = pose_in_view(ag.spec, p, Tcw, cam)
            if posed is not None:
                vehicles.append((ag.spec, p, *posed))
        rgb, labels, vl, sinfo = render_annotated(self.shapes, cfg.rig, vehicles, Twc, self.bg, self.env, self.road,
                                                  sample_rng(cfg.seed, f), self.sensor_setup(f))
        return Sample(index=f, seed=cfg.seed, rig=cfg.rig, rgb=rgb, labels=labels, vehicles=vl, T_world_from_cam=Twc,
                      road=self.road, scenario="video", env=self.env, sensor_info=sinfo,
                      extra={"frame": f, "time_s": round(f / cfg.fps, 6),
                             "track_ids": [v.placement.extra["index"] for v in vl],
                             "light_red": bool(f / cfg.fps < self.red_until)})


_VW: dict = {}


def _init_video_worker(model_factory, cfg: VideoConfig, out: str) -> None:
    cv2.setNumThreads(1)
    _VW.update(world=ClipWorld(model_factory(), cfg), out=Path(out))


def _render_frame(f: int) -> int:
    w: ClipWorld = _VW["world"]
    write_sample(_VW["out"], w.render_frame(f), w.kp)
    return f


def make_clip(out_dir: str | Path, cfg: VideoConfig, model_factory=default_model_factory,
              write_mp4: bool = True, workers: int = 2) -> dict:
    """Simulate and render a clip into ``out_dir`` with ``workers`` processes (resumable: complete
    frames are kept; the same seed and options give the same files)."""
    if cfg.frames < 1:
        raise InputError("--frames must be at least 1")
    if not cfg.fps > 0:
        raise InputError("--fps must be positive")
    if not 0.0 <= cfg.heavy_share <= 1.0:
        raise InputError(f"--heavy-share must be in [0, 1], got {cfg.heavy_share}")
    out = ensure_dir(out_dir)
    man = {"format": LAYOUT_VERSION, "kind": "video", "seed": cfg.seed, "frames": cfg.frames, "fps": cfg.fps,
           "ego_motion": cfg.ego_motion, "camera": rig_json(cfg.rig)}
    if cfg.heavy_share > 0:  # car-only clips keep the manifest (and resume) they always had
        man["heavy_share"] = cfg.heavy_share
    mp_ = out / "manifest.json"
    if mp_.exists():
        try:
            old = json.loads(mp_.read_text())
        except (OSError, json.JSONDecodeError):
            raise InputError(f"{mp_} is unreadable; remove it or choose another --out") from None
        if any(old.get(k) != man[k] for k in man):
            raise InputError(f"{out} holds a clip made with other options; use the same options or another --out")
    write_text_atomic(mp_, json.dumps(man, indent=1, sort_keys=True))
    t0 = time.perf_counter()
    remove_stale_temporaries(out)
    todo = [f for f in range(cfg.frames) if not is_complete(out, f)]
    workers = max(1, min(int(workers), len(todo))) if todo else 1
    world = None
    if todo and workers == 1:
        _init_video_worker(model_factory, cfg, str(out))
        world = _VW["world"]
        for f in progress(todo, total=len(todo), desc="frames", unit="frame"):
            _render_frame(f)
    elif todo:
        import multiprocessing as mp

        from synth.dataset import single_threaded_children

        with single_threaded_children(), mp.get_context("spawn").Pool(
                workers, initializer=_init_video_worker, initargs=(model_factory, cfg, str(out))) as pool:
            for _ in progress(pool.imap_unordered(_render_frame, todo), total=len(todo), desc="frames",
                              unit="frame"):
                pass
    if world is None:
        world = ClipWorld(model_factory(), cfg)
    cam = cfg.rig.intrinsics
    poses = [world.T_world_from_cam(f) for f in range(cfg.frames)]
    track_lines: list[str] = []
    for f in range(cfg.frames):
        doc = json.loads((out / "labels" / f"{stem(f)}.json").read_text())
        for vj, tid in zip(doc["vehicles"], doc["track_ids"]):
            k = vj["kitti"]
            fields = {"type": vj["kitti_type"], "truncated": vj["truncation"], "occluded": k["occluded"],
                      "alpha": k["alpha"], "bbox": k["bbox"], "dimensions": k["dimensions_hwl"],
                      "location": k["location"], "rotation_y": k["rotation_y"]}
            track_lines.append(kx.tracking_line(f, tid, fields))
    write_text_atomic(out / "tracking" / "label_02" / "0000.txt", "".join(line + "\n" for line in track_lines))
    write_text_atomic(out / "tracking" / "calib" / "0000.txt", kx.calib_text(cam))
    write_text_atomic(out / "poses.txt", "".join(" ".join(f"{v:.9e}" for v in T[:3].reshape(-1)) + "\n"
                                                  for T in poses))
    agents, states = world.agents, world.states
    traj = {"fps": cfg.fps, "T_world_from_cam": [[[round(float(v), 9) for v in r] for r in T] for T in poses],
            "tracks": [{"track_id": k, "type": ag.spec.vehicle_type, "parked": ag.parked,
                        "shape_coeffs": None if ag.spec.coeffs is None else [round(float(c), 6) for c in ag.spec.coeffs],
                        "states_xyyawv": [[round(float(v), 6) for v in states[f, k]] for f in range(cfg.frames)]}
                       for k, ag in enumerate(agents)],
            "ego_states_xyyawv": [[round(float(v), 6) for v in e] for e in world.ego_states]}
    write_text_atomic(out / "trajectories.json", json.dumps(traj, indent=1, sort_keys=True))
    mp4 = out / "video.mp4"
    if write_mp4:
        encode_mp4(out, cfg.frames, cfg.fps, mp4)
    return {"frames": cfg.frames, "rendered": len(todo), "wall_s": time.perf_counter() - t0, "mp4": str(mp4),
            "tracks": len(agents)}


def encode_mp4(out: Path, frames: int, fps: float, path: Path) -> None:
    """H.264 (libx264, yuv420p) from ``image_2/*.png``; an odd height or width is padded by one black
    row/column at the bottom/right (pixel coordinates of the labels are unchanged)."""
    import imageio_ffmpeg

    first = cv2.imread(str(out / "image_2" / f"{stem(0)}.png"))
    h, w = first.shape[:2]
    W2, H2 = w + (w % 2), h + (h % 2)
    with atomic_path(path) as tmp:
        wr = imageio_ffmpeg.write_frames(str(tmp), (W2, H2), fps=fps, codec="libx264", pix_fmt_in="rgb24",
                                         pix_fmt_out="yuv420p", macro_block_size=1, quality=None,
                                         output_params=["-crf", "18", "-preset", "veryfast"])
        wr.send(None)
        for f in range(frames):
            img = cv2.imread(str(out / "image_2" / f"{stem(f)}.png"))[:, :, ::-1]
            if (H2, W2) != (h, w):
                pad = np.zeros((H2, W2, 3), np.uint8)
                pad[:h, :w] = img
                img = pad
            wr.send(np.ascontiguousarray(img))
        wr.close()


def make_demo_clip(out_dir: str | Path, frames: int = 60, seed: int = 0, fps: float = 10.0,
                   ego_motion: bool = False, camera: str = "kitti", workers: int = 2) -> dict:
    """The README's demo clip: ``{'mp4': path, 'labels': folder, 'tracking': file, 'poses': file}``."""
    make_clip(out_dir, VideoConfig(camera_rig(camera), seed, frames, fps, ego_motion), workers=workers)
    out = Path(out_dir)
    return {"mp4": str(out / "video.mp4"), "labels": str(out / "labels"),
            "tracking": str(out / "tracking" / "label_02" / "0000.txt"), "poses": str(out / "poses.txt")}
