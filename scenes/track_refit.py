"""The track-level refit inside the capture: every frame's fits kept as evidence while the tracker runs,
then each finished track solved again over all of its frames (:mod:`tracking.refit`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from core.types import FramePerception, GroundPlane, Track, VehicleEvidence
from tracking.refit import RefitConfig, evidence_by_track, refit_tracks
from tracking.tracker import Tracker


def frame_evidence(perception: FramePerception, plane: GroundPlane) -> list[VehicleEvidence]:
    """One entry per vehicle of ``perception`` (in its order, so that an observation's ``payload``
    indexes it): the fitted pose, the detection box, the frame's road plane and the fit's dense
    correspondences."""
    T_wc = perception.T_world_from_cam
    if T_wc is None:
        raise ValueError(f"frame {perception.frame_index}: the refit needs the camera pose")
    out = []
    for tv in perception.vehicles:
        fit = tv.fit
        out.append(VehicleEvidence(
            frame_index=perception.frame_index, time_s=perception.time_s, camera=perception.camera,
            T_world_from_cam=T_wc, T_cam_from_vehicle=fit.T_cam_from_vehicle,
            ground_normal_cam=np.asarray(plane.normal, np.float64), ground_offset_m=plane.offset,
            box_xyxy=None if fit.detection is None else fit.detection.box_xyxy,
            confidence=float(np.clip(fit.confidence, 0.0, 1.0)), samples=fit.samples, template=fit.template))
    return out


def refit_capture_tracks(tracks: Sequence[Track], tracker: Tracker,
                         evidence: Mapping[int, Sequence[VehicleEvidence]], config: RefitConfig
                         ) -> tuple[Track, ...]:
    """``tracks`` (from :func:`tracking.finalize.finalize` of ``tracker``) refitted from the evidence of
    every frame (frame index -> :func:`frame_evidence`), through the same re-identified records the
    tracks were made from."""
    from tracking.reid import stitch

    records = stitch(tracker.confirmed, tracker.config)
    return refit_tracks(tracks, evidence_by_track(records, evidence), config)
