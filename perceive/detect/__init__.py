"""Detection backends behind one interface (:class:`Detector`), chosen by name with :func:`make_detector`
(docs/design.md#detection).

* ``ssd-mobilenet`` (default): COCO SSD-MobileNet-v2 via OpenCV DNN, classes car/bus/truck, tiled.
* ``gt``: boxes from KITTI-format labels, for evaluation.

(``permo``, a detector of the project's own, is not provided: it would be kept only if it beat
``ssd-mobilenet`` on the measurements in :mod:`benchmarks.detect.eval_detect`.)
"""

from __future__ import annotations

import os

from core.errors import InputError
from perceive.detect.base import (
    DEFAULT,
    FAST,
    MULTISCALE,
    PRESETS,
    TILED,
    Detector,
    DetectorConfig,
    DetectSettings,
    GtBoxes,
    tile_boxes,
)

DETECTOR_NAMES: tuple[str, ...] = ("ssd-mobilenet", "gt")
"""Names accepted by --detector (first = default)."""
DEFAULT_DETECTOR = DETECTOR_NAMES[0]

__all__ = [
    "DEFAULT",
    "DEFAULT_DETECTOR",
    "DETECTOR_NAMES",
    "FAST",
    "MULTISCALE",
    "PRESETS",
    "TILED",
    "DetectSettings",
    "Detector",
    "DetectorConfig",
    "GtBoxes",
    "build_detector",
    "detect_settings",
    "make_detector",
    "preset",
    "tile_boxes",
]


def preset(name: str) -> DetectorConfig:
    """A named DetectorConfig ('default' or 'fast'); InputError for another name."""
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(f"unknown detector preset {name!r}; choose one of {', '.join(PRESETS)}") from None


def detect_settings(name: str, preset_name: str = "default") -> DetectSettings:
    """The detection settings of a backend name (``--detector``) and, for ``ssd-mobilenet``, a preset
    name of :data:`PRESETS`: the values a configuration holds. InputError for an unknown name."""
    if name == "gt":
        return GtBoxes()
    if name == "ssd-mobilenet":
        return preset(preset_name)
    make_detector(name)  # the message of an unknown (or unavailable) backend
    raise AssertionError(name)


def build_detector(settings: DetectSettings, *, model_dir: str | os.PathLike | None = None,
                   labels: str | os.PathLike | None = None) -> Detector:
    """The detector of a settings value (:func:`make_detector` by its backend)."""
    return make_detector(settings.backend, settings if isinstance(settings, DetectorConfig) else None,
                         model_dir=model_dir, labels=labels)


def make_detector(name: str, config: DetectorConfig | str | None = None, *,
                  model_dir: str | os.PathLike | None = None,
                  labels: str | os.PathLike | None = None) -> Detector:
    """Build a detector by name.

    ``config`` (a DetectorConfig or a preset name) applies to ``ssd-mobilenet``; ``model_dir``
    overrides where its model files are; ``labels`` (a label_2 folder or file) is required by ``gt``.
    Raises InputError for an unknown name or missing model/label files.
    """
    if isinstance(config, str):
        config = preset(config)
    if name == "ssd-mobilenet":
        from perceive.detect.ssd_mobilenet import SSDMobileNetDetector

        return SSDMobileNetDetector(config or DEFAULT, model_dir=model_dir)
    if name == "gt":
        if labels is None:
            raise InputError("the gt detector needs labels (a KITTI-format label_2 folder, --labels)")
        from perceive.detect.gt import GtDetector

        return GtDetector(labels)
    if name == "permo":
        raise InputError("the 'permo' detector is not available: the project keeps one only if it beats "
                         "ssd-mobilenet; use --detector ssd-mobilenet or gt")
    raise InputError(f"unknown detector {name!r}; choose one of {', '.join(DETECTOR_NAMES)}")
