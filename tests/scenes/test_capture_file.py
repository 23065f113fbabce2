"""scene.permo.json: exact round trips, reading a USD scene back, and `permo scene convert`."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from assets_out.axes import quat_yup_to_zup, yup_to_zup
from assets_out.gltf_builder import read_accessor, read_glb
from core.errors import InputError
from scenes.capture_file import read_capture_file, read_scene_file, write_capture_file
from scenes.export import export_scene, export_scenes
from tests.cli_probe import BIN


def assert_same_scene(a, b, pose_atol=0.0, maps=True):
    """``maps``: compare the texture confidence/source maps too (only capture files carry them)."""
    assert a.fps == b.fps and a.camera == b.camera and a.source == b.source
    np.testing.assert_array_equal(a.frame_indices, b.frame_indices)
    np.testing.assert_allclose(a.T_world_from_cam, b.T_world_from_cam, atol=max(pose_atol, 1e-12))
    assert [t.track_id for t in a.tracks] == [t.track_id for t in b.tracks]
    for s, t in zip(a.tracks, b.tracks):
        np.testing.assert_array_equal(s.frame_indices, t.frame_indices)
        np.testing.assert_array_equal(s.observed, t.observed)
        np.testing.assert_allclose(s.translations, t.translations, atol=max(pose_atol, 1e-12))
        dots = np.abs(np.sum(s.quaternions_xyzw * t.quaternions_xyzw, axis=1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-9)
        assert s.vehicle_type == t.vehicle_type and s.confidence == pytest.approx(t.confidence, abs=1e-6)
        assert s.motion == t.motion
        np.testing.assert_allclose(s.shape_coeffs, t.shape_coeffs, atol=1e-6)
        np.testing.assert_allclose(s.dimensions_lwh, t.dimensions_lwh, atol=1e-6)
        np.testing.assert_array_equal(s.mesh.faces, t.mesh.faces)
        np.testing.assert_array_equal(s.mesh.face_part, t.mesh.face_part)
        np.testing.assert_allclose(s.mesh.vertices, t.mesh.vertices, atol=1e-6)
        np.testing.assert_allclose(s.mesh.uv[s.mesh.uv_faces], t.mesh.uv[t.mesh.uv_faces], atol=1e-6)
        assert (s.texture is None) == (t.texture is None)
        if s.texture is not None:
            np.testing.assert_array_equal(s.texture.atlas, t.texture.atlas)
            if not maps:
                continue
            np.testing.assert_array_equal(s.texture.source, t.texture.source)
            np.testing.assert_array_equal(s.texture.confidence > 0, t.texture.confidence > 0)
            np.testing.assert_allclose(s.texture.confidence, t.texture.confidence, atol=1 / 255)


def test_capture_file_round_trip_is_exact(tmp_path, moving_scene):
    path = tmp_path / "scene.permo.json"
    written = write_capture_file(path, moving_scene, tmp_path / "scene_assets", write_assets=True)
    assert written[-1] == path
    d = json.loads(path.read_text())
    assert {"format", "fps", "camera", "tracks"} <= set(d)
    assert set(d["camera"]) == {"intrinsics", "frames", "T_world_from_cam"}
    tr = d["tracks"][0]
    assert {"track_id", "type", "dimensions_lwh", "shape_coeffs", "assets", "frames", "translations",
            "quaternions_xyzw"} <= set(tr)
    assert tr["assets"]["usd"] == "scene_assets/track_1.usd" and (tmp_path / tr["assets"]["usd"]).is_file()
    back = read_capture_file(path)
    assert_same_scene(moving_scene, back)
    # poses survive bit for bit (shortest repr floats)
    for s, t in zip(moving_scene.tracks, back.tracks):
        assert np.array_equal(s.translations, t.translations) and np.array_equal(s.quaternions_xyzw, t.quaternions_xyzw)


def test_capture_file_moves_with_its_folder(tmp_path, static_scene):
    src = tmp_path / "a"
    write_capture_file(src / "s.permo.json", static_scene, src / "s_assets", write_assets=True)
    os.rename(src, tmp_path / "b")
    back = read_capture_file(tmp_path / "b" / "s.permo.json")
    assert_same_scene(static_scene, back)


@pytest.mark.parametrize("flatten", [False, True])
def test_usd_scene_reads_back(tmp_path, moving_scene, flatten):
    usd = export_scene(moving_scene, tmp_path / "scene.usda", flatten=flatten)[-1]
    # The asset .usd's float mesh and the double time samples: nothing is lost but float rounding.
    back = read_scene_file(usd)
    assert_same_scene(moving_scene, back, pose_atol=1e-9, maps=False)


def _glb_poses(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    doc, binary = read_glb(path.read_bytes())
    names = [n["name"] for n in doc["nodes"]]
    anim = doc["animations"][0]
    out = {}
    for ch in anim["channels"]:
        name = names[ch["target"]["node"]]
        s = anim["samplers"][ch["sampler"]]
        out.setdefault(name, {})[ch["target"]["path"]] = read_accessor(doc, binary, s["output"])
    return {k: (yup_to_zup(v["translation"]), quat_yup_to_zup(v["rotation"])) for k, v in out.items()
            if k.startswith("track_")}


def run_permo(args, cwd):
    return subprocess.run([str(BIN / "permo"), *args], check=False, cwd=cwd, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYTHONWARNINGS": "ignore"})


def test_convert_usd_to_permo_json_to_glb_keeps_poses(tmp_path, moving_scene):
    """The issue's round trip: USD -> permo.json -> glb, every vehicle pose within 1 mm."""
    export_scene(moving_scene, tmp_path / "scene.usd")
    r = run_permo(["scene", "convert", "scene.usd", "--out", "c.permo.json"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "c_assets" / "track_1.usd").is_file()
    r = run_permo(["scene", "convert", "c.permo.json", "--out", "c.glb", "--out", "c.xosc", "--out", "c.txt"], tmp_path)
    assert r.returncode == 0, r.stderr
    from scenes.validate import validate_file

    for name in ("c.glb", "c.xosc", "c.xodr", "c.txt"):
        assert validate_file(tmp_path / name) == [], name
    poses = _glb_poses(tmp_path / "c.glb")
    for track in moving_scene.tracks:
        t, q = poses[f"track_{track.track_id}"]
        assert np.max(np.linalg.norm(t - track.translations, axis=1)) < 1e-3
        dots = np.abs(np.sum(q * track.quaternions_xyzw, axis=1))
        assert np.all(1.0 - dots < 1e-6)  # well under 1 mm at the corners of a car


def test_convert_refuses_bad_input_with_one_line(tmp_path, static_scene):
    (tmp_path / "x.permo.json").write_text('{"format": "other"}')
    r = run_permo(["scene", "convert", "x.permo.json", "--out", "y.glb"], tmp_path)
    assert r.returncode == 2 and "format" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run_permo(["scene", "convert", "missing.permo.json", "--out", "y.glb"], tmp_path)
    assert r.returncode == 2 and "no such file" in r.stderr
    export_scene(static_scene, tmp_path / "s.usda")
    (tmp_path / "y.glb").write_text("keep")
    r = run_permo(["scene", "convert", "s.usda", "--out", "y.glb"], tmp_path)
    assert r.returncode == 2 and "--overwrite" in r.stderr and (tmp_path / "y.glb").read_text() == "keep"


def test_usd_not_written_by_permo_is_refused(tmp_path):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(tmp_path / "other.usda"))
    UsdGeom.Xform.Define(stage, "/World")
    stage.GetRootLayer().Save()
    with pytest.raises(InputError, match="permo-capture"):
        read_scene_file(tmp_path / "other.usda")


def test_several_outputs_share_one_assets_folder(tmp_path, static_scene):
    outs = [tmp_path / n for n in ("scene.usd", "scene.glb", "scene.xosc", "tracks.txt")]
    written = export_scenes(static_scene, outs)
    for o in outs:
        assert o in written and o.is_file()
    assets = sorted(p.name for p in (tmp_path / "scene_assets").iterdir())
    n = len(static_scene.tracks)
    assert len([a for a in assets if a.endswith(".usd")]) == n and len(written) == len(assets) + 5  # and scene.xodr
    # One bad output: nothing written at all.
    with pytest.raises(InputError, match="unknown scene format"):
        export_scenes(static_scene, [tmp_path / "new.usd", tmp_path / "new.fbx"])
    assert not (tmp_path / "new.usd").exists() and not (tmp_path / "new_assets").exists()


def test_convert_beside_the_capture_reuses_its_assets(tmp_path, moving_scene):
    """What permo-capture leaves (scene.usd, scene_assets/, scene.permo.json) converts in place."""
    export_scenes(moving_scene, [tmp_path / "scene.usd"])
    write_capture_file(tmp_path / "scene.permo.json", moving_scene, tmp_path / "scene_assets")
    before = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "scene_assets").iterdir()}
    r = run_permo(["scene", "convert", "scene.permo.json", "--out", "scene.glb", "--out", "scene.xosc"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "scene_assets").iterdir()} == before
    xosc = (tmp_path / "scene.xosc").read_text()
    assert "scene_assets/track_1.glb" in xosc
    r = run_permo(["scene", "convert", "scene.usd", "--out", "again.permo.json", "--assets-dir", "scene_assets"],
                  tmp_path)
    assert r.returncode == 0, r.stderr
    assert_same_scene(read_capture_file(tmp_path / "scene.permo.json"), read_capture_file(tmp_path / "again.permo.json"))


def _with_a_static_track(scene):
    import dataclasses

    tracks = list(scene.tracks)
    tracks[1] = dataclasses.replace(tracks[1], motion="static")
    return dataclasses.replace(scene, tracks=tuple(tracks))


def test_motion_round_trips_through_the_capture_file_usd_and_gltf(tmp_path, moving_scene):
    scene = _with_a_static_track(moving_scene)
    path = tmp_path / "scene.permo.json"
    write_capture_file(path, scene, tmp_path / "scene_assets", write_assets=True)
    assert [t["motion"] for t in json.loads(path.read_text())["tracks"]] == ["moving", "static", "moving"]
    assert [t.motion for t in read_capture_file(path).tracks] == ["moving", "static", "moving"]
    usd = export_scene(scene, tmp_path / "out.usda")[-1]
    assert [t.motion for t in read_scene_file(usd).tracks] == ["moving", "static", "moving"]
    doc, _ = read_glb(export_scene(scene, tmp_path / "glb" / "out.glb")[-1].read_bytes())
    extras = {n["name"]: n["extras"]["permo"]["motion"] for n in doc["nodes"] if n["name"].startswith("track_")}
    assert extras == {"track_1": "moving", "track_2": "static", "track_3": "moving"}


def test_a_capture_file_without_motion_reads_as_moving_and_a_bad_one_is_refused(tmp_path, static_scene):
    path = tmp_path / "scene.permo.json"
    write_capture_file(path, _with_a_static_track(static_scene), tmp_path / "scene_assets", write_assets=True)
    d = json.loads(path.read_text())
    for t in d["tracks"]:
        del t["motion"]
    path.write_text(json.dumps(d))
    assert {t.motion for t in read_capture_file(path).tracks} == {"moving"}
    d["tracks"][0]["motion"] = "parked"
    path.write_text(json.dumps(d))
    with pytest.raises(InputError, match="motion 'parked'"):
        read_capture_file(path)


def test_scene_info_lists_what_edits_refer_to(tmp_path, moving_scene):
    import json

    from scenes.edit import Selection, select, track_summaries

    export_scene(moving_scene, tmp_path / "scene.usd")
    r = run_permo(["scene", "info", "scene.usd", "--json"], tmp_path)
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert [row["track_id"] for row in rows] == [t.track_id for t in moving_scene.tracks if len(t.frame_indices)]
    for row, t in zip(rows, moving_scene.tracks):
        assert row["vehicle_type"] == t.vehicle_type and row["frames"] == len(t.frame_indices)
        assert row["to_s"] == pytest.approx(t.frame_indices[-1] / moving_scene.fps)
    # The closest distance it prints is the one a max_distance_m selection compares.
    near = min(track_summaries(moving_scene), key=lambda s: s.closest_m)
    assert near.track_id in select(moving_scene, Selection(max_distance_m=near.closest_m + 1e-6))
    r = run_permo(["scene", "info", "scene.usd"], tmp_path)
    assert r.returncode == 0 and len(r.stdout.splitlines()) == len(rows) + 3
    assert "lanes: none found" in r.stdout  # the fixture scene has no lane estimate


def test_the_source_video_is_found_from_any_folder(tmp_path, static_scene, monkeypatch):
    """The capture file names its source relative to itself: a preview run from another folder, or
    after moving the capture together with its video, still finds the video."""
    import dataclasses

    (tmp_path / "clips").mkdir()
    (tmp_path / "clips" / "v.mp4").write_bytes(b"video")
    monkeypatch.chdir(tmp_path)
    scene = dataclasses.replace(static_scene, source="clips/v.mp4")
    write_capture_file(tmp_path / "out" / "s.permo.json", scene, tmp_path / "out" / "s_assets", write_assets=True)
    assert json.loads((tmp_path / "out" / "s.permo.json").read_text())["source"] == "../clips/v.mp4"
    monkeypatch.chdir(tmp_path / "out")
    assert Path(read_capture_file("s.permo.json").source).resolve() == (tmp_path / "clips" / "v.mp4").resolve()
    os.rename(tmp_path, tmp_path.with_name(tmp_path.name + "_moved"))
    moved = tmp_path.with_name(tmp_path.name + "_moved")
    monkeypatch.chdir(moved.parent)
    assert Path(read_capture_file(moved / "out" / "s.permo.json").source).is_file()
    # Descriptions that are no path stay as they are.
    assert read_capture_file(moved / "out" / "s.permo.json").source.endswith("v.mp4")


@pytest.mark.parametrize("field, value, match", [
    (("fps",), float("nan"), "NaN is not a finite number"),
    (("fps",), 1e308, "fps must be between"),
    (("tracks",), {}, "tracks must be a list"),
    (("tracks", 0, "translations", 0, 0), 1e30, "translations holds 1e\\+30, above"),
    (("tracks", 0, "quaternions_xyzw", 0), [0.0, 0.0, 0.0, 0.0], "length 0 is no rotation"),
    (("tracks", 0, "track_id"), -1, "track_id must be between 0"),
    (("tracks", 0, "observed", 0), "yes", "observed must be a list of true/false"),
    (("camera", "T_world_from_cam", 0), [5.0] * 16, "pose 0 is not a rigid transform"),
    (("camera", "intrinsics", "fx"), -5.0, "focal lengths must be positive"),
])
def test_capture_file_values_are_checked_at_the_boundary(tmp_path, static_scene, field, value, match):
    path = tmp_path / "s.permo.json"
    write_capture_file(path, static_scene, tmp_path / "s_assets", write_assets=True)
    d = json.loads(path.read_text())
    o = d
    for k in field[:-1]:
        o = o[k]
    o[field[-1]] = value
    path.write_text(json.dumps(d))
    with pytest.raises(InputError, match=match):
        read_capture_file(path)


def test_capture_file_keeps_each_tracks_motion_model(tmp_path, moving_scene):
    import dataclasses

    tracks = tuple(dataclasses.replace(t, motion="static" if i == 0 else "moving")
                   for i, t in enumerate(moving_scene.tracks))
    path = tmp_path / "scene.permo.json"
    write_capture_file(path, dataclasses.replace(moving_scene, tracks=tracks), tmp_path / "scene_assets",
                       write_assets=True)
    d = json.loads(path.read_text())
    assert [t["motion"] for t in d["tracks"]] == [t.motion for t in tracks]
    assert [t.motion for t in read_capture_file(path).tracks] == [t.motion for t in tracks]
    for td in d["tracks"]:  # a file written before the refit existed: every track 'moving'
        del td["motion"]
    path.write_text(json.dumps(d))
    assert {t.motion for t in read_capture_file(path).tracks} == {"moving"}
    d["tracks"][0]["motion"] = "flying"
    path.write_text(json.dumps(d))
    with pytest.raises(InputError, match="motion"):
        read_capture_file(path)


def _lanes():
    from core.types import LaneEstimate

    return LaneEstimate(width_m=3.4, line_offsets_m=np.array([-1.6, 1.8, 5.2]), line_support=np.array([0.3, 0.2, 0.4]),
                        lanes_left=1, lanes_right=0, camera_lane_m=(-1.6, 1.8), frames=12, frames_with_lines=10,
                        confidence=0.7)


@pytest.mark.parametrize("field, value, match", [
    ("width_m", 1.5, "width_m must be between 2 and 5.5"),
    ("width_m", float("nan"), "NaN is not a finite number"),
    ("line_offsets_m", [1.0, -1.0], "at least two increasing"),
    ("line_support", [0.3, 0.2], "line_support must be 3 numbers"),
    ("lanes_left", 1.5, "lanes_left must be an integer"),
    ("confidence", 2.0, "confidence must be between 0 and 1"),
    ("frames_with_lines", 13, "frames_with_lines must be between 0 and 12"),
])
def test_the_lanes_seen_round_trip_and_are_range_checked(tmp_path, static_scene, field, value, match):
    import dataclasses

    path = tmp_path / "s.permo.json"
    write_capture_file(path, dataclasses.replace(static_scene, lanes=_lanes()), tmp_path / "s_assets", write_assets=True)
    back = read_capture_file(path).lanes
    assert back.width_m == 3.4 and back.camera_lane_m == (-1.6, 1.8) and back.frames_with_lines == 10
    np.testing.assert_array_equal(back.line_offsets_m, [-1.6, 1.8, 5.2])
    d = json.loads(path.read_text())
    d["lanes"][field] = value
    path.write_text(json.dumps(d))
    with pytest.raises(InputError, match=match):
        read_capture_file(path)
    del d["lanes"]  # a file written before lanes were measured
    path.write_text(json.dumps(d))
    assert read_capture_file(path).lanes is None
