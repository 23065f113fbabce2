"""The export check of a captured scene: every track made physically plausible
(:func:`tracking.plausibility.make_plausible`) before anything is written, its counts and warnings
for ``report.json`` (``quality.plausibility``; docs/design.md#physically-plausible-output)."""

from __future__ import annotations

import dataclasses

import numpy as np

from core.log import get_logger
from core.types import TrafficScene
from tracking.config import PlausibilityConfig

log = get_logger(__name__)


def plausible_scene(scene: TrafficScene, config: PlausibilityConfig) -> tuple[TrafficScene, dict]:
    """(``scene`` with plausible tracks, the :class:`tracking.plausibility.PlausibilityReport` as a dict).

    The camera's ground track feeds the wrong-frame-rate check with the tracks' speeds: a wrong
    container rate scales all of them alike. Each warning is logged once here.
    """
    from tracking.plausibility import make_plausible

    camera_xy = np.asarray(scene.T_world_from_cam)[:, :2, 3]
    camera_t = np.asarray(scene.frame_indices, np.float64) / scene.fps
    tracks, report = make_plausible(scene.tracks, config, fps=scene.fps, camera_xy=camera_xy, camera_t=camera_t)
    for w in report.warnings:
        log.warning("%s", w)
    return dataclasses.replace(scene, tracks=tracks), report.as_dict()
