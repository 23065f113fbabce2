"""Dataset layout: exact labels, determinism, KITTI/Apollo export read back, resume."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmarks.metrics.a3dp import quaternions_from_euler
from core.camera import load_kitti_calib
from core.geometry import kitti_box_to_T_cam_from_vehicle, matrix_from_quat
from perceive.formats.apollo import read_pose_file
from perceive.formats.kitti import read_label_file
from synth.dataset import SAMPLE_FILES, GenConfig, camera_rig, can_fork_workers, generate_dataset
from synth.npzio import npz_bytes
from tests.synth.standin import StandinModel

N = 3


def _files(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def ds(tmp_path_factory, small_camera):
    d = tmp_path_factory.mktemp("ds")
    cfg = GenConfig(rig=camera_rig(small_camera), seed=11, min_vehicles=3, max_vehicles=12)
    generate_dataset(d, N, cfg, workers=1, model_factory=StandinModel)
    return d, cfg


def test_layout_complete(ds):
    d, _ = ds
    m = json.loads((d / "manifest.json").read_text())
    assert m["format"] == "permo-synth/1" and m["count"] == N
    for i in range(N):
        for f in SAMPLE_FILES:
            assert (d / f.format(s=f"{i:06d}")).is_file(), f


def test_label_maps_exact_and_consistent(ds):
    d, _ = ds
    for i in range(N):
        s = f"{i:06d}"
        inst = cv2.imread(str(d / "instance" / f"{s}.png"), cv2.IMREAD_UNCHANGED)
        part = cv2.imread(str(d / "part" / f"{s}.png"), cv2.IMREAD_UNCHANGED)
        z = np.load(d / "dense" / f"{s}.npz")
        uv, depth = z["uv"], z["depth"]
        lab = json.loads((d / "labels" / f"{s}.json").read_text())
        assert inst.dtype == np.uint16 and part.dtype == np.uint8 and uv.dtype == np.float32
        assert set(np.unique(part)) <= set(range(19))
        veh = inst > 0
        assert np.array_equal(veh, part > 0)
        assert np.array_equal(veh, np.isfinite(uv[..., 0])) and np.all((uv[veh] >= 0) & (uv[veh] <= 1))
        assert np.all(depth[veh] > 0)
        ids = sorted(int(v) for v in np.unique(inst) if v)
        assert ids == [v["instance_id"] for v in lab["vehicles"]] == list(range(1, len(ids) + 1))
        for v in lab["vehicles"]:
            m = inst == v["instance_id"]
            assert m.sum() == v["visible_px"]
            r, c = np.nonzero(m)
            assert v["box2d_visible_xyxy"] == [c.min(), r.min(), c.max(), r.max()]
            assert 0 <= v["occlusion"] <= 1 and 0 <= v["truncation"] <= 1
            # The per-vehicle depth at visible pixels lies inside the 3D box's depth range.
            zc = np.array(v["box3d_corners_cam"])[:, 2]
            assert depth[m].min() >= zc.min() - 1e-3 and depth[m].max() <= zc.max() + 1e-3


def test_kitti_and_apollo_export_read_back(ds):
    d, cfg = ds
    cam = cfg.rig.intrinsics
    for i in range(N):
        s = f"{i:06d}"
        calib = load_kitti_calib(d / "calib" / f"{s}.txt")
        assert np.allclose(calib.K, cam.K) and np.allclose(calib.t_cam2_from_rect, 0)
        objs = read_label_file(d / "label_2" / f"{s}.txt")
        lab = json.loads((d / "labels" / f"{s}.json").read_text())
        assert len(objs) == len(lab["vehicles"])
        for o, v in zip(objs, lab["vehicles"]):
            k = v["kitti"]
            assert o.type == v["kitti_type"] and o.occluded == k["occluded"]
            assert abs(o.truncated - v["truncation"]) <= 0.005
            assert np.allclose(o.bbox, k["bbox"], atol=0.006)
            assert np.allclose(o.dimensions, k["dimensions_hwl"], atol=1e-5)
            assert np.allclose(o.dimensions, v["dimensions_lwh"][::-1], atol=1e-5)
            # The KITTI box pose reproduces the vehicle pose (flat ground: no roll/pitch beyond the camera's).
            T = np.array(v["T_cam_from_vehicle"])
            Tk = kitti_box_to_T_cam_from_vehicle(np.array(o.location), o.rotation_y)
            heading = T[:3, :3] @ [1, 0, 0]
            hk = Tk[:3, :3] @ [1, 0, 0]
            assert np.dot(heading[[0, 2]], hk[[0, 2]]) / np.linalg.norm(heading[[0, 2]]) > 0.9999
            lo = np.array(v["box3d_vehicle_min"])
            hi = np.array(v["box3d_vehicle_max"])
            bottom = T[:3, :3] @ [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]] + T[:3, 3]
            assert np.allclose(o.location, bottom, atol=1e-5)
        cars = read_pose_file(d / "apollo" / "car_poses" / f"{s}.json")
        assert [c.pose.tolist() for c in cars] == [v["apollo_pose"] for v in lab["vehicles"]]
        for c, v in zip(cars, lab["vehicles"]):
            # The Apollo mesh posed with the Apollo pose is the vehicle mesh posed with T_cam_from_vehicle.
            R = matrix_from_quat(quaternions_from_euler(c.pose[None, :3])[0])
            p_cam = c.vertices @ R.T + c.pose[3:]
            T = np.array(v["T_cam_from_vehicle"])
            q = (p_cam - T[:3, 3]) @ T[:3, :3]  # back into the vehicle frame
            assert np.allclose(q.min(0), v["box3d_vehicle_min"], atol=2e-4)
            assert np.allclose(q.max(0), v["box3d_vehicle_max"], atol=2e-4)


def test_same_seed_byte_identical_any_worker_count(ds, tmp_path, small_camera):
    d, cfg = ds
    other = tmp_path / "again"
    generate_dataset(other, N, cfg, workers=2, model_factory=StandinModel)
    assert _files(other) == _files(d)


def test_forked_workers_same_bytes_and_resume(ds, tmp_path, small_camera):
    # This process rendered already (its GL context rules out forking), so a fresh interpreter runs
    # the forked-worker path: two samples, the second interrupted (labels lost), then all three as a
    # resume (two left, two workers).
    d, cfg = ds
    assert not can_fork_workers()
    out = tmp_path / "forked"
    code = (
        "from synth.dataset import GenConfig, camera_rig, can_fork_workers, generate_dataset\n"
        "from tests.synth.standin import StandinModel\n"
        "assert can_fork_workers()\n"
        f"cfg = GenConfig(rig=camera_rig({small_camera!r}), seed={cfg.seed}, min_vehicles={cfg.min_vehicles}, "
        f"max_vehicles={cfg.max_vehicles})\n"
        f"generate_dataset({str(out)!r}, 2, cfg, workers=2, model_factory=StandinModel)\n"
        f"import os; os.remove({str(out / 'labels' / '000001.json')!r})\n"
        f"st = generate_dataset({str(out)!r}, {N}, cfg, workers=2, model_factory=StandinModel)\n"
        "assert st['made'] == 2 and st['skipped'] == 1, st\n"
        "assert can_fork_workers()  # the parent itself never rendered\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[2], timeout=300)
    m = json.loads((out / "manifest.json").read_text())
    assert m["count"] == N
    files = _files(out)
    files["manifest.json"] = _files(d)["manifest.json"]  # the count of the first, partial run differs
    assert files == _files(d)


def test_resume_after_interruption(ds, tmp_path):
    d, cfg = ds
    r = tmp_path / "resume"
    shutil.copytree(d, r)
    # Interrupted: sample 1 lost its labels (written last), sample 2 only has its image.
    (r / "labels" / "000001.json").unlink()
    (r / "image_2" / ".000001.abc.part.png").write_bytes(b"half")  # left by a killed writer
    for f in SAMPLE_FILES[1:]:
        p = r / f.format(s="000002")
        if p.exists():
            p.unlink()
    st = generate_dataset(r, N, cfg, workers=1, model_factory=StandinModel)
    assert st["made"] == 2 and st["skipped"] == 1
    assert _files(r) == _files(d)


def test_resume_refuses_other_options(ds, tmp_path):
    from core.errors import InputError

    d, cfg = ds
    r = tmp_path / "other"
    shutil.copytree(d, r)
    with pytest.raises(InputError, match="other options"):
        generate_dataset(r, N, GenConfig(rig=cfg.rig, seed=cfg.seed + 1), workers=1, model_factory=StandinModel)


def test_npz_bytes_reproducible():
    a = {"uv": np.arange(6, dtype=np.float32).reshape(3, 2)}
    assert npz_bytes(a) == npz_bytes(a)
