"""Per-track texture from the best few views (scenes.best_views)."""

from __future__ import annotations

import numpy as np
import pytest

from core.geometry import R_CAM_FROM_VEHICLE_RY0, make_T, rot_y
from core.types import CameraIntrinsics, VehicleFit


@pytest.fixture(scope="module")
def scene():
    from perceive.vehicle_model import load_default_model

    model = load_default_model()
    s = np.zeros(model.num_components, np.float32)
    mesh = model.mesh(s)
    cam = CameraIntrinsics(fx=700.0, fy=700.0, cx=320.0, cy=120.0, width=640, height=240)
    fit = VehicleFit(T_cam_from_vehicle=make_T(rot_y(0.7) @ R_CAM_FROM_VEHICLE_RY0, [0.0, 1.5, 10.0]),
                     shape_coeffs=s, dimensions_lwh=model.dimensions(mesh.vertices), vehicle_type="notchback",
                     mesh=mesh, confidence=0.9)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (cam.height, cam.width, 3), dtype=np.uint8)
    return model, cam, fit, image


def test_keeps_the_n_largest_views_and_completes_once(scene):
    from scenes.best_views import BestViews

    model, cam, fit, image = scene
    bv = BestViews(2, model.template)
    # The same vehicle seen over five frames with more or less of it left unoccluded: the observed
    # instance map gives it k + 1 = 1 on a varying share of the image.
    from perceive.texture.visible import render_fits

    own = render_fits(cam, [fit]).instance == 1
    cols = np.flatnonzero(own.any(0))
    shares = [0.3, 0.9, 0.5, 1.0, 0.2]
    for f, share in enumerate(shares):
        im = np.zeros(own.shape, np.int32)
        cut = cols[0] + int(share * (cols[-1] - cols[0] + 1))
        im[:, :cut][own[:, :cut]] = 1
        bv.offer_frame(image, cam, [fit], im, [(7, 0)], frame_index=f)
    kept = sorted(v.frame_index for v in bv._views[7])
    assert kept == [1, 3]  # the two largest unoccluded views
    # Views are chosen before anything is rendered: none is sampled until the track is textured,
    # then only the two kept ones.
    assert bv.textured_views == 0
    tex = bv.texture(7)
    assert bv.textured_views == 2
    assert tex is not None and bv.completions == 1 and 7 not in bv.pending()
    inside = np.asarray(model.template.atlas_part) >= 0
    assert (np.asarray(tex.source)[inside] > 0).all()  # completed everywhere
    assert (np.asarray(tex.source) == 1).sum() > 1000  # with real observed texels
    assert bv.texture(7) is None
    with pytest.raises(ValueError):
        BestViews(0, model.template)


def test_occluded_vehicle_is_not_offered(scene):
    from scenes.best_views import BestViews

    model, cam, fit, image = scene
    bv = BestViews(3, model.template)
    bv.offer_frame(image, cam, [fit], np.zeros((cam.height, cam.width), np.int32), [(1, 0)], 0)
    assert bv.pending() == [] and bv.textured_views == 0


def test_a_views_window_samples_the_texels_the_whole_frame_gives(scene):
    from perceive.texture.api import visible_states
    from scenes.best_views import crop_view

    model, cam, fit, image = scene
    # A second vehicle in front of part of the first: the window keeps its occlusion.
    near = VehicleFit(T_cam_from_vehicle=make_T(rot_y(0.2) @ R_CAM_FROM_VEHICLE_RY0, [2.5, 1.5, 7.0]),
                      shape_coeffs=fit.shape_coeffs, dimensions_lwh=fit.dimensions_lwh, vehicle_type="notchback",
                      mesh=fit.mesh, confidence=0.8)
    fits = [fit, near]
    inst = np.zeros((cam.height, cam.width), np.int32)
    whole = visible_states(image, cam, fits, model.template, inst, only=[0])[0]
    crop = crop_view(image, cam, fits, inst, 0)
    assert crop.image.shape[0] * crop.image.shape[1] < 0.7 * cam.width * cam.height
    part = visible_states(crop.image, crop.camera, list(crop.fits), model.template, crop.instance_map, only=[0])[0]
    seen = whole.confidence > 0
    assert seen.sum() > 1000
    np.testing.assert_array_equal(part.confidence > 0, seen)
    # OpenCV's bilinear sampling rounds the sample position to 1/32 pixel in float32, and the
    # window's smaller coordinates round a few samples of this random image differently.
    diff = np.abs(part.rgb[seen] - whole.rgb[seen])
    assert (diff < 1e-3).mean() > 0.999 and diff.mean() < 0.01
    far = VehicleFit(T_cam_from_vehicle=make_T(R_CAM_FROM_VEHICLE_RY0, [60.0, 1.5, 10.0]), shape_coeffs=fit.shape_coeffs,
                     dimensions_lwh=fit.dimensions_lwh, vehicle_type="notchback", mesh=fit.mesh, confidence=0.8)
    assert crop_view(image, cam, [far], inst, 0) is None  # outside the image
