"""Street geometry and traffic layouts on the ground plane (world frame: Z up, metres).

The main road runs along world +X with its centre line at y = 0 and right-hand traffic: lanes of the
ego direction at y < 0, oncoming lanes at y > 0, kerb-side parking strips on both sides, then
sidewalks and building fronts. An optional crossing road runs along Y at ``x = cross_x``.
Vehicles are placed by scenario (lanes, queues at a light, parking rows, intersections) and kept
collision-free in the bird's-eye view (oriented rectangles with a margin, separating-axis test).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SCENARIOS = ("lanes", "queue", "parking", "intersection")


@dataclass(frozen=True)
class Road:
    lane_width: float
    lanes_ego: int
    """Lanes in the ego direction (y < 0), counted from the centre line outwards."""
    lanes_oncoming: int
    parking_right: float
    """Width of the parking strip beyond the right-most lane (0 = none), metres."""
    parking_left: float
    sidewalk: float
    building_setback: float
    cross_x: float | None = None
    """X of the crossing road's centre line, or None."""
    cross_lanes: int = 2
    """Lanes per direction on the crossing road."""
    stop_line_x: float | None = None

    @property
    def y_right_edge(self) -> float:
        """y of the right kerb of the main road (incl. parking)."""
        return -(self.lanes_ego * self.lane_width + self.parking_right)

    @property
    def y_left_edge(self) -> float:
        return self.lanes_oncoming * self.lane_width + self.parking_left

    @property
    def cross_half_width(self) -> float:
        return self.cross_lanes * self.lane_width

    def lane_center(self, k: int) -> float:
        """k >= 0: ego-direction lane k (0 next to the centre line); k < 0: oncoming lane -k-1."""
        if k >= 0:
            return -(k + 0.5) * self.lane_width
        return (-k - 0.5) * self.lane_width

    def to_json(self) -> dict:
        return {k: (round(float(v), 6) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


# The camera sits at the windscreen: the ego car's footprint centre is this far behind it.
EGO_CENTRE_BEHIND_CAMERA_M = 1.5

@dataclass
class Placement:
    """A vehicle's pose on the ground: position (x, y) of its bottom-centre and yaw about Z."""

    x: float
    y: float
    yaw: float
    length: float
    width: float
    role: str
    """'lane', 'queue', 'parked', 'crossing' or 'turning'."""
    speed: float = 0.0
    lane: int | None = None
    extra: dict = field(default_factory=dict)

    def corners(self, margin: float = 0.0) -> np.ndarray:
        """(4, 2) BEV corners of the footprint rectangle grown by ``margin``."""
        hl, hw = self.length / 2 + margin, self.width / 2 + margin
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        loc = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        R = np.array([[c, -s], [s, c]])
        return loc @ R.T + [self.x, self.y]


def rects_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex (4, 2) polygons."""
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            n = np.array([-e[1], e[0]])
            pa, pb = a @ n, b @ n
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def sample_road(rng: np.random.Generator, scenario: str) -> Road:
    lw = float(rng.uniform(3.0, 3.8))
    ego = int(rng.integers(1, 4))
    onc = int(rng.integers(1, 4)) if rng.random() < 0.85 else 0
    park_r = float(rng.choice([0.0, 2.3, 5.2], p=[0.35, 0.4, 0.25]))
    park_l = float(rng.choice([0.0, 2.3, 5.2], p=[0.45, 0.35, 0.2]))
    if scenario == "parking":
        park_r = float(rng.choice([2.3, 5.2]))
        park_l = float(rng.choice([0.0, 2.3, 5.2]))
    cross = None
    stop = None
    if scenario in ("intersection", "queue") or rng.random() < 0.15:
        cross = float(rng.uniform(18.0, 55.0))
        stop = cross - (int(rng.integers(1, 3)) * lw + 2.0)
    return Road(lane_width=lw, lanes_ego=ego, lanes_oncoming=onc, parking_right=park_r, parking_left=park_l,
                sidewalk=float(rng.uniform(1.5, 5.0)), building_setback=float(rng.uniform(0.0, 6.0)),
                cross_x=cross, cross_lanes=int(rng.integers(1, 3)), stop_line_x=stop)


class Placer:
    """Accepts placements that do not overlap earlier ones (nor the ego vehicle) in the BEV."""

    def __init__(self, ego_xy: tuple[float, float], ego_yaw: float = 0.0, margin: float = 0.25):
        self.margin = margin
        ego = Placement(ego_xy[0] - EGO_CENTRE_BEHIND_CAMERA_M, ego_xy[1], ego_yaw, 4.6, 2.0, "ego")
        self._polys = [ego.corners(margin)]
        self.placed: list[Placement] = []

    def try_add(self, p: Placement) -> bool:
        c = p.corners(self.margin)
        for q in self._polys:
            if rects_overlap(c, q):
                return False
        self._polys.append(c)
        self.placed.append(p)
        return True


def _in_view(x: float, y: float, cam_xy: tuple[float, float], cam_yaw: float, hfov: float,
             max_range: float) -> bool:
    dx, dy = x - cam_xy[0], y - cam_xy[1]
    fwd = dx * np.cos(cam_yaw) + dy * np.sin(cam_yaw)
    lat = -dx * np.sin(cam_yaw) + dy * np.cos(cam_yaw)
    if fwd < 1.0 or fwd > max_range:
        return False
    return abs(np.arctan2(lat, fwd)) < hfov / 2 + np.radians(12)


class _Slots:
    """Candidate placements of one image's vehicles by kind (lane, queue, parked, crossing), with
    each lane's running cursor (how far along it the next vehicle goes)."""

    def __init__(self, rng: np.random.Generator, road: Road, dims: list[tuple[float, float]],
                 cam_xy: tuple[float, float], max_range: float, queue_front: float | None) -> None:
        self.rng, self.road, self.dims, self.cam_xy, self.max_range = rng, road, dims, cam_xy, max_range
        self.queue_front = queue_front
        self.lanes = lanes = [k for k in range(road.lanes_ego)] + [-(k + 1) for k in range(road.lanes_oncoming)]
        # The lane the camera drives in keeps a following distance (about 1-2 s at urban speeds) to the
        # car ahead; neighbouring lanes may have a car right beside the camera.
        self.ego_lane = ego_lane = min(lanes, key=lambda k: abs(road.lane_center(k) - cam_xy[1])) if lanes else None
        self.lane_cursor = lane_cursor = {k: float(rng.uniform(2.0, 10.0)) for k in lanes}
        if ego_lane is not None:
            lane_cursor[ego_lane] = 4.0 + 2.0 * lane_cursor[ego_lane]
        if queue_front is not None:
            for k in lanes:
                if k >= 0:
                    lane_cursor[k] = 0.0

    def lane(self, i: int, queue: bool) -> Placement | None:
        L, W = self.dims[i]
        k = int(self.rng.choice(self.lanes))
        gap = self.rng.uniform(0.8, 3.0) if queue else self.rng.uniform(3.0, 25.0)
        if queue and k >= 0 and self.queue_front is not None:
            x = self.queue_front - self.lane_cursor[k] - L / 2
            self.lane_cursor[k] += L + gap
            # Standing in a queue leaves 1-3 m to the car ahead (the ego's front is 0.8 m ahead of
            # the camera).
            if x < self.cam_xy[0] + 2 or (k == self.ego_lane and x - L / 2 < self.cam_xy[0] + 2.5):
                return None
        else:
            x = self.cam_xy[0] + self.lane_cursor[k] + L / 2
            self.lane_cursor[k] += L + gap
        y = self.road.lane_center(k) + self.rng.normal(0, 0.25)
        yaw = (0.0 if k >= 0 else np.pi) + self.rng.normal(0, 0.03)
        if self.rng.random() < 0.06:  # changing lanes
            yaw += self.rng.choice([-1, 1]) * self.rng.uniform(0.05, 0.2)
            y += self.rng.uniform(-0.5, 0.5) * self.road.lane_width
        speed = 0.0 if queue else float(self.rng.uniform(3, 16))
        if self.road.cross_x is not None and abs(x - self.road.cross_x) < self.road.cross_half_width + L / 2:
            return None
        return Placement(float(x), float(y), float(yaw), L, W, "queue" if queue else "lane", speed, k)

    def parking(self, i: int) -> Placement | None:
        L, W = self.dims[i]
        sides = [s for s, w in (("right", self.road.parking_right), ("left", self.road.parking_left)) if w > 0]
        if not sides:
            return None
        side = sides[int(self.rng.integers(len(sides)))]
        width = self.road.parking_right if side == "right" else self.road.parking_left
        sgn = -1.0 if side == "right" else 1.0
        edge = self.road.y_right_edge if side == "right" else self.road.y_left_edge
        x = self.cam_xy[0] + self.rng.uniform(-2.0, self.max_range * 0.7)
        if width > 3.0:  # perpendicular or angled bays
            ang = self.rng.choice([np.pi / 2, np.radians(60)])
            yaw = sgn * ang if self.rng.random() < 0.5 else sgn * ang + np.pi
            yaw += self.rng.normal(0, 0.05)
            y = edge - sgn * (L / 2 * abs(np.sin(ang)) + 0.2)
        else:  # parallel
            yaw = (0.0 if side == "right" else np.pi) + self.rng.normal(0, 0.04)
            y = edge - sgn * (W / 2 + self.rng.uniform(0.05, 0.3))
        if self.road.cross_x is not None and abs(x - self.road.cross_x) < self.road.cross_half_width + 3 + L / 2:
            return None
        return Placement(float(x), float(y), float(yaw), L, W, "parked", 0.0, None, {"side": side})

    def crossing(self, i: int) -> Placement | None:
        if self.road.cross_x is None:
            return None
        L, W = self.dims[i]
        d = int(self.rng.choice([-1, 1]))  # +1: driving towards +Y
        k = int(self.rng.integers(self.road.cross_lanes))
        x = self.road.cross_x + (k + 0.5) * self.road.lane_width * (1 if d > 0 else -1)
        y = float(self.rng.uniform(-25.0, 25.0))
        yaw = d * np.pi / 2 + self.rng.normal(0, 0.03)
        role = "crossing"
        if self.rng.random() < 0.25:  # turning inside the box
            yaw += self.rng.choice([-1, 1]) * self.rng.uniform(0.3, 1.0)
            y = float(self.rng.uniform(-self.road.cross_half_width, self.road.cross_half_width) * 1.5)
            role = "turning"
        return Placement(float(x), float(y), float(yaw), L, W, role, float(self.rng.uniform(0, 10)), k)


def place_vehicles(rng: np.random.Generator, road: Road, scenario: str, dims: list[tuple[float, float]],
                   cam_xy: tuple[float, float], cam_yaw: float, hfov: float, max_range: float = 70.0
                   ) -> list[Placement]:
    """Place up to ``len(dims)`` vehicles (length, width each, in that order) in a traffic-like layout.

    Returns the placements in the order of ``dims`` that were accepted (a vehicle that finds no free
    slot is dropped), each with ``extra['index']`` = its index in ``dims``.
    """
    placer = Placer(cam_xy, cam_yaw)
    order = list(range(len(dims)))
    queue_front = road.stop_line_x if (scenario == "queue" and road.stop_line_x) else None
    slots = _Slots(rng, road, dims, cam_xy, max_range, queue_front)

    weights = {
        "lanes": {"lane": 0.75, "queue": 0.0, "parked": 0.2, "cross": 0.05},
        "queue": {"lane": 0.15, "queue": 0.6, "parked": 0.15, "cross": 0.1},
        "parking": {"lane": 0.25, "queue": 0.0, "parked": 0.75, "cross": 0.0},
        "intersection": {"lane": 0.35, "queue": 0.15, "parked": 0.1, "cross": 0.4},
    }[scenario]
    kinds = list(weights)
    p = np.array([weights[k] for k in kinds], dtype=np.float64)
    p /= p.sum()
    for i in order:
        for _attempt in range(12):
            kind = kinds[int(rng.choice(len(kinds), p=p))]
            if kind == "lane":
                pl = slots.lane(i, False)
            elif kind == "queue":
                pl = slots.lane(i, True) if queue_front is not None else slots.lane(i, False)
            elif kind == "parked":
                pl = slots.parking(i)
            else:
                pl = slots.crossing(i)
            if pl is None or not _in_view(pl.x, pl.y, cam_xy, cam_yaw, hfov, max_range):
                continue
            pl.extra["index"] = i
            if placer.try_add(pl):
                break
    return placer.placed
