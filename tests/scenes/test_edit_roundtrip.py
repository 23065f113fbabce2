"""``permo scene edit`` on a capture file: every operation in one edit file, the edited scene read
back from USD, glTF, OpenSCENARIO and the capture file, the rerun recording, bad input, Blender."""

import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest
from export_fixtures import read_xosc_trajectories
from pxr import Usd, UsdGeom
from test_edit import lane_scene

from assets_out.axes import quat_yup_to_zup, yup_to_zup
from assets_out.gltf_builder import read_accessor, read_glb
from core.geometry import make_T, matrix_from_quat
from permo_cli.main import permo_main
from scenes.capture_file import read_capture_file, read_scene_file, write_capture_file
from scenes.edit import apply_edits
from scenes.edit_file import load_edits

EVERY_OP = """\
- {op: remove, track: 3}
- {op: retime, track: 2, time_offset_s: 2.0}
- {op: swap, track: 2, type: van, colour: red}
- {op: insert, type: suv, colour: blue, copy_of: 1, lateral_m: -3.5}
- {op: move, track: 1, lateral_m: 3.5, from_s: 0.5, to_s: 2.0}
- {op: insert, type: hatchback, colour: white, waypoints: [[0.0, 15, -10, 0.2], [3.0, 35, -8.5, 0.0]]}
- {op: retime, track: 4, speed_scale: 0.75}
- {op: swap, track: 5, with_track: 4}
- {op: keep_only, select: {max_distance_m: 100}}
- {op: mirror}
"""
OUTS = ("edited.usda", "edited.glb", "edited.xosc", "edited.permo.json")


@pytest.fixture(scope="module")
def edited(tmp_path_factory):
    d = tmp_path_factory.mktemp("edit")
    write_capture_file(d / "scene.permo.json", lane_scene(), d / "scene_assets", write_assets=True)
    (d / "edits.yaml").write_text(EVERY_OP)
    rc = permo_main(["scene", "edit", str(d / "scene.permo.json"), "--edits", str(d / "edits.yaml"),
                     *[a for o in OUTS for a in ("--out", str(d / o))], "--rerun", f"save:{d / 'edited.rrd'}", "-q"])
    assert rc == 0
    # what the edits must give, computed on the scene as read from the capture file
    expected = apply_edits(read_capture_file(d / "scene.permo.json"), load_edits(d / "edits.yaml")).scene
    return d, expected


def test_the_expected_scene_has_every_edit(edited):
    _, exp = edited
    assert [t.track_id for t in exp.tracks] == [1, 2, 4, 5, 6]
    by_id = {t.track_id: t for t in exp.tracks}
    assert by_id[2].vehicle_type == "van" and by_id[2].frame_indices[0] == 20
    assert by_id[6].vehicle_type == "hatchback" and by_id[5].vehicle_type == "hatchback"
    # mirrored: track 1 ends in the (now) right half of the road, the copy on the far shoulder
    assert by_id[1].translations[-1, 1] == pytest.approx(-1.75) and by_id[5].translations[0, 1] == pytest.approx(5.25)


def _check_tracks(got: dict, exp, atol: float) -> None:
    assert sorted(got) == [t.track_id for t in exp.tracks]
    for t in exp.tracks:
        frames, trans, quats = got[t.track_id]
        assert np.array_equal(frames, t.frame_indices), t.track_id
        assert np.allclose(trans, t.translations, atol=atol), t.track_id
        assert np.allclose(np.abs(np.sum(quats * t.quaternions_xyzw, axis=1)), 1.0, atol=atol), t.track_id


def test_usd_round_trip(edited):
    d, exp = edited
    stage = Usd.Stage.Open(str(d / "edited.usda"))
    assert not stage.GetPrimAtPath("/World/Vehicles/track_3").IsValid()
    for t in exp.tracks:
        prim = stage.GetPrimAtPath(f"/World/Vehicles/track_{t.track_id}")
        for f, p, q in zip(t.frame_indices, t.translations, t.quaternions_xyzw):
            M = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode(float(f)))).T
            assert np.allclose(M, make_T(matrix_from_quat(q), p), atol=1e-5)
    back = read_scene_file(d / "edited.usda")  # the project's own USD reader (edit input works on USD too)
    _check_tracks({t.track_id: (t.frame_indices, t.translations, t.quaternions_xyzw) for t in back.tracks}, exp, 1e-5)
    assert np.allclose(back.T_world_from_cam, exp.T_world_from_cam, atol=1e-6)
    assert back.camera.cx == pytest.approx(exp.camera.cx)  # mirrored principal point


def test_gltf_round_trip(edited):
    d, exp = edited
    doc, binary = read_glb((d / "edited.glb").read_bytes())
    names = [n["name"] for n in doc["nodes"]]
    anim = doc["animations"][0]
    got = {}
    for t in exp.tracks:
        node = names.index(f"track_{t.track_id}")
        ch = {c["target"]["path"]: anim["samplers"][c["sampler"]] for c in anim["channels"] if c["target"]["node"] == node}
        times = read_accessor(doc, binary, ch["translation"]["input"])
        got[t.track_id] = (np.round(times * exp.fps).astype(int),
                           yup_to_zup(read_accessor(doc, binary, ch["translation"]["output"])),
                           quat_yup_to_zup(read_accessor(doc, binary, ch["rotation"]["output"])))
    _check_tracks(got, exp, 1e-5)


def test_openscenario_round_trip(edited):
    d, exp = edited
    root = ET.parse(d / "edited.xosc").getroot()
    assert [o.get("name") for o in root.findall("./Entities/ScenarioObject")] == [f"track_{t.track_id}" for t in exp.tracks]
    f0 = exp.frame_indices[0]
    trajectories = read_xosc_trajectories(d / "edited.xosc")  # through the road it lies on
    got = {}
    for t in exp.tracks:
        times, trans, q = trajectories[f"track_{t.track_id}"]
        got[t.track_id] = (np.round(times * exp.fps).astype(int) + f0, trans, q)
    _check_tracks(got, exp, 1e-6)


def test_capture_file_round_trip_is_exact_and_editable_again(edited, tmp_path):
    d, exp = edited
    back = read_capture_file(d / "edited.permo.json")
    _check_tracks({t.track_id: (t.frame_indices, t.translations, t.quaternions_xyzw) for t in back.tracks}, exp, 0)
    assert {t.track_id: t.vehicle_type for t in back.tracks} == {t.track_id: t.vehicle_type for t in exp.tracks}
    (tmp_path / "undo.yaml").write_text("- {op: mirror}\n- {op: remove, track: [5, 6]}\n")
    assert permo_main(["scene", "edit", str(d / "edited.permo.json"), "--edits", str(tmp_path / "undo.yaml"),
                       "--out", str(tmp_path / "again.glb"), "-q"]) == 0
    # a USD scene written by the project is an edit input too
    assert permo_main(["scene", "edit", str(d / "edited.usda"), "--edits", str(tmp_path / "undo.yaml"),
                       "--out", str(tmp_path / "undone.permo.json"), "-q"]) == 0
    again = read_capture_file(tmp_path / "undone.permo.json")
    assert [t.track_id for t in again.tracks] == [1, 2, 4]
    t1 = next(t for t in again.tracks if t.track_id == 1)
    assert np.allclose(t1.translations[-1], [8.0 + 8.0 * 3.9, 1.75, 0.0], atol=1e-5)  # mirrored back, lane changed


def test_rerun_recording_is_written(edited):
    d, _ = edited
    rrd = d / "edited.rrd"
    assert rrd.read_bytes()[:4] == b"RRF2" and rrd.stat().st_size > 20_000


@pytest.mark.parametrize("edits, message", [
    ("- {op: shift, track: 1}", "unknown op 'shift'"),
    ("- {op: move, track: 1, lateral: 3.5}", "unknown field 'lateral' (did you mean 'lateral_m'?)"),
    ("- {op: move, track: 1, lateral_m: 3.5}", "edit 1 (move): tracks 1 and 2 overlap at frames 35-39"),
    ("- {op: remove, track: 8}", "edit 1 (remove): no track 8 in the scene"),
])
def test_bad_edits_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, edits, message):
    write_capture_file(tmp_path / "scene.permo.json", lane_scene(), tmp_path / "scene_assets", write_assets=True)
    (tmp_path / "edits.yaml").write_text(edits)
    rc = permo_main(["scene", "edit", str(tmp_path / "scene.permo.json"), "--edits", str(tmp_path / "edits.yaml"),
                     "--out", str(tmp_path / "out.usda"), "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and message in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "out.usda").exists() and not (tmp_path / "out_assets").exists()


def test_allow_overlap_writes_the_overlapping_scene(tmp_path, capsys):
    write_capture_file(tmp_path / "scene.permo.json", lane_scene(), tmp_path / "scene_assets", write_assets=True)
    (tmp_path / "edits.yaml").write_text("- {op: move, track: 1, lateral_m: 3.5}\n")
    rc = permo_main(["scene", "edit", str(tmp_path / "scene.permo.json"), "--edits", str(tmp_path / "edits.yaml"),
                     "--out", str(tmp_path / "out.glb"), "--allow-overlap"])
    assert rc == 0 and "1 overlap(s) allowed" in capsys.readouterr().out
    assert (tmp_path / "out.glb").is_file()


@pytest.mark.blender
@pytest.mark.slow
def test_blender_imports_the_edited_scene(edited, tmp_path):
    import json

    from test_blender_import import run_blender_script

    d, exp = edited
    dump = tmp_path / "poses.json"
    frames = (3, 12, 25)
    run_blender_script(str(d / "edited.usda"), "--dump-json", str(dump), "--frames", *map(str, frames))
    got = json.loads(dump.read_text())
    assert sorted(got["vehicles"]) == sorted(f"track_{t.track_id}" for t in exp.tracks)
    for t in exp.tracks:
        for f in frames:
            alive = t.frame_indices[0] <= f <= t.frame_indices[-1]
            assert got["visible"][f"track_{t.track_id}"][str(f)] == alive
            if alive:
                i = int(np.flatnonzero(t.frame_indices == f)[0])
                want = make_T(matrix_from_quat(t.quaternions_xyzw[i]), t.translations[i])
                assert np.allclose(np.array(got["vehicles"][f"track_{t.track_id}"][str(f)]), want, atol=1e-4)


def test_capture_preview_renders_the_edited_scene(edited):
    """scenes.preview (permo-capture --preview) on the edited scene: the inserted waypoint car is
    drawn where it was put, the removed van is gone."""
    from core.types import Frame
    from scenes.preview import preview_frame, render_frame, write_preview

    d, exp = edited
    cam = exp.camera
    i = 15
    _, mask, posed = render_frame(exp, i, cam)
    assert sorted(t.track_id for t, _ in posed) == [t.track_id for t in exp.tracks if 15 in t.frame_indices]
    t6 = next(t for t in exp.tracks if t.track_id == 6)
    T_cw = np.linalg.inv(exp.T_world_from_cam[i])
    p = T_cw[:3, :3] @ (t6.translations[list(t6.frame_indices).index(15)] + [0, 0, 0.7]) + T_cw[:3, 3]
    u, v = p[0] / p[2] * cam.fx + cam.cx, p[1] / p[2] * cam.fy + cam.cy
    assert mask[round(v), round(u)]
    panel = preview_frame(exp, i, np.full((cam.height, cam.width, 3), 90, np.uint8), cam)
    assert panel.shape == (cam.height, 2 * cam.width, 3)
    frames = [Frame(index=f, time_s=f / exp.fps, image=np.full((cam.height, cam.width, 3), 90, np.uint8), camera=cam)
              for f in (14, 15, 16)]
    out = write_preview(d / "edited_preview.mp4", exp, frames)
    cap = cv2.VideoCapture(str(out))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 3
    cap.release()
