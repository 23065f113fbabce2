"""The configuration tree of a capture: :class:`CaptureConfig`, values all the way down
(``CaptureConfig(perceive=PerceiveConfig(detect=..., network=..., fit=...), tracker=TrackerConfig,
camera=CameraConfig)``; docs/design.md#configuration). No torch here: the command line builds and
checks it before any model loads."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from perceive.config import CameraConfig, PerceiveConfig
from tracking.config import EGO_DEFAULT, EgoMotionConfig, PlausibilityConfig, TrackerConfig
from tracking.config import PRESETS as TRACKER_PRESETS

TRACKER_DEFAULT = TRACKER_PRESETS["default"]
"""The tracker of :class:`CaptureConfig` by default (preset 'default')."""
CAMERA_MOTIONS = ("estimate", "static")
"""Values of :attr:`CaptureConfig.camera_motion`."""


@dataclass(frozen=True)
class CaptureConfig:
    """Settings of one capture run: one tree of values (the command line resolves preset names into
    them once; ``report.json`` holds them as ``resolved``).

    The camera's height and pitch over the road are given in ``camera`` or, as None, estimated from the
    first ``calibration_frames`` frames: vehicles fitted without the ground prior give ground contact
    points through their size priors, and a robust plane through them gives height, pitch and roll
    (:mod:`perceive.fitting.ground`).
    """

    perceive: PerceiveConfig = PerceiveConfig()
    """Single-frame perception settings (detection, networks, fitting)."""
    tracker: TrackerConfig = TRACKER_DEFAULT
    """Tracker settings (a value of ``tracking.config.PRESETS``; default 'default')."""
    camera: CameraConfig = CameraConfig()
    """The camera over the road (world frame and ground prior); None values are estimated. The default
    holds a level camera 1.65 m up; ``permo-capture`` estimates what is not given."""
    camera_motion: Literal["estimate", "static"] = "estimate"
    """'estimate' (visual odometry on the background) or 'static'."""
    ego: EgoMotionConfig = EGO_DEFAULT
    """The visual odometry of ``camera_motion`` 'estimate' (and whether its poses are refined by the
    sliding-window bundle adjustment, ``ego.bundle``)."""
    calibration_frames: int = 10
    """Frames whose vehicles estimate the camera height/pitch when one of them is None."""
    calibration_max_frames: int = 30
    """While the estimate's bootstrap height std exceeds ``calibration_target_std_m`` (few or
    disagreeing vehicles), calibration goes on, re-estimating every 5 frames, up to this many frames."""
    calibration_target_std_m: float = 0.1
    """Height std (metres) at which calibration stops early."""
    track_priors: bool = False
    """Fit each detection that matches a confirmed track's predicted box from the track's predicted
    pose (scenes.track_priors). Off by default: on the demo clip (gt boxes, shipped dense network) it
    made the per-frame translation error worse (median 1.16 -> 1.82 m) and left the 180-degree flips
    as they were (58 -> 55 of 214 fits); on a 30-frame clip with fewer vehicles it helped a little."""
    track_search: bool = False
    """Where a confirmed track predicts a vehicle and no detection overlaps it, look again in that
    region at twice the scale and, failing that, with the dense head's mask
    (``perceive.detect.search``), so a car the detector misses for a few frames keeps its
    observations. Not with the ``gt`` detector (its boxes are the labels)."""
    horizon_from_lanes: bool = True
    """Where the pitch is estimated: take it from the road's vanishing point (lane and road-edge lines,
    scenes.horizon) when the calibration frames show one consistently (3 or more frames within 3 px),
    and estimate the height from the vehicles with that pitch. On the demo clip the vanishing point
    is 0.6 px from the true horizon, the vehicles' plane 14 px (1.1 degrees) off."""
    refit: bool = True
    """Refit every finished track over all of its frames: one size, poses tied by a static or a moving
    motion model chosen per track, robust to single-frame depth jumps (:mod:`tracking.refit`,
    docs/design.md#track-level-refit). False: the tracker's smoothed tracks as they are."""
    plausibility: PlausibilityConfig = PlausibilityConfig()
    """Motion bounds every exported trajectory obeys, and how the export check enforces them
    (:func:`scenes.plausible.plausible_scene`; off: tracks as tracked, figures still measured)."""
    texture_views: int | None = 3
    """Texture each track from its this many best views (scenes.best_views); None: texture every
    frame and fuse them all (slower)."""

    def __post_init__(self) -> None:
        if self.camera_motion not in CAMERA_MOTIONS:
            raise ValueError(f"camera_motion must be 'estimate' or 'static', got {self.camera_motion!r}")
        if self.texture_views is not None and self.texture_views < 1:
            raise ValueError(f"texture_views must be at least 1 (or None), got {self.texture_views}")
        if self.calibration_frames < 1:
            raise ValueError(f"calibration_frames must be at least 1, got {self.calibration_frames}")
        if not self.calibration_target_std_m > 0:
            raise ValueError(f"calibration_target_std_m must be positive, got {self.calibration_target_std_m}")
