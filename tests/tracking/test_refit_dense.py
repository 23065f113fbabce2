"""The track-level refit's dense reprojection terms (tracking.refit.terms): per-frame correspondences
generated from a known pose sequence, reprojected from the track's one mesh."""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize._numdiff import approx_derivative

from core.camera import project
from core.geometry import invert_T, make_T, rot_z, surface_points
from core.types import SurfaceSamples
from tests.tracking.test_refit import CAM, DEFAULT, MESH, _track_and_evidence, _turning
from tracking.refit import motion, refit_track
from tracking.refit.solve import _moving_sparsity
from tracking.refit.terms import observation_arrays, observation_residuals, outline_points

DENSE = DEFAULT.with_(dense=True, dense_std_px=4.0)
"""Exact correspondences here (half a pixel of noise): their own standard deviation."""


def _samples(T_cam_from_vehicle, rng, n=40, pixel_noise=0.5, scale=1.0):
    """``n`` points of the box mesh seen under the true pose: pixels with ``pixel_noise`` (spread by
    ``scale`` about their mean: a frame whose correspondences say the wrong distance)."""
    faces = rng.integers(0, len(MESH.faces), n)
    bary = rng.dirichlet(np.ones(3), n)
    pts = surface_points(MESH.vertices, MESH.faces, faces, bary)
    uv, _ = project(CAM, pts @ T_cam_from_vehicle[:3, :3].T + T_cam_from_vehicle[:3, 3])
    uv = uv.mean(0) + scale * (uv - uv.mean(0)) + pixel_noise * rng.standard_normal(uv.shape)
    return SurfaceSamples(pixels=uv, points_vehicle=pts, faces=faces, bary=bary)


def _with_samples(ev, positions, yaws, seed=0, bad_frame=None):
    rng = np.random.default_rng(seed + 100)
    out = []
    for i, e in enumerate(ev):
        T_cv = invert_T(e.T_world_from_cam) @ make_T(rot_z(yaws[i]), positions[i])
        out.append(dataclasses.replace(e, samples=_samples(T_cv, rng, scale=0.75 if i == bad_frame else 1.0)))
    return out


def _rms(a, b):
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def test_dense_terms_recover_a_known_pose_sequence_within_a_few_cm():
    (track, ev), pos, yaw = _turning(seed=4)
    dense_ev = _with_samples(ev, pos, yaw)
    without = refit_track(track, ev, DENSE)
    with_dense = refit_track(track, dense_ev, DENSE)
    assert _rms(track.translations, pos) > 1.0  # the single-frame fits are metres off
    assert _rms(with_dense.translations, pos) < 0.05
    assert _rms(with_dense.translations, pos) < 0.5 * _rms(without.translations, pos)
    # At the shipped standard deviation (16 px, for correlated real correspondences) still better.
    assert _rms(refit_track(track, dense_ev, DEFAULT.with_(dense=True)).translations, pos) < 0.05
        # Switched off, the samples are ignored.
    off = refit_track(track, dense_ev, DENSE.with_(dense=False))
    np.testing.assert_allclose(off.translations, without.translations)


def test_a_depth_spike_with_wrong_correspondences_in_one_frame_is_absorbed():
    (track, ev), pos, yaw = _turning(spike_at=20, seed=4)
    out = refit_track(track, _with_samples(ev, pos, yaw, bad_frame=20), DENSE)
    err = np.linalg.norm(out.translations - pos, axis=1)
    assert np.linalg.norm(track.translations[20] - pos[20]) > 6.0
    # Its correspondences put the car a third farther (about 10 m): 0.10 m of it reaches the output.
    assert err[20] < 0.2
    assert err.max() < 0.2


def test_dense_terms_can_replace_the_fitted_position():
    (track, ev), pos, yaw = _turning(seed=4)
    cfg = DENSE.with_(dense_replaces_position=True)
    obs = observation_arrays(_with_samples(ev, pos, yaw), track.frame_indices, cfg, track.mesh, track.template)
    assert not obs.position_used.any()
    assert _rms(refit_track(track, _with_samples(ev, pos, yaw), cfg).translations, pos) < 0.05


def test_points_are_placed_on_the_tracks_mesh_unless_the_template_differs():
    k = 5
    pos, yaw = np.tile([20.0, 2.0, 0.0], (k, 1)), np.zeros(k)
    track, ev = _track_and_evidence(pos, yaw, np.zeros((k, 3)))
    ev = _with_samples(ev, pos, yaw)
    bigger = dataclasses.replace(track.mesh, vertices=np.asarray(track.mesh.vertices) * 1.1)
    obs = observation_arrays(ev, track.frame_indices, DENSE, bigger, "car")
    s = ev[0].samples
    np.testing.assert_allclose(obs.dense_points[0], 1.1 * s.points_vehicle, rtol=1e-5, atol=1e-5)
    other = observation_arrays(ev, track.frame_indices, DENSE, bigger, "truck")
    np.testing.assert_allclose(other.dense_points[0], s.points_vehicle, rtol=1e-6, atol=1e-6)
    assert obs.rows_per_frame == 9 + 2 * len(s)


def test_moving_sparsity_covers_the_dense_rows():
    (track, ev), pos, yaw = _turning(k=6, seed=4)
    obs = observation_arrays(_with_samples(ev, pos, yaw), track.frame_indices, DENSE, track.mesh)
    outline = outline_points(track.mesh.vertices, track.dimensions_lwh)
    x = motion.moving_initial(track.translations, yaw + 0.01, track.times_s, DENSE)

    def fun(theta):
        p, y = motion.moving_poses(theta)
        r_obs = observation_residuals(p[obs.steps], y[obs.steps], outline, obs, DENSE).ravel()
        return np.concatenate([r_obs, motion.moving_prior_residuals(theta, track.times_s, DENSE)])

    J = approx_derivative(fun, x)
    S = _moving_sparsity(obs, len(track.frame_indices)).toarray()
    assert J.shape == S.shape
    assert not np.any((np.abs(J) > 1e-9) & (S == 0))
    assert np.count_nonzero(np.abs(J[: obs.rows_per_frame * len(obs)]) > 1e-9) > 40 * 2 * 6
