"""Online multi-vehicle tracker in the world frame (SORT / AB3DMOT-like).

Per frame: predict every live track to the frame's time, associate the observations with a
combined 3D/2D cost and the Hungarian algorithm (confirmed tracks first, then tentative ones),
update the matched tracks (with the 180-degree yaw correction), start tentative tracks from the
rest, confirm a tentative track after ``min_hits`` hits, and end a track after ``max_age`` misses
(and ``max_coast_s`` seconds) without an observation.
A track whose yaw disagrees with a confident motion, or whose updates keep needing the 180-degree
correction, had been started the wrong way round: its whole history is turned by 180 degrees.

Call :meth:`Tracker.update` for every frame in time order, with an empty list where nothing was
detected; :func:`tracking.finalize.finalize` turns the history into :class:`core.types.Track`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from tracking import kalman
from tracking.association import INFEASIBLE, assign, association_cost, gated_distance
from tracking.config import DEFAULT, TrackerConfig
from tracking.heading import disagrees_with_motion
from tracking.types import T_from_xyz_yaw, TrackObservation, TrackState

FLIP_STREAK = 3
"""Consecutive 180-degree-corrected updates after which a track's own orientation is turned."""


@dataclass
class HistoryStep:
    """One frame of a track's filter history (mutable: only the tracker writes it)."""

    frame_index: int
    time_s: float
    F: np.ndarray | None
    """(8, 8) transition from the previous step (None at the first step)."""
    x_prior: np.ndarray
    P_prior: np.ndarray
    x_post: np.ndarray
    P_post: np.ndarray
    observation: TrackObservation | None
    observation_index: int | None = None
    flipped: bool = False
    """The observation's yaw was turned by 180 degrees to fit the track."""
    x_reported: np.ndarray | None = None
    """(8,) the state as the tracker held it at the end of this frame (later turn-rounds of the
    history leave it alone): the causal output of ``TrackerConfig.online``."""


@dataclass
class TrackRecord:
    """A track while the tracker runs: filter state, counters and history."""

    key: int
    """Internal serial number (tentative tracks have no ID yet)."""
    x: np.ndarray
    P: np.ndarray
    time_s: float
    track_id: int = 0
    hits: int = 1
    misses: int = 0
    flip_streak: int = 0
    confirmed: bool = False
    alive: bool = True
    last_box: np.ndarray | None = None
    last_box_frame: int = -1
    turned_by_motion: bool = False
    """The motion has turned this track round once (it may not do so again)."""
    last_seen_s: float = 0.0
    """Time of the last associated observation, seconds."""
    history: list[HistoryStep] = field(default_factory=list)

    def state(self, cfg: TrackerConfig, observed: bool, obs_index: int | None) -> TrackState:
        return TrackState(
            track_id=self.track_id, frame_index=self.history[-1].frame_index,
            T_world_from_vehicle=T_from_xyz_yaw(self.x[:3], float(kalman.wrap_angle(self.x[3]))),
            velocity=self.x[4:7].copy(), position_std=kalman.bev_position_std(self.P),
            observed=observed, hits=self.hits, misses=self.misses, observation_index=obs_index)

    def turn_around(self) -> None:
        """Turn the state and the whole history by 180 degrees (it started the wrong way round)."""
        self.x = kalman.flip_heading(self.x)
        for h in self.history:
            h.x_prior = kalman.flip_heading(h.x_prior)
            h.x_post = kalman.flip_heading(h.x_post)
            h.flipped = not h.flipped if h.observation is not None else False
        self.flip_streak = 0


def _measurement(obs: TrackObservation) -> np.ndarray:
    p = obs.position
    return np.array([p[0], p[1], p[2], obs.yaw])


def _range_m(obs: TrackObservation) -> float:
    """BEV distance of an observation from the camera that saw it (inf where the camera is unknown)."""
    if obs.camera_xyz is None:
        return float("inf")
    return float(np.hypot(*(obs.position[:2] - np.asarray(obs.camera_xyz)[:2])))


def _noise(obs: TrackObservation, cfg: TrackerConfig) -> np.ndarray:
    """(4, 4) measurement noise of one observation (range-dependent where its camera is known)."""
    return kalman.measurement_noise(cfg, obs.position, obs.camera_xyz)


@dataclass(frozen=True)
class Association:
    """Which observation each track gets in one frame."""

    matched: dict[int, int]
    """Position of the track in the given list -> index of its observation."""
    unmatched: tuple[int, ...]
    """Indices of the observations left over that may start a track (strong enough), in order."""


def associate(tracks: Sequence[TrackRecord], boxes: Sequence[np.ndarray | None],
              observations: Sequence[TrackObservation], noise: dict[int, np.ndarray],
              cfg: TrackerConfig) -> Association:
    """Match observations to (predicted) tracks in two stages (ByteTrack, Zhang et al. 2022): the
    observations of confidence at least ``cfg.high_confidence`` first, then the weaker ones with the
    tracks left over; within a stage confirmed tracks first, then tentative ones with what is left;
    the Hungarian algorithm on a combined gated 3D / 2D-box cost. Observations under
    ``cfg.birth_min_confidence`` never start or confirm a track. Pure: changes nothing.

    ``boxes``: each track's last 2D box where it is from the previous frame, else None; ``noise``: the
    (4, 4) measurement noise of every observation confident enough to be used (its keys)."""
    obs_idx = [j for j in range(len(observations)) if j in noise]
    high = [j for j in obs_idx if observations[j].confidence >= cfg.high_confidence]
    low = [j for j in obs_idx if observations[j].confidence < cfg.high_confidence]
    matched: dict[int, int] = {}
    left_over: list[int] = []
    for stage in (high, low):
        left_over += _match_stage(tracks, boxes, observations, noise, cfg, stage, matched)
    order = {j: k for k, j in enumerate(obs_idx)}
    born = sorted((j for j in left_over if observations[j].confidence >= cfg.birth_min_confidence), key=order.get)
    return Association(matched, tuple(born))


def _match_stage(tracks: Sequence[TrackRecord], boxes: Sequence[np.ndarray | None],
                 observations: Sequence[TrackObservation], noise: dict[int, np.ndarray], cfg: TrackerConfig,
                 stage: list[int], matched: dict[int, int]) -> list[int]:
    """One association stage: ``stage`` observations to the tracks not yet in ``matched`` (which it
    extends); returns the observations left unmatched."""
    remaining = list(stage)
    for confirmed in (True, False):
        if not confirmed:  # weak observations neither start nor confirm a track
            weak = [j for j in remaining if observations[j].confidence < cfg.birth_min_confidence]
            remaining = [j for j in remaining if j not in set(weak)]
        group = [i for i, r in enumerate(tracks) if r.confirmed == confirmed and i not in matched]
        if group and remaining:
            for ti, oj in _hungarian(tracks, boxes, observations, noise, cfg, group, remaining):
                matched[group[ti]] = remaining[oj]
            used = set(matched.values())
            remaining = [j for j in remaining if j not in used]
        if not confirmed:
            remaining += weak
    return remaining


def _hungarian(tracks: Sequence[TrackRecord], boxes: Sequence[np.ndarray | None],
               observations: Sequence[TrackObservation], noise: dict[int, np.ndarray], cfg: TrackerConfig,
               group: list[int], remaining: list[int]) -> tuple[tuple[int, int], ...]:
    """(row in ``group``, column in ``remaining``) matches of the gated combined cost."""
    tr = [tracks[i] for i in group]
    track_xy = np.array([r.x[:2] for r in tr])
    obs_xy = np.array([observations[j].position[:2] for j in remaining])
    gated = gated_distance(track_xy, np.array([r.P[:2, :2] for r in tr]), obs_xy,
                           np.array([noise[j][:2, :2] for j in remaining]), cfg)
    cost = association_cost(track_xy, None, obs_xy, [boxes[i] for i in group],
                            [observations[j].box_xyxy for j in remaining], cfg, gated=gated)
    if cfg.gate_iou_rescue > 0:
        # Box-overlap rescue only for far observations, whose depth is the uncertain part;
        # nearer, overlapping boxes of different cars would pull tracks across.
        near = np.array([_range_m(observations[j]) < cfg.gate_iou_rescue_min_range_m for j in remaining])
        cost[(gated > 1.0) & near[None, :]] = INFEASIBLE
    return assign(cost).matches


class Tracker:
    """World-frame multi-vehicle tracker; see the module docstring."""

    def __init__(self, config: TrackerConfig = DEFAULT) -> None:
        self.config = config
        self.records: list[TrackRecord] = []
        """Every track ever started that was confirmed or is still tentative (in start order)."""
        self._next_key = 1
        self._next_id = 1
        self._last_frame: int | None = None
        self._last_time: float | None = None

    # ---------------------------------------------------------------------------------------
    @property
    def live(self) -> list[TrackRecord]:
        return [r for r in self.records if r.alive]

    @property
    def confirmed(self) -> list[TrackRecord]:
        """Confirmed tracks, alive or ended, in ID order."""
        return sorted((r for r in self.records if r.confirmed), key=lambda r: r.track_id)

    def release(self, records: Sequence[TrackRecord]) -> None:
        """Forget ended records that were finalized elsewhere (see
        :func:`tracking.reid.settled_groups`): they leave :attr:`records`, and so memory, on a long video."""
        if any(r.alive for r in records):
            raise ValueError("only ended tracks can be released")
        gone = {id(r) for r in records}
        self.records = [r for r in self.records if id(r) not in gone]

    def predict(self, frame_index: int, time_s: float, include_tentative: bool = False) -> list[TrackState]:
        """Predicted states of the live tracks at ``time_s`` (the fitting's pose prior); changes nothing."""
        out = []
        for r in self.live:
            if not (r.confirmed or include_tentative):
                continue
            x, P = kalman.predict(r.x, r.P, max(time_s - r.time_s, 0.0), self.config)
            out.append(TrackState(
                track_id=r.track_id, frame_index=frame_index,
                T_world_from_vehicle=T_from_xyz_yaw(x[:3], float(kalman.wrap_angle(x[3]))),
                velocity=x[4:7].copy(), position_std=kalman.bev_position_std(P), observed=False,
                hits=r.hits, misses=r.misses + 1))
        return out

    # ---------------------------------------------------------------------------------------
    def update(self, observations: Sequence[TrackObservation], frame_index: int, time_s: float
               ) -> list[TrackState]:
        """Process one frame; returns the states of the confirmed live tracks at this frame."""
        if self._last_time is not None and (frame_index <= self._last_frame or time_s < self._last_time):
            raise ValueError(f"frames must come in increasing order (got {frame_index} after {self._last_frame})")
        self._last_frame, self._last_time = frame_index, float(time_s)
        cfg = self.config
        live = self._predict_live(frame_index, float(time_s))
        noise = {j: _noise(o, cfg) for j, o in enumerate(observations) if o.confidence >= cfg.min_confidence}
        boxes = [r.last_box if r.last_box_frame == self._prev_frame(r) else None for r in live]
        a = associate(live, boxes, observations, noise, cfg)
        self._update_matched(live, a.matched, observations, noise, frame_index, float(time_s))
        self._start_tracks(a.unmatched, observations, noise, frame_index, float(time_s))
        self._confirm_and_end(float(time_s))
        for r in self.records:
            if r.alive and r.history[-1].frame_index == frame_index:
                r.history[-1].x_reported = r.x.copy()
        return self._states(frame_index)

    def _predict_live(self, frame_index: int, time_s: float) -> list[TrackRecord]:
        """Predict every live track to ``time_s`` and open its history step; returns the live tracks."""
        live = self.live
        for r in live:
            dt = time_s - r.time_s
            F = kalman.transition(dt)
            x_pr, P_pr = kalman.predict(r.x, r.P, dt, self.config)
            r.x, r.P, r.time_s = x_pr, P_pr, time_s
            r.history.append(HistoryStep(frame_index, time_s, F, x_pr, P_pr, x_pr, P_pr, None))
        return live

    def _update_matched(self, live: list[TrackRecord], matched: dict[int, int],
                        observations: Sequence[TrackObservation], noise: dict[int, np.ndarray],
                        frame_index: int, time_s: float) -> None:
        """Kalman update of the matched tracks (with the 180-degree corrections); the others miss."""
        cfg = self.config
        for i, r in enumerate(live):
            if i not in matched:
                r.misses += 1
                continue
            j = matched[i]
            obs = observations[j]
            res = kalman.update(r.x, r.P, _measurement(obs), cfg, noise[j])
            r.x, r.P = res.x, res.P
            step = r.history[-1]
            step.x_post, step.P_post, step.observation, step.observation_index = res.x, res.P, obs, j
            step.flipped = res.flipped
            r.hits += 1
            r.misses = 0
            r.last_seen_s = time_s
            r.flip_streak = r.flip_streak + 1 if res.flipped else 0
            if obs.box_xyxy is not None:
                r.last_box, r.last_box_frame = np.asarray(obs.box_xyxy), frame_index
            if r.flip_streak >= FLIP_STREAK:
                r.turn_around()
            elif (cfg.heading_from_motion and not r.turned_by_motion
                  and disagrees_with_motion(r.x, r.P, cfg)):
                # once only: where the measurements keep pointing the other way (a parked car
                # whose apparent motion comes from an ego-motion error) the flip streak turns it
                # back, and the two rules must not take turns for the rest of the track
                r.turn_around()
                r.turned_by_motion = True

    def _start_tracks(self, unmatched: Sequence[int], observations: Sequence[TrackObservation],
                      noise: dict[int, np.ndarray], frame_index: int, time_s: float) -> None:
        """A tentative track from each unmatched (strong enough) observation."""
        for j in unmatched:
            obs = observations[j]
            x, P = kalman.initial_state(_measurement(obs), self.config, noise[j])
            r = TrackRecord(key=self._next_key, x=x, P=P, time_s=time_s, last_seen_s=time_s)
            self._next_key += 1
            if obs.box_xyxy is not None:
                r.last_box, r.last_box_frame = np.asarray(obs.box_xyxy), frame_index
            r.history.append(HistoryStep(frame_index, time_s, None, x, P, x, P, obs, j))
            self.records.append(r)

    def _confirm_and_end(self, time_s: float) -> None:
        """Confirm tentative tracks with enough hits, end those unseen for too long."""
        cfg = self.config
        for r in self.records:
            if not r.alive:
                continue
            if not r.confirmed and r.hits >= cfg.min_hits:
                r.confirmed, r.track_id = True, self._next_id
                self._next_id += 1
            if r.confirmed:
                unseen_s = time_s - r.last_seen_s
                limit_exceeded = r.misses > cfg.max_age and unseen_s > cfg.max_coast_s + 1e-9
            else:
                limit_exceeded = r.misses >= cfg.max_tentative_misses
            if limit_exceeded:
                r.alive = False
        self.records = [r for r in self.records if r.confirmed or r.alive]

    def _states(self, frame_index: int) -> list[TrackState]:
        out = []
        for r in self.records:
            if r.alive and r.confirmed:
                step = r.history[-1]
                out.append(r.state(self.config, step.frame_index == frame_index and step.observation is not None,
                                   step.observation_index if step.frame_index == frame_index else None))
        return out

    def _prev_frame(self, r: TrackRecord) -> int:
        """Frame index of the step before the current one (the 2D box must come from there)."""
        return r.history[-2].frame_index if len(r.history) >= 2 else -1
