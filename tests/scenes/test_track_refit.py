"""The track-level refit as the capture runs it: evidence kept per frame, the tracker's tracks refitted
through its association (generated perceptions, no network)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.tracking.scenario import box_mesh
from core.camera import project
from core.geometry import invert_T, make_T, rot_z
from core.road import camera_pose, ground_plane
from core.types import CameraIntrinsics, Detection, FramePerception, TexturedVehicle, VehicleFit
from scenes.track_refit import frame_evidence, refit_capture_tracks
from tracking.config import DEFAULT as TRACKER
from tracking.finalize import finalize
from tracking.refit import DEFAULT as REFIT
from tracking.tracker import Tracker
from tracking.types import observations_from_perception

CAM = CameraIntrinsics(fx=720.0, fy=720.0, cx=620.0, cy=187.0, width=1242, height=375)
DIMS = np.array([4.5, 1.8, 1.5])
PARKED = np.array([[28.0, -4.0, 0.0], [40.0, 4.0, 0.0]])


def _fit(T_cv: np.ndarray, rng) -> VehicleFit:
    """A single-frame fit of a vehicle at ``T_cv``: 8 % depth noise along the line of sight."""
    p = T_cv[:3, 3]
    T = T_cv.copy()
    T[:3, 3] = p * (1.0 + 0.08 * rng.standard_normal())
    uv, _ = project(CAM, (T_cv[:3, :3] @ np.asarray(box_mesh(np.zeros(0)).vertices, np.float64).T).T + p)
    det = Detection(box_xyxy=np.r_[uv.min(0), uv.max(0)], score=0.9, label="car", detector="gt")
    return VehicleFit(T_cam_from_vehicle=T, shape_coeffs=np.zeros(0, np.float32), dimensions_lwh=DIMS,
                      vehicle_type="notchback", mesh=box_mesh(np.zeros(0)), confidence=0.9, detection=det)


def _run(k: int = 25, seed: int = 0):
    """Two parked cars passed by a camera driving at 8 m/s: the tracker, its tracks, the evidence."""
    rng = np.random.default_rng(seed)
    plane = ground_plane(1.65)
    tracker, evidence = Tracker(TRACKER), {}
    for f in range(k):
        T_wc = camera_pose(1.65)
        T_wc[0, 3] = 0.8 * f
        vehicles = tuple(TexturedVehicle(fit=_fit(invert_T(T_wc) @ make_T(rot_z(0.05), p), rng), texture=None)
                         for p in PARKED)
        fp = FramePerception(frame_index=f, time_s=0.1 * f, camera=CAM, vehicles=vehicles, T_world_from_cam=T_wc)
        tracker.update(observations_from_perception(fp), f, fp.time_s)
        evidence[f] = frame_evidence(fp, plane)
    return tracker, finalize(tracker, box_mesh), evidence


def _spread(track) -> float:
    """Largest distance of a track's positions from their mean, metres."""
    p = np.asarray(track.translations)
    return float(np.linalg.norm(p - p.mean(0), axis=1).max())


def test_capture_refit_makes_parked_cars_static_and_still():
    tracker, tracks, evidence = _run()
    assert len(tracks) == 2
    out = refit_capture_tracks(tracks, tracker, evidence, REFIT)
    for before, after in zip(tracks, out):
        truth = PARKED[np.argmin(np.linalg.norm(PARKED - before.translations.mean(0), axis=1))]
        assert after.motion == "static"
        assert _spread(before) > 0.3  # the smoothed tracker output still wanders ...
        assert _spread(after) < 1e-9  # ... the refit one stands still
        assert np.linalg.norm(after.translations[0] - truth) < 0.5
        np.testing.assert_array_equal(after.frame_indices, before.frame_indices)


def test_capture_refit_off_returns_the_tracks_as_they_are():
    tracker, tracks, evidence = _run(k=8)
    out = refit_capture_tracks(tracks, tracker, evidence, REFIT.with_(enabled=False))
    assert len(out) == len(tracks) and all(a is b for a, b in zip(out, tracks))


def test_frame_evidence_needs_the_camera_pose():
    fp = FramePerception(frame_index=3, time_s=0.3, camera=CAM, vehicles=())
    with pytest.raises(ValueError, match="frame 3"):
        frame_evidence(fp, ground_plane(1.65))
