"""Camera height/pitch/roll from vehicles' ground contact points (perceive.fitting.ground)."""

from __future__ import annotations

import numpy as np
import pytest

from core.geometry import invert_T, transform_points
from core.road import camera_pose, ground_plane, ground_plane_from_pose
from perceive.fitting.ground import GroundObservation, estimate_ground, position_on_ground


def _contacts(h, pitch, roll, n=30, seed=0, noise_m=0.0, scale=1.0, outliers=0):
    """Contact points of n vehicles on the world ground (5-40 m ahead, +-8 m aside), in the camera."""
    rng = np.random.default_rng(seed)
    T_cw = invert_T(camera_pose(h, pitch, roll))
    world = np.stack([rng.uniform(5, 40, n), rng.uniform(-8, 8, n), np.zeros(n)], 1)
    P = transform_points(T_cw, world)
    # A size-prior error moves each point along its viewing ray by the same factor.
    P = P * scale + rng.normal(0, noise_m, P.shape)
    P[:outliers, 1] -= 1.0  # fitted a metre too high (a wrong depth / a truncated box)
    up = np.tile(T_cw[:3, 2], (n, 1))
    return [GroundObservation(p, u, k % 5) for k, (p, u) in enumerate(zip(P, up))]


def test_plane_conventions_agree():
    # The fitting's ground prior, the static camera pose and the estimator's plane are one convention:
    # a pitched-down camera sees the up normal tilted towards it (n_z < 0).
    for pitch in (0.0, np.radians(4.0)):
        n1, d1 = ground_plane(1.4, pitch)
        n2, d2 = ground_plane_from_pose(camera_pose(1.4, pitch))
        n3, d3 = ground_plane(1.4, pitch)
        np.testing.assert_allclose(n1, n2, atol=1e-12)
        np.testing.assert_allclose(n3, n2, atol=1e-12)
        assert d1 == d2 == d3 == 1.4
    assert ground_plane(1.4, np.radians(4.0))[0][2] < 0
    # A world ground point is on the camera-frame plane.
    n, d = ground_plane(1.3, 0.05, -0.02)
    X = transform_points(invert_T(camera_pose(1.3, 0.05, -0.02)), np.array([[12.0, 3.0, 0.0]]))[0]
    assert abs(n @ X + d) < 1e-9


def test_exact_contacts_give_the_camera_back():
    e = estimate_ground(_contacts(1.32, np.radians(3.0), np.radians(-1.0)))
    assert abs(e.height_m - 1.32) < 1e-3
    assert abs(np.degrees(e.pitch_rad) - 3.0) < 0.02 and abs(np.degrees(e.roll_rad) + 1.0) < 0.02
    assert e.inliers == 30 and e.estimated == ("height", "pitch", "roll")


def test_noise_and_outliers_stay_within_bounds():
    for seed in range(3):
        obs = _contacts(1.5, np.radians(2.0), 0.0, n=40, seed=seed, noise_m=0.08, outliers=5)
        e = estimate_ground(obs)
        clean = estimate_ground(obs[5:])
        assert e.inliers == 35  # the five lifted vehicles are rejected ...
        assert abs(e.height_m - clean.height_m) < 0.02  # ... and do not pull the plane
        # Within 8 cm and 3 of its own (bootstrap) standard deviations; pitch within 0.3 degrees.
        assert abs(e.height_m - 1.5) < min(0.08, 3 * e.height_std_m + 0.01)
        assert abs(np.degrees(e.pitch_rad) - 2.0) < 0.3
        assert 0 < e.height_std_m < 0.1 and 0 < np.degrees(e.pitch_std_rad) < 1.0


def test_common_size_error_scales_height_not_pitch():
    # Vehicles 10% larger than their prior appear 10% farther: height 10% more, pitch unchanged.
    e = estimate_ground(_contacts(1.4, np.radians(3.0), 0.0, scale=1.1))
    assert abs(e.height_m - 1.54) < 0.01
    assert abs(np.degrees(e.pitch_rad) - 3.0) < 0.05


def test_given_values_are_held_and_too_few_vehicles_give_none():
    obs = _contacts(1.4, np.radians(3.0), 0.0)
    e = estimate_ground(obs, height_m=1.2)
    assert e.height_m == 1.2 and e.estimated == ("pitch", "roll")
    e = estimate_ground(obs, pitch_rad=0.0)
    assert e.pitch_rad == 0.0 and e.estimated == ("height",)
    assert estimate_ground(obs[:2]) is None
    assert estimate_ground(obs, height_m=1.4, pitch_rad=0.0) is None


def test_position_on_ground_matches_the_level_formula_and_honours_pitch():
    from core.types import CameraIntrinsics, DenseCorrespondence, Detection
    from perceive.network.position import geometric_position

    cam = CameraIntrinsics(fx=700.0, fy=700.0, cx=600.0, cy=180.0, width=1200, height=375)
    mask = np.zeros((8, 8), bool)
    mask[2:7, 2:6] = True
    det = Detection(np.array([500.0, 200.0, 580.0, 260.0]), 1.0, "car", "gt")
    d = DenseCorrespondence(detection=det, box_xyxy=np.array([500, 200, 580, 260], np.float32), mask=mask,
                            part=mask.astype(np.uint8), uv=np.zeros((8, 8, 2), np.float32),
                            type_probs=np.full(7, 1 / 7, np.float32))
    p_level = position_on_ground(d, cam, ground_plane(1.6))
    np.testing.assert_allclose(p_level, geometric_position(d, cam, 1.5, 1.6), rtol=1e-9)
    # Pitched down, the ray through the same pixel row meets the ground nearer, and the point stays on
    # the plane (the half-width shift runs along the ground).
    p_pitch = position_on_ground(d, cam, ground_plane(1.6, np.radians(2.0)))
    assert p_pitch[2] < p_level[2] - 2.0
    n, dd = ground_plane(1.6, np.radians(2.0))
    assert abs(n @ p_pitch + dd) < 1e-9


@pytest.mark.slow
def test_estimate_on_a_rendered_clip_with_ground_truth_dense_inputs(tmp_path):
    """A synthetic clip with a camera at 1.35 m pitched 3 degrees down: vehicles fitted without the
    ground prior from exact dense correspondences give the camera back within 10 cm and 1 degree."""
    import dataclasses
    import json

    from benchmarks.network.oracle import dense_from_labels
    from core.types import CameraIntrinsics, Detection
    from perceive.fitting.config import PRESETS
    from perceive.fitting.fit import Fitter
    from perceive.fitting.ground import observations_from_fits
    from perceive.network.position import geometric_position
    from perceive.vehicle_model import load_default_model
    from synth.dataset import KITTI_CAM
    from synth.sample import CameraRig
    from synth.video import VideoConfig, make_clip
    from training.synth_data import read_sample, sample_ids

    make_clip(tmp_path, VideoConfig(CameraRig("test", KITTI_CAM, 1.35, 3.0), seed=4, frames=6, fps=10.0,
                                    ego_motion=False), write_mp4=False, workers=1)
    model = load_default_model()
    fitter = Fitter(model, PRESETS["lm"])
    heights = np.asarray(model.basis.type_dims_mean)[:, 2]
    obs = []
    for stem in sample_ids(tmp_path):
        meta = json.loads((tmp_path / "labels" / f"{stem}.json").read_text())
        c = meta["camera"]
        cam = CameraIntrinsics(fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"], width=c["width"], height=c["height"])
        s = read_sample(tmp_path, stem)
        vs = [v for v in meta["vehicles"] if v.get("visible_px", 0) >= 300 and v.get("shape_coeffs") is not None]
        dense = [dense_from_labels(s.instance, s.part, s.uv, int(v["instance_id"]),
                                   Detection(np.asarray(v["box2d_visible_xyxy"], np.float64), 1.0, "car", "gt"),
                                   v["type"]) for v in vs]
        dense = [dataclasses.replace(d, position_cam=geometric_position(
            d, cam, float(heights[int(np.argmax(d.type_probs))]), None)) for d in dense]
        obs += observations_from_fits(fitter.fit_frame(dense, cam, ground=None), int(stem))
    e = estimate_ground(obs)
    assert e is not None and e.vehicles >= 10
    assert abs(e.height_m - 1.35) < 0.10, e
    assert abs(np.degrees(e.pitch_rad) - 3.0) < 1.0, e


def test_pitch_words_say_up_or_down_without_a_sign():
    import math

    from core.road import pitch_words

    assert pitch_words(math.radians(-3.03)) == "pitch 3.03 deg up"
    assert pitch_words(math.radians(1.4), math.radians(0.1)) == "pitch 1.40 +- 0.10 deg down"


def _box_mesh(l: float, w: float, h: float):
    from core.types import VehicleMesh

    xs, ys, zs = np.meshgrid([-l / 2, l / 2], [-w / 2, w / 2], [0.0, h], indexing="ij")
    v = np.stack([xs.ravel(), ys.ravel(), zs.ravel()], axis=1)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = np.array([[a, b, c] for a, b, c, d in quads] + [[a, c, d] for a, b, c, d in quads])
    return VehicleMesh(vertices=v, faces=faces, face_part=np.full(len(faces), 13),
                       uv=np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]), uv_faces=np.zeros_like(faces))


def _stream_of_fits(height_m: float, frames: int = 12, cars: int = 10, seed: int = 0, size_spread: float = 0.05):
    """Per frame, the fits without the ground prior of ``cars`` cars of known size driving on a level
    road, seen from a level camera ``height_m`` up (KITTI intrinsics, boxes: the true cars' exact
    projections). Each car's true size is the KITTI Car prior's mean times its own factor (about 5 %
    spread); its fit has the prior's mean size, so it sits at the depth that size gives (the true
    depth over the car's factor), and the fitted box sinks 0-0.4 m below the road (a fitted shape too
    tall), as fits of the dense maps do."""
    from core.camera import project
    from core.geometry import make_T, rot_z
    from core.types import Detection, VehicleFit
    from perceive.fitting.size_priors import KITTI_CAR_LWH_MEAN
    from synth.dataset import KITTI_CAM

    rng = np.random.default_rng(seed)
    T_cw = invert_T(camera_pose(height_m))
    prior = np.asarray(KITTI_CAR_LWH_MEAN)
    factor = rng.normal(1.0, size_spread, cars)
    start = np.stack([rng.uniform(8, 30, cars), rng.uniform(-7, 7, cars), rng.uniform(-np.pi, np.pi, cars)], 1)
    speed = rng.uniform(0, 8, cars)
    sink = rng.uniform(0.0, 0.4, (frames, cars))
    out = []
    for f in range(frames):
        fits = []
        for c in range(cars):
            x, y, yaw = start[c]
            x, y = x + 0.1 * f * speed[c] * np.cos(yaw), y + 0.1 * f * speed[c] * np.sin(yaw)
            T = T_cw @ make_T(rot_z(yaw), [x, y, 0.0])
            true_mesh = _box_mesh(*(prior * factor[c]))
            uv, _ = project(KITTI_CAM, true_mesh.vertices @ T[:3, :3].T + T[:3, 3])
            box = np.array([*uv.min(0), *uv.max(0)])
            T_fit = T.copy()
            T_fit[:3, 3] = T[:3, 3] / factor[c] - sink[f, c] * T[:3, 2]
            fits.append(VehicleFit(T_cam_from_vehicle=T_fit, shape_coeffs=np.zeros(4), dimensions_lwh=prior,
                                   vehicle_type="hatchback", mesh=_box_mesh(*prior), confidence=0.8,
                                   detection=Detection(box, 0.9, "car", "gt")))
        out.append(fits)
    return out, KITTI_CAM


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("height_m", [1.40, 1.90])
def test_a_stream_of_cars_of_known_size_gives_the_height_within_3_percent(height_m, seed):
    """Height, pitch and roll all estimated, sizes within 2 % of the prior (with 5 %, the size sample
    itself moves the height by up to 3 % with the pitch held and 7 % with it free: measured)."""
    from perceive.fitting.ground import observations_from_fits

    stream, cam = _stream_of_fits(height_m, seed=seed, size_spread=0.02)
    ids = list(range(len(stream[0])))
    obs = [o for f, fits in enumerate(stream) for o in observations_from_fits(fits, f, camera=cam, vehicle_ids=ids)]
    e = estimate_ground(obs)
    assert abs(e.height_m - height_m) < 0.03 * height_m, e
    assert abs(np.degrees(e.pitch_rad)) < 0.5 and abs(np.degrees(e.roll_rad)) < 0.5, e
    # The fitted boxes' bottom centres (no camera: not anchored on the boxes' bottom rows) sink with
    # the fitted shapes and put the camera too high.
    centre = estimate_ground([o for f, fits in enumerate(stream) for o in observations_from_fits(fits, f)])
    assert centre.height_m - height_m > 0.05 * height_m, centre


def test_frames_of_one_vehicle_count_as_one_vehicle():
    """Ten cars in twelve frames each: the estimate knows it saw ten vehicles, and its spread (whole
    cars resampled) covers what their sizes leave (5 % of the height over ten cars, about 1.6 %)."""
    from perceive.fitting.ground import observations_from_fits

    stream, cam = _stream_of_fits(1.6, seed=1)
    ids = list(range(len(stream[0])))
    tied = estimate_ground([o for f, fits in enumerate(stream)
                            for o in observations_from_fits(fits, f, camera=cam, vehicle_ids=ids)])
    loose = estimate_ground([o for f, fits in enumerate(stream) for o in observations_from_fits(fits, f, camera=cam)])
    assert tied.distinct_vehicles == 10 and loose.distinct_vehicles == tied.vehicles == 120
    assert abs(tied.height_m - 1.6) < 3 * tied.height_std_m, tied
    assert 0.005 < tied.height_std_m / 1.6 < 0.05, tied
