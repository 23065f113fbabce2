"""Tracking's own small types: what the tracker takes per detection and what it reports per frame.

Conventions as in :mod:`core.types` (world Z up, metres, ``T_a_from_b``, quaternions xyzw).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.types import VEHICLE_TEMPLATES, VEHICLE_TYPES, FramePerception, VehicleTexture, _freeze_fields


def yaw_of_T(T: np.ndarray) -> float:
    """Yaw about world Z of a vehicle pose (direction of the vehicle's x axis in the XY plane), rad."""
    h = np.asarray(T, dtype=np.float64)[:3, 0]
    return float(np.arctan2(h[1], h[0]))


def T_from_xyz_yaw(xyz: np.ndarray, yaw: float) -> np.ndarray:
    """(4, 4) world <- vehicle pose from a position and a yaw about world Z (no roll or pitch)."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = np.asarray(xyz, dtype=np.float64).reshape(3)
    return T


@dataclass(frozen=True)
class TrackObservation:
    """One detected, fitted vehicle in one frame, in the world frame: the tracker's input."""

    T_world_from_vehicle: np.ndarray
    """(4, 4) float64 vehicle pose in the world frame (only position and yaw about Z are tracked)."""
    confidence: float = 1.0
    """In [0, 1]: weight in the fusion of shape and type."""
    box_xyxy: np.ndarray | None = None
    """(4,) float32 2D box (x1, y1, x2, y2) in image pixels, or None."""
    shape_coeffs: np.ndarray | None = None
    """(r,) float32 PCA shape coefficients, or None."""
    dimensions_lwh: np.ndarray | None = None
    """(3,) float32 length, width, height, metres, or None."""
    vehicle_type: str | None = None
    """One of VEHICLE_TYPES, or None."""
    type_probs: np.ndarray | None = None
    """(7,) float32 probabilities over VEHICLE_TYPES, or None (then ``vehicle_type`` votes)."""
    texture: VehicleTexture | None = None
    """This frame's texture of the vehicle, or None."""
    payload: int | None = None
    """Free index for the caller (e.g. the position of the VehicleFit in its FramePerception)."""
    camera_xyz: np.ndarray | None = None
    """(3,) float64 world position of the camera that saw the vehicle, or None. With it the tracker
    models the position noise as larger along the line of sight (depth) than across it."""
    template: str = "car"
    """One of VEHICLE_TEMPLATES: the template ``shape_coeffs`` belong to."""

    def __post_init__(self) -> None:
        if self.template not in VEHICLE_TEMPLATES:
            raise ValueError(f"unknown template {self.template!r}; expected one of {VEHICLE_TEMPLATES}")
        _freeze_fields(self, {"T_world_from_vehicle": np.float64, "box_xyxy": np.float32,
                              "shape_coeffs": np.float32, "dimensions_lwh": np.float32,
                              "type_probs": np.float32, "camera_xyz": np.float64})
        if self.T_world_from_vehicle.shape != (4, 4):
            raise ValueError("T_world_from_vehicle must be 4x4")
        if self.vehicle_type is not None and self.vehicle_type not in VEHICLE_TYPES:
            raise ValueError(f"unknown vehicle type {self.vehicle_type!r}")
        object.__setattr__(self, "confidence", float(self.confidence))

    @property
    def position(self) -> np.ndarray:
        """(3,) world position of the vehicle-frame origin, metres."""
        return np.asarray(self.T_world_from_vehicle[:3, 3])

    @property
    def yaw(self) -> float:
        """Yaw about world Z, radians."""
        return yaw_of_T(self.T_world_from_vehicle)


@dataclass(frozen=True)
class TrackState:
    """A track's filtered (or predicted) state at one frame, as the online tracker reports it."""

    track_id: int
    """Track ID (from 1) once confirmed; 0 while tentative."""
    frame_index: int
    """Frame the state is for."""
    T_world_from_vehicle: np.ndarray
    """(4, 4) float64 pose, world <- vehicle (yaw about Z only)."""
    velocity: np.ndarray
    """(3,) float64 world velocity, m/s."""
    position_std: float
    """Standard deviation of the BEV position (root mean of the X and Y variances), metres."""
    observed: bool
    """True when an observation was associated in this frame."""
    hits: int
    """Associated observations so far."""
    misses: int
    """Consecutive frames without an observation."""
    observation_index: int | None = None
    """Index into this frame's observation list, when observed."""

    def __post_init__(self) -> None:
        _freeze_fields(self, {"T_world_from_vehicle": np.float64, "velocity": np.float64})

    def T_cam_from_vehicle(self, T_world_from_cam: np.ndarray) -> np.ndarray:
        """(4, 4) this pose in a camera's frame: the fitting's initial pose for the next frame."""
        return np.linalg.inv(np.asarray(T_world_from_cam, dtype=np.float64)) @ self.T_world_from_vehicle


def observations_from_perception(fp: FramePerception, T_world_from_cam: np.ndarray | None = None
                                 ) -> list[TrackObservation]:
    """The tracker's input from one frame of perception (payload = index into ``fp.vehicles``).

    ``T_world_from_cam`` defaults to ``fp.T_world_from_cam``; one of them is required, because the
    tracker works in the Z-up world frame (for a static camera pass its fixed pose).
    """
    T_wc = T_world_from_cam if T_world_from_cam is not None else fp.T_world_from_cam
    if T_wc is None:
        raise ValueError(f"frame {fp.frame_index}: no camera pose (T_world_from_cam) to place the fits in the world")
    T_wc = np.asarray(T_wc, dtype=np.float64)
    out = []
    for i, tv in enumerate(fp.vehicles):
        fit = tv.fit
        out.append(TrackObservation(
            T_world_from_vehicle=T_wc @ fit.T_cam_from_vehicle, confidence=fit.confidence,
            box_xyxy=None if fit.detection is None else fit.detection.box_xyxy,
            shape_coeffs=fit.shape_coeffs, dimensions_lwh=fit.dimensions_lwh,
            vehicle_type=fit.vehicle_type, texture=tv.texture, payload=i, camera_xyz=T_wc[:3, 3],
            template=fit.template))
    return out


@dataclass(frozen=True)
class EgoTrajectory:
    """The camera over the road, per frame, from :class:`tracking.bundle.BundleEgoMotion`.

    World frame as in :func:`core.road.camera_pose` at the first frame (Z up, the road plane z = 0,
    origin below the first camera centre); per frame the road plane in the camera frame is
    ``n . X + d = 0`` (docs/design.md#ego-motion-bundle-adjustment)."""

    T_world_from_cam: np.ndarray
    """(N, 4, 4) float64 camera poses, world <- camera, one per frame fed."""
    road_normal_cam: np.ndarray
    """(N, 3) float64 unit up normal of the road plane in each frame's camera frame."""
    road_offset_m: np.ndarray
    """(N,) float64 camera centre's height above the road plane in each frame, metres."""
    pitch_rad: np.ndarray
    """(N,) float64 camera pitch over the road (positive looking down), radians."""
    roll_rad: np.ndarray
    """(N,) float64 camera roll over the road (positive turns the image clockwise), radians."""
    height_m: float
    """The camera height the metric scale rests on (given, or self-calibrated), metres."""
    height_source: str
    """'given' or 'calibrated' (from static vehicles' metric depth over the fitted road)."""

    def __post_init__(self) -> None:
        _freeze_fields(self, {"T_world_from_cam": np.float64, "road_normal_cam": np.float64,
                              "road_offset_m": np.float64, "pitch_rad": np.float64, "roll_rad": np.float64})
        n = len(self.T_world_from_cam)
        if self.T_world_from_cam.shape != (n, 4, 4) or self.road_normal_cam.shape != (n, 3):
            raise ValueError("EgoTrajectory: T_world_from_cam must be (N, 4, 4) and road_normal_cam (N, 3)")
        if not (self.road_offset_m.shape == self.pitch_rad.shape == self.roll_rad.shape == (n,)):
            raise ValueError("EgoTrajectory: per-frame road offset, pitch and roll must be (N,)")
        object.__setattr__(self, "height_m", float(self.height_m))
