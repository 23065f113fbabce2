"""KITTI tracking text of a scene: read back with the tracking package's reader, geometry consistent
with the camera, out-of-view states left out."""

import numpy as np
import pytest
from export_fixtures import straight_track

from core.geometry import kitti_box_to_T_cam_from_vehicle
from scenes.export import export_scene
from scenes.kitti_tracking import kitti_rows, read_kitti_tracking


def test_round_trip_and_geometry(tmp_path, moving_scene):
    path = export_scene(moving_scene, tmp_path / "tracks.txt")[-1]
    rows = read_kitti_tracking(path)
    assert len(rows) == len(kitti_rows(moving_scene)) > 0
    assert [(r.frame, r.track_id) for r in rows] == sorted((r.frame, r.track_id) for r in rows)
    by_track = {t.track_id: t for t in moving_scene.tracks}
    assert {r.track_id for r in rows} == set(by_track)
    cam = moving_scene.camera
    for r in rows:
        track = by_track[r.track_id]
        k = int(np.searchsorted(track.frame_indices, r.frame))
        assert track.frame_indices[k] == r.frame
        assert r.type == ("Van" if track.vehicle_type == "van" else "Car")
        assert r.dims_hwl == pytest.approx(track.dimensions_lwh[[2, 1, 0]], abs=1e-4)
        # the box's bottom centre, back in the world, is the track position (4 decimals in the file)
        T_world = moving_scene.T_world_from_cam[r.frame] @ kitti_box_to_T_cam_from_vehicle(r.location, r.rotation_y)
        assert np.allclose(T_world[:3, 3], track.translations[k], atol=1e-3)
        q = track.quaternions_xyzw[k]
        yaw = 2 * np.arctan2(q[2], q[3])  # these tracks are nearly pure yaw
        assert np.allclose((T_world[:3, :3] @ [1, 0, 0])[:2], [np.cos(yaw), np.sin(yaw)], atol=0.05)
        assert r.score == pytest.approx(track.confidence)
        if r.has_box:  # the 2D box lies in the image and holds the projected bottom centre when untruncated
            x1, y1, x2, y2 = r.bbox_xyxy
            assert 0 <= x1 < x2 <= cam.width - 1 and 0 <= y1 < y2 <= cam.height - 1
            u = cam.fx * r.location[0] / r.location[2] + cam.cx
            v = cam.fy * r.location[1] / r.location[2] + cam.cy
            if r.truncated == 0:
                assert x1 - 0.01 <= u <= x2 + 0.01 and y1 - 0.01 <= v <= y2 + 0.01


def test_states_behind_the_camera_are_left_out(static_scene):
    from dataclasses import replace

    behind = straight_track(9, static_scene.frame_indices, static_scene.fps, start_xy=(-20.0, 0.0), speed=0.0)
    assert kitti_rows(replace(static_scene, tracks=(behind,))) == []
