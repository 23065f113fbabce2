"""The configuration tree of perception, in values: :class:`PerceiveConfig` (detection, networks, fitting)
and :class:`CameraConfig` (the camera over the road), which :class:`scenes.config.CaptureConfig` holds
beside the tracker's settings (docs/design.md#configuration).

Presets are named values in the tables that define them (``perceive.detect.PRESETS``,
``perceive.fitting.config.PRESETS``, ``tracking.config.PRESETS``); a configuration holds the values, and the
command line resolves the names once. This module imports no torch, so a command builds its
configuration (and fails on a bad one) before any model loads.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

from core.types import GroundPlane
from perceive.detect.base import DEFAULT as DETECTOR_DEFAULT
from perceive.detect.base import DetectorConfig, DetectSettings, GtBoxes
from perceive.fitting.config import PRESETS as FIT_PRESETS
from perceive.fitting.config import FitConfig

DEVICES: tuple[str, ...] = ("auto", "cpu", "cuda")
"""``--device`` choices of the commands that run the dense network (:func:`perceive.network.device.resolve_device`)."""
REAL_SIZE_PRIOR = "kitti"
"""Metric size prior of the fit on real photos and video (``permo perceive``, ``permo-capture``): real
vehicles' sizes (:mod:`perceive.fitting.size_priors`)."""
DEFAULT_CAMERA_HEIGHT_M = 1.65
"""Camera height assumed when it is neither given nor estimable (a typical car roof camera, and KITTI's rig)."""


@dataclass(frozen=True)
class CameraConfig:
    """The camera over flat ground. Its height, pitch and roll give the ground-plane prior of the fitting
    (:meth:`plane`, camera frame) and, in a capture, the world frame
    (:func:`perceive.fitting.ground.camera_pose`). A value that is None is estimated from the vehicles
    (:func:`perceive.fitting.ground.estimate_ground`); the given ones are held."""

    height_m: float | None = DEFAULT_CAMERA_HEIGHT_M
    """Height of the camera centre over the ground, metres (positive); None: estimated."""
    pitch_rad: float | None = 0.0
    """Pitch down from horizontal, radians (:func:`perceive.fitting.ground.camera_rotation`); None:
    estimated, with the roll."""
    roll_rad: float | None = None
    """Roll about the optical axis, radians (:func:`perceive.fitting.ground.camera_rotation`). None:
    estimated with the pitch where the pitch is estimated, else 0 (a camera whose pitch is known is
    usually levelled; the rule of :func:`perceive.fitting.ground.estimate_ground`)."""

    def __post_init__(self) -> None:
        if self.height_m is not None and not (math.isfinite(self.height_m) and self.height_m > 0):
            raise ValueError(f"height_m must be a positive number of metres (or None), got {self.height_m}")
        for name in ("pitch_rad", "roll_rad"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and abs(v) < math.pi / 2):
                raise ValueError(f"{name} must be an angle within (-pi/2, pi/2) radians (or None), got {v}")

    @property
    def estimated(self) -> bool:
        """Whether the height or the pitch is to be estimated (the roll alone never is)."""
        return self.height_m is None or self.pitch_rad is None

    def plane(self) -> GroundPlane:
        """The ground plane (n, d) in the camera frame of these values (height and pitch given)."""
        if self.estimated:
            raise ValueError("the ground plane of a camera whose height or pitch is to be estimated is not known yet")
        from core.road import ground_plane

        return ground_plane(self.height_m, self.pitch_rad, self.roll_rad or 0.0)


@dataclass(frozen=True)
class NetworkConfig:
    """Which learned weights perception runs, and where (the networks' architectures travel with their
    weights: :mod:`perceive.network.config`)."""

    dense_weights: str | None = None
    """Dense-network weights file (None: the shipped ones, :data:`perceive.network.infer.DEFAULT_WEIGHTS`)."""
    position_weights: str | None = None
    """Weights of the learned position regressor (None: the shipped ones)."""
    device: str = "cpu"
    """Torch device of the dense head ('cpu', 'cuda', 'cuda:1', ...), or 'auto': CUDA where torch sees a
    device, else the CPU, decided where the model loads (:func:`perceive.network.device.resolve_device`; the
    ``permo-capture`` job resolves it first, so its report holds the device used)."""
    torch_threads: int = 1
    """CPU threads of the dense head. One is as fast as two for this small network on idle cores and
    more than ten times faster when other processes share them (measured 0.06 s against 0.8 s for
    10 crops at load 5 on 2 cores): torch's worker threads spin-wait for each other."""

    def __post_init__(self) -> None:
        if self.torch_threads < 1:
            raise ValueError(f"torch_threads must be at least 1, got {self.torch_threads}")


INITIAL_POSITIONS = ("learned", "geometric")
"""Values of :attr:`PerceiveConfig.initial_position`."""
DEFAULT_FIT = dataclasses.replace(FIT_PRESETS["lm"], size_source=REAL_SIZE_PRIOR)
"""The fitting of :class:`PerceiveConfig` by default: preset 'lm' with the metric size prior of real
vehicles (KITTI), what ``permo perceive`` and ``permo-capture`` use."""


@dataclass(frozen=True)
class PerceiveConfig:
    """Settings of single-frame perception: values, not names (the command line resolves the preset
    names of :data:`perceive.detect.PRESETS` and :data:`perceive.fitting.config.PRESETS` into them).
    The camera over the road is not a setting of the single frame: the ground plane is an argument of
    :meth:`perceive.pipeline.Perceiver.perceive` (in a capture, that of :class:`CameraConfig`)."""

    detect: DetectSettings = DETECTOR_DEFAULT
    """How vehicles are detected: an ``ssd-mobilenet`` :class:`perceive.detect.DetectorConfig` (a value
    of ``perceive.detect.PRESETS``; default 'default') or :class:`perceive.detect.GtBoxes` (label boxes)."""
    network: NetworkConfig = NetworkConfig()
    """Weights, device and threads of the dense head and the position regressor."""
    fit: FitConfig = DEFAULT_FIT
    """Pose and shape fitting (a value of ``perceive.fitting.config.PRESETS`` with the data's metric size
    prior ``size_source``: 'kitti' for real photos, 'model' for the synthetic library, None for none; the
    sanity ranges use 'kitti' where it is None)."""
    initial_position: Literal["learned", "geometric"] = "learned"
    """Initial 3D position (C): the learned regressor of paper §6.5 (median error 1.9 m on held-out
    synthetic data) or the geometric estimate from the mask's bottom edge (5.5 m); see README."""
    min_box_px: float = 12.0
    """Boxes smaller than this (height, pixels) are not reconstructed."""
    min_mask_cells: int = 40
    """Dense results with fewer vehicle cells are dropped (too little evidence for a fit)."""
    texture: bool = True
    """Extract textures (needs perceive.texture)."""
    sanity: bool = True
    """Drop implausible fits (beyond ``max_range_m``, box above the horizon, dimensions outside the
    type's range, not converged; perceive.fitting.sanity) with a debug message, so they are never written."""
    max_range_m: float = 150.0
    """Farthest plausible vehicle, metres (sanity filter)."""
    heavy_templates: bool = True
    """Refit a vehicle whose class is truck or bus with that class's heavy templates
    (perceive.fitting.heavy_refit), so its size is not pulled to a car's."""

    def __post_init__(self) -> None:
        if not isinstance(self.detect, (DetectorConfig, GtBoxes)):
            raise ValueError(f"detect must be a DetectorConfig or GtBoxes value, got {self.detect!r}")
        if self.initial_position not in INITIAL_POSITIONS:
            raise ValueError(f"initial_position must be 'learned' or 'geometric', got {self.initial_position!r}")
        if not self.max_range_m > 0:
            raise ValueError(f"max_range_m must be positive, got {self.max_range_m}")
