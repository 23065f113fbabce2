"""Visible texels through fitted meshes: occluders do not leak, outputs and the debug figure,
complete textures on real KITTI frames (external)."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

from core.geometry import kitti_box_to_T_cam_from_vehicle, make_T
from core.types import CameraIntrinsics, VehicleFit
from perceive.texture import TextureConfig, debug_figure, texture_vehicles, write_texture_outputs
from perceive.texture.complete import VISIBLE


@pytest.fixture(scope="module")
def model():
    from perceive.vehicle_model import load_default_model

    return load_default_model()


def _fit(model, T, vtype="notchback", dims_lwh=None):
    s = model.type_mean_coeffs(vtype)
    mesh = model.mesh(s)
    if dims_lwh is not None:
        v = np.asarray(mesh.vertices, np.float64)
        d = model.dimensions(v).astype(np.float64)
        lo = v[np.asarray(model.template.box_vertex_mask)].min(0)
        hi = v[np.asarray(model.template.box_vertex_mask)].max(0)
        ctr = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0])
        v = (v - ctr) * (np.asarray(dims_lwh, np.float64) / d) + np.array([0, 0, 0.0])
        v[:, 2] -= v[np.asarray(model.template.box_vertex_mask), 2].min()
        mesh = dataclasses.replace(mesh, vertices=v.astype(np.float32))
    return VehicleFit(T_cam_from_vehicle=T, shape_coeffs=s, dimensions_lwh=model.dimensions(mesh.vertices),
                      vehicle_type=vtype, mesh=mesh, confidence=1.0)


def test_occluder_does_not_leak_into_the_car_behind(model, tmp_path):
    from perceive.render.scene import RenderVehicle, SceneGeometry

    cam = CameraIntrinsics(fx=700, fy=700, cx=319.5, cy=239.5, width=640, height=480)
    front = _fit(model, kitti_box_to_T_cam_from_vehicle(np.array([-0.8, 1.6, 9.0]), 0.0))
    back = _fit(model, kitti_box_to_T_cam_from_vehicle(np.array([1.2, 1.6, 15.0]), 0.3))
    geo = SceneGeometry(cam, [RenderVehicle(f.mesh, f.T_cam_from_vehicle) for f in (front, back)])
    lab = geo.labels(geo.hits(geo.rasterize()))
    img = np.full((cam.height, cam.width, 3), 128, np.uint8)
    img[lab.instance == 1] = (230, 20, 20)
    img[lab.instance == 2] = (20, 20, 230)
    assert (lab.instance == 2).sum() > 2000 and (lab.instance == 1).sum() > 5000
    stages: list = []
    texs = texture_vehicles(img, cam, [front, back], model.template, config=TextureConfig(keep_stages=True), stages_out=stages)
    assert len(texs) == 2 and len(stages) == 2
    vis_back = texs[1].source == VISIBLE
    assert vis_back.sum() > 1000
    rgb = texs[1].atlas[vis_back].astype(int)
    # No red (and no grey background) in what the back car shows.
    assert rgb[:, 0].max() < 40 and rgb[:, 2].min() > 200
    vis_front = texs[0].source == VISIBLE
    assert texs[0].atlas[vis_front][:, 0].min() > 200 and texs[0].atlas[vis_front][:, 2].max() < 40
    # The occluded part of the back car is not marked visible: far fewer texels than the front one.
    assert vis_back.sum() < 0.8 * vis_front.sum()
    # Same with an observed instance map that gives the overlap to the front car.
    texs2 = texture_vehicles(img, cam, [front, back], model.template, instance_map=lab.instance.astype(np.int32))
    assert texs2[1].atlas[texs2[1].source == VISIBLE][:, 0].max() < 40
    # Complete (no empty texel inside the charts) and written out.
    inside = np.asarray(model.template.atlas_part) >= 0
    for t in texs:
        assert np.all(t.source[inside] > 0)
    paths = write_texture_outputs(tmp_path, 1, texs[1], debug_stages=stages[1], fit=back)
    a = cv2.imread(str(paths["texture"]))
    assert a.shape == (512, 512, 3)
    c = cv2.imread(str(paths["confidence"]), cv2.IMREAD_UNCHANGED)
    assert c.dtype == np.uint8 and c.shape == (512, 512)
    fig = cv2.imread(str(paths["stages"]))
    assert fig.shape[1] > 4 * 300 and fig.shape[0] > 384 + 128 + 100  # atlases, source strips, renders
    meta = json.loads((tmp_path / "vehicle_001_texture.json").read_text())
    assert meta["texels_by_source"]["visible"] == int(vis_back.sum())
    assert debug_figure(stages[0]).dtype == np.uint8


@pytest.mark.external
def test_kitti_frames_get_complete_textures(testdata, model):
    from core.camera import load_kitti_calib
    from perceive.formats.kitti import read_label_file

    root = testdata / "kitti_object" / "training"
    inside = np.asarray(model.template.atlas_part) >= 0
    n_cars = 0
    for stem in ("000000", "000001", "000002", "000003", "000008"):
        bgr = cv2.imread(str(root / "image_2" / f"{stem}.png"))
        img = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        calib = load_kitti_calib(root / "calib" / f"{stem}.txt")
        cam = calib.intrinsics(img.shape[1], img.shape[0])
        T_off = make_T(np.eye(3), calib.t_cam2_from_rect)
        fits = []
        for o in read_label_file(root / "label_2" / f"{stem}.txt"):
            if o.type not in ("Car", "Van"):
                continue
            h, w, l = o.dimensions
            T = T_off @ kitti_box_to_T_cam_from_vehicle(np.asarray(o.location), o.rotation_y)
            fits.append(_fit(model, T, "van" if o.type == "Van" else "notchback", (l, w, h)))
        if not fits:
            continue
        texs = texture_vehicles(img, cam, fits, model.template)
        for t in texs:
            n_cars += 1
            assert t.atlas.shape == (512, 512, 3)
            assert np.all(t.source[inside] > 0), "holes in a KITTI texture"
            assert np.all(np.isfinite(t.confidence)) and t.confidence.max() <= 1.0
    assert n_cars >= 5


@pytest.mark.external
def test_dashcam_frames_get_complete_textures(testdata, model):
    """Real dashcam stills: cars found by the embedded detector, each placed from its box (ground
    plane 1.2 m below the camera, heading along the road, type-mean shape: a crude stand-in for the
    dense fit, which needs trained weights) -> every texture complete, with seen texels."""
    from perceive.detect import make_detector

    root = testdata / "dashcam_udacity"
    K = np.asarray(json.loads((root / "camera_intrinsics.json").read_text())["K"])
    det = make_detector("ssd-mobilenet")
    inside = np.asarray(model.template.atlas_part) >= 0
    n_cars = 0
    for name in ("test1.jpg", "test4.jpg"):
        img = cv2.cvtColor(cv2.imread(str(root / "test_images" / name)), cv2.COLOR_BGR2RGB)
        cam = CameraIntrinsics(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], width=img.shape[1], height=img.shape[0])
        fits = []
        for d in det.detect(img):
            x1, _, x2, y2 = (float(v) for v in d.box_xyxy)
            if d.label != "car" or d.score < 0.5 or y2 - cam.cy < 5:
                continue
            z = cam.fy * 1.2 / (y2 - cam.cy) + 2.2
            x = ((x1 + x2) / 2 - cam.cx) / cam.fx * z
            fits.append(_fit(model, kitti_box_to_T_cam_from_vehicle(np.array([x, 1.2, z]), -np.pi / 2)))
        if not fits:
            continue
        for t in texture_vehicles(img, cam, fits, model.template):
            n_cars += 1
            assert np.all(t.source[inside] > 0), "holes in a dashcam texture"
            assert (t.source == VISIBLE).sum() > 200
    assert n_cars >= 2


def test_instance_map_from_dense_masks():
    from core.types import DenseCorrespondence, Detection
    from perceive.texture import instance_map_from_dense

    cam = CameraIntrinsics(fx=100, fy=100, cx=15.5, cy=9.5, width=32, height=20)

    def dense(box, mask):
        det = Detection(box_xyxy=np.array(box, np.float32), score=1.0, label="car", detector="gt")
        h, w = mask.shape
        return DenseCorrespondence(detection=det, box_xyxy=np.array(box, np.float32), mask=mask,
                                   part=np.zeros((h, w), np.uint8), uv=np.full((h, w, 2), np.nan, np.float32),
                                   type_probs=np.full(7, 1 / 7, np.float32))

    a = dense((0, 0, 16, 16), np.ones((4, 4), bool))
    m = np.zeros((4, 4), bool)
    m[:, 2:] = True  # right half of a box over columns 8..24
    b = dense((8, 0, 24, 16), m)
    im = instance_map_from_dense([a, b], cam)
    assert im.shape == (20, 32)
    assert np.all(im[:16, :16] == 1)          # the first vehicle keeps the overlap
    assert np.all(im[:16, 16:24] == 2)        # the second's mask right of it
    assert np.all(im[16:] == 0) and np.all(im[:, 25:] == 0)
