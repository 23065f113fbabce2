"""Metric size priors of real vehicles (length, width, height in metres), per vehicle type.

Noisy part and UV maps can squash or stretch the fitted shape (real KITTI cars came out 0.85-1.2 m
tall); a prior on the metric dimensions keeps them where real vehicles are, whatever the shape
coefficients would prefer.

Sources of the statistics:

- ``kitti``: means and standard deviations of the KITTI 3D-object *training* labels. Car:
  l 3.8840 +- 0.4259, h 1.5261 +- 0.1367, w 1.6286 +- 0.1022 m, as published with MonoFlex
  (Zhang, Lu, Zhou, "Objects are Different: Flexible Monocular 3D Object Detection", CVPR 2021;
  config ``DIMENSION_MEAN`` / ``DIMENSION_STD`` of the Car class). Van: mean l 5.0676, w 1.9007,
  h 2.2053 m, the KITTI training Van mean published with Frustum PointNets (Qi et al., CVPR 2018,
  ``g_type_mean_size['Van']``); no standard deviation is published there, so the Van spread here is
  the Car spread scaled by the length and height ratios (an assumption, stated as such). KITTI's Car
  class holds hatchbacks, saloons, estates, SUVs and MPVs alike, so every passenger type of this
  project gets the Car statistics; pickup and van get the Van statistics.
- ``model``: the project's own CAD library statistics per type (the ``type_dims_mean`` /
  ``type_dims_std`` of the shape basis): the right prior on synthetic data rendered from that
  library, and the fallback for types the KITTI statistics do not cover.

The sanity range of a type is its mean +- ``range_sigmas`` standard deviations, never narrower than
``min_range_frac`` of the mean (so a 0.1 m spread does not reject a real 1.8 m wide SUV).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.types import VEHICLE_TYPES

SIZE_SOURCES: tuple[str, ...] = ("kitti", "model")
"""Sources of a metric size prior (:func:`size_prior`; :attr:`perceive.fitting.config.FitConfig.size_source`)."""

KITTI_CAR_LWH_MEAN = (3.8840, 1.6286, 1.5261)
KITTI_CAR_LWH_STD = (0.4259, 0.1022, 0.1367)
KITTI_VAN_LWH_MEAN = (5.0676, 1.9007, 2.2053)
KITTI_VAN_LWH_STD = (0.4259 * 5.0676 / 3.8840, 0.1022 * 1.9007 / 1.6286, 0.1367 * 2.2053 / 1.5261)

_KITTI_GROUP = {"coupe": "car", "hatchback": "car", "notchback": "car", "suv": "car", "mpv": "car",
                "pickup": "van", "van": "van"}


@dataclass(frozen=True)
class SizePrior:
    """Metric dimension prior of one vehicle type."""

    mean_lwh: np.ndarray
    """(3,) mean length, width, height, metres."""
    std_lwh: np.ndarray
    """(3,) standard deviations, metres."""
    source: str
    """'kitti' or 'model'."""

    def range_lwh(self, range_sigmas: float = 4.0, min_range_frac: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
        """(3,) lower and (3,) upper plausible dimensions, metres."""
        half = np.maximum(range_sigmas * self.std_lwh, min_range_frac * self.mean_lwh)
        return self.mean_lwh - half, self.mean_lwh + half

    def mahalanobis2(self, lwh: np.ndarray) -> float:
        """Mean squared standardised distance of (3,) dimensions to the prior."""
        z = (np.asarray(lwh, np.float64) - self.mean_lwh) / self.std_lwh
        return float(np.mean(z * z))


def size_prior(vehicle_type: str, source: str = "kitti", model=None) -> SizePrior:
    """The prior of ``vehicle_type`` (one of VEHICLE_TYPES) from ``source`` ('kitti' or 'model';
    'model' needs the deformable model)."""
    if vehicle_type not in VEHICLE_TYPES:
        raise ValueError(f"unknown vehicle type {vehicle_type!r}; expected one of {VEHICLE_TYPES}")
    if source == "kitti":
        group = _KITTI_GROUP[vehicle_type]
        mean, std = ((KITTI_CAR_LWH_MEAN, KITTI_CAR_LWH_STD) if group == "car"
                     else (KITTI_VAN_LWH_MEAN, KITTI_VAN_LWH_STD))
        return SizePrior(np.asarray(mean, np.float64), np.asarray(std, np.float64), "kitti")
    if source == "model":
        if model is None:
            raise ValueError("size prior source 'model' needs the deformable model")
        ti = VEHICLE_TYPES.index(vehicle_type)
        mean = np.asarray(model.basis.type_dims_mean[ti], np.float64)
        # The library has a handful of models per type; a floor keeps the prior from pinning a
        # vehicle to one CAD model's size.
        std = np.maximum(np.asarray(model.basis.type_dims_std[ti], np.float64), 0.04 * mean)
        return SizePrior(mean, std, "model")
    raise ValueError(f"unknown size prior source {source!r}; expected 'kitti' or 'model'")


def size_prior_from_probs(type_probs: np.ndarray, source: str = "kitti", model=None) -> SizePrior:
    """The size prior of a vehicle whose type is only known as probabilities (7,) over VEHICLE_TYPES:
    the moment-matched mixture of the types' priors (mean of the means; variance of the mixture).
    The network's type is right about half the time, so a single type's narrow prior would pull a
    misclassified vehicle to the wrong size; the mixture is as wide as the doubt."""
    p = np.clip(np.asarray(type_probs, np.float64), 0.0, None)
    p = p / p.sum() if p.sum() > 0 else np.full(len(VEHICLE_TYPES), 1.0 / len(VEHICLE_TYPES))
    priors = [size_prior(t, source, model) for t in VEHICLE_TYPES]
    means = np.stack([q.mean_lwh for q in priors])
    var = np.stack([q.std_lwh ** 2 for q in priors])
    mean = p @ means
    mix_var = p @ (var + (means - mean) ** 2)
    return SizePrior(mean, np.sqrt(mix_var), source)
