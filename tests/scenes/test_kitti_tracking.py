"""KITTI tracking text: parsed back, geometry consistent with the camera, out-of-view states left out."""

import numpy as np
import pytest

from export_fixtures import straight_track
from perceive.geometry import kitti_box_to_T_cam_from_vehicle
from scenes.export import export_scene
from scenes.kitti_tracking import kitti_rows, parse_kitti_tracking


def test_round_trip_and_geometry(tmp_path, moving_scene):
    path = export_scene(moving_scene, tmp_path / "tracks.txt")[-1]
    assert path.read_text().count("\n") == len(path.read_text().splitlines())
    rows = parse_kitti_tracking(path.read_text())
    ref = kitti_rows(moving_scene)
    assert len(rows) == len(ref) > 0
    assert [(r.frame, r.track_id) for r in rows] == sorted((r.frame, r.track_id) for r in rows)
    by_track = {t.track_id: t for t in moving_scene.tracks}
    cam = moving_scene.camera
    for r in rows:
        track = by_track[r.track_id]
        k = int(np.searchsorted(track.frame_indices, r.frame))
        assert track.frame_indices[k] == r.frame
        assert r.type == ("Van" if track.vehicle_type == "van" else "Car")
        assert r.dimensions_hwl == pytest.approx(tuple(track.dimensions_lwh[[2, 1, 0]]), abs=1e-4)
        # the box's bottom centre, back in the world, is the track position (4 decimals in the file)
        T_world = moving_scene.T_world_from_cam[r.frame] @ kitti_box_to_T_cam_from_vehicle(np.array(r.location),
                                                                                           r.rotation_y)
        assert np.allclose(T_world[:3, 3], track.translations[k], atol=1e-3)
        heading = T_world[:3, :3] @ [1, 0, 0]
        q = track.quaternions_xyzw[k]
        yaw = 2 * np.arctan2(q[2], q[3])  # these tracks are nearly pure yaw
        assert np.allclose(heading[:2], [np.cos(yaw), np.sin(yaw)], atol=0.05)
        assert r.alpha == pytest.approx(np.angle(np.exp(1j * (r.rotation_y - np.arctan2(*r.location[::2])))),
                                        abs=1e-5)
        # the 2D box holds the projected bottom centre and lies in the image
        u = cam.fx * r.location[0] / r.location[2] + cam.cx
        v = cam.fy * r.location[1] / r.location[2] + cam.cy
        x1, y1, x2, y2 = r.box_xyxy
        assert -0.5 <= x1 < x2 <= cam.width - 0.5 and -0.5 <= y1 < y2 <= cam.height - 0.5
        if r.truncated == 0:
            assert x1 - 0.01 <= u <= x2 + 0.01 and y1 - 0.01 <= v <= y2 + 0.01
        assert r.score == pytest.approx(track.confidence)


def test_states_behind_the_camera_are_left_out(static_scene):
    from dataclasses import replace

    behind = straight_track(9, static_scene.frame_indices, static_scene.fps, start_xy=(-20.0, 0.0), speed=0.0)
    rows = kitti_rows(replace(static_scene, tracks=(behind,)))
    assert rows == []


def test_parser_rejects_short_lines():
    with pytest.raises(ValueError, match="line 1"):
        parse_kitti_tracking("0 1 Car 0 0\n")
