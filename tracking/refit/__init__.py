"""Track-level refit: each finished track solved again as one object over all of its observed frames.

One size for the track (the fused one), and per-frame poses tied by a motion model, static (one
world pose) or moving (a CTRV-like kinematic model with bounded speed, acceleration, yaw rate, lateral
acceleration and slip), solved jointly against every frame's evidence (the fitted pose with its
range-dependent depth uncertainty, the detection box against the projected 3D box, the ground
contact on the frame's road plane) with robust observation terms; static or moving is chosen per
track by BIC. :func:`refit_tracks` is the stage; docs/design.md#track-level-refit has the method.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from core.log import get_logger
from core.types import Track, VehicleEvidence
from tracking.refit.config import DEFAULT, RefitConfig
from tracking.refit.evidence import evidence_by_track
from tracking.refit.solve import ModelFit, fit_moving, fit_static, select
from tracking.refit.terms import observation_arrays, outline_points

__all__ = ["DEFAULT", "ModelFit", "RefitConfig", "evidence_by_track", "refit_track", "refit_tracks", "solve_track"]

log = get_logger(__name__)


def _track_yaw(track: Track) -> np.ndarray:
    """(K,) continuous yaw about world Z of a track's quaternions."""
    q = np.asarray(track.quaternions_xyzw, np.float64)
    return np.unwrap(2.0 * np.arctan2(q[:, 2], q[:, 3]))


def solve_track(track: Track, evidence: Sequence[VehicleEvidence], cfg: RefitConfig = DEFAULT
                ) -> tuple[ModelFit, ModelFit] | None:
    """Both models' solutions (static, moving) of one track, or None where it has fewer than
    ``cfg.min_observations`` observed frames with evidence."""
    obs = observation_arrays(evidence, track.frame_indices, cfg, track.mesh, track.template)
    if len(obs) < cfg.min_observations:
        return None
    outline = outline_points(None if track.mesh is None else track.mesh.vertices, track.dimensions_lwh)
    pos, yaw = np.asarray(track.translations, np.float64), _track_yaw(track)
    static = fit_static(obs, len(track.frame_indices), outline, pos, yaw, cfg)
    moving = fit_moving(obs, np.asarray(track.times_s, np.float64), outline, pos, yaw, cfg)
    return static, moving


def refit_track(track: Track, evidence: Sequence[VehicleEvidence], cfg: RefitConfig = DEFAULT) -> Track:
    """One track refitted (poses and ``motion`` replaced); unchanged where there is too little evidence."""
    from tracking.finalize import yaw_to_quaternions

    fits = solve_track(track, evidence, cfg)
    if fits is None:
        return track
    seen = np.asarray(track.times_s)[np.asarray(track.observed, bool)]
    span = float(seen[-1] - seen[0]) if len(seen) else 0.0
    best = select(*fits, cfg, int(np.sum(track.observed)), span)
    return dataclasses.replace(track, translations=best.positions, quaternions_xyzw=yaw_to_quaternions(best.yaw),
                               motion=best.model)


def refit_tracks(tracks: Sequence[Track], evidence: Mapping[int, Sequence[VehicleEvidence]],
                 config: RefitConfig = DEFAULT) -> tuple[Track, ...]:
    """Every track refitted from its evidence (``evidence[track_id]``, see :func:`evidence_by_track`);
    tracks without evidence, or with ``config.enabled`` False, are returned as they are. A solve that
    fails numerically leaves its track as it was, with a warning."""
    if not config.enabled:
        return tuple(tracks)
    out = []
    for t in tracks:
        try:
            out.append(refit_track(t, evidence.get(t.track_id, ()), config))
        except (ValueError, np.linalg.LinAlgError) as e:
            log.warning("track %d: refit failed (%s); keeping the tracker's poses", t.track_id, e)
            out.append(t)
    return tuple(out)
