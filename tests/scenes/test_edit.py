"""Scene editing: every operation on a synthetic two-lane capture, checked pose by pose; overlap
refusal; the edit-file parser."""

import numpy as np
import pytest
from export_fixtures import R_WORLD_FROM_CAM_FORWARD_X, box_vehicle_mesh, straight_track
from scipy.spatial.transform import Rotation

from core.errors import InputError
from core.geometry import make_T
from core.types import CameraIntrinsics, TrafficScene
from scenes.edit import (
    EditableScene,
    OverlapError,
    Selection,
    boxes_intersect,
    frame_ranges,
    keep_only,
    mirror,
    move,
    overlaps,
    parse_colour,
    remove,
    retime,
    swap,
)
from scenes.edit_file import load_edits, parse_edits

FPS = 10.0
N = 40
LANE = 3.5


def yaw_of(q: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(q).as_euler("zyx")[..., 0]


def lane_scene() -> TrafficScene:
    """A static camera at the origin looking along +x over a two-lane road (lanes at y = -1.75 and
    +1.75): track 1 (suv) and 4 (hatchback, 22 m ahead) drive +x in the right lane at 8 m/s,
    track 2 (suv) comes the other way at 6 m/s, track 3 (van) is parked on the right shoulder from
    1 s to 3 s."""
    frames = np.arange(N, dtype=np.int64)
    cam = CameraIntrinsics(fx=500.0, fy=500.0, cx=300.0, cy=180.0, width=640, height=360)
    pose = make_T(R_WORLD_FROM_CAM_FORWARD_X, [0.0, 0.0, 1.5])
    tracks = (
        straight_track(1, frames, FPS, start_xy=(8.0, -LANE / 2), speed=8.0),
        straight_track(2, frames, FPS, start_xy=(60.0, LANE / 2), speed=6.0, heading=np.pi),
        straight_track(3, frames[10:31], FPS, start_xy=(25.0, -5.5), speed=0.0, vehicle_type="van",
                       textured=False, mesh=box_vehicle_mesh(5.0, 2.0, 2.2)),
        straight_track(4, frames, FPS, start_xy=(30.0, -LANE / 2), speed=8.0, vehicle_type="hatchback"),
    )
    return TrafficScene(fps=FPS, frame_indices=frames, camera=cam, T_world_from_cam=np.repeat(pose[None], N, 0),
                        tracks=tracks, source="lane test clip")


@pytest.fixture(scope="module")
def scene():
    return lane_scene()


def test_the_test_scene_has_no_overlaps(scene):
    assert overlaps(scene) == []


# ------------------------------------------------------------------------------------------------
# remove / keep_only / selections
# ------------------------------------------------------------------------------------------------


def test_remove_and_keep_only_by_id_and_selection(scene):
    assert [t.track_id for t in remove(scene, 3).tracks] == [1, 2, 4]
    assert [t.track_id for t in remove(scene, [1, 4]).tracks] == [2, 3]
    assert [t.track_id for t in keep_only(scene, 2).tracks] == [2]
    assert [t.track_id for t in remove(scene, Selection(type="suv")).tracks] == [3, 4]
    # closest approach to the camera: 1 starts 8 m away, 3 is parked 25.6 m away, 4 starts 30 m away;
    # 2 (60 m, 6 m/s) comes to 37 m in the 3.9 s of the clip
    assert [t.track_id for t in keep_only(scene, Selection(max_distance_m=26.0)).tracks] == [1, 3]
    assert [t.track_id for t in keep_only(scene, Selection(min_distance_m=26.0)).tracks] == [2, 4]
    # time range: the parked van exists from 1.0 to 3.0 s only
    assert [t.track_id for t in keep_only(scene, Selection(type="van", from_s=3.5)).tracks] == []
    assert [t.track_id for t in keep_only(scene, Selection(from_s=2.9, to_s=3.0, type="van")).tracks] == [3]
    assert remove(scene, 3).tracks[0] is scene.tracks[0]  # untouched tracks are kept as they are
    assert len(scene.tracks) == 4  # the input is never changed


def test_unknown_track_ids_and_types_are_input_errors(scene):
    with pytest.raises(InputError, match="no track 9"):
        remove(scene, 9)
    with pytest.raises(InputError, match="unknown vehicle type 'tank'"):
        Selection(type="tank")


# ------------------------------------------------------------------------------------------------
# move
# ------------------------------------------------------------------------------------------------


def test_constant_move_is_in_the_road_frame(scene):
    out = move(scene, [1, 2], lateral_m=1.0, longitudinal_m=2.0)
    t1, t2 = out.tracks[0], out.tracks[1]
    # track 1 drives +x: left is +y; track 2 drives -x: its left is -y and forward is -x
    assert np.allclose(t1.translations - scene.tracks[0].translations, [2.0, 1.0, 0.0])
    assert np.allclose(t2.translations - scene.tracks[1].translations, [-2.0, -1.0, 0.0])
    assert np.array_equal(t1.quaternions_xyzw, scene.tracks[0].quaternions_xyzw)
    assert np.array_equal(t1.frame_indices, scene.tracks[0].frame_indices)


def test_smooth_lane_change_ramps_and_turns_the_vehicle(scene):
    out = move(scene, 1, lateral_m=LANE, from_s=1.0, to_s=3.0).tracks[0]
    src = scene.tracks[0]
    t = out.frame_indices / FPS
    dy = out.translations[:, 1] - src.translations[:, 1]
    assert np.allclose(dy[t <= 1.0], 0.0) and np.allclose(dy[t >= 3.0], LANE)
    assert np.all(np.diff(dy) >= -1e-12)  # monotone
    assert dy[t == 2.0][0] == pytest.approx(LANE / 2)
    assert np.allclose(out.translations[:, 0], src.translations[:, 0])  # no longitudinal shift
    yaw = yaw_of(out.quaternions_xyzw)
    assert np.allclose(yaw[(t < 1.0) | (t > 3.0)], 0.0, atol=1e-9)
    # turning left while moving left; the heading matches the new path (dy/dx) at the middle
    mid = np.argmin(np.abs(t - 2.0))
    slope = np.gradient(out.translations[:, 1], out.translations[:, 0])[mid]
    assert yaw[mid] > 0 and yaw[mid] == pytest.approx(np.arctan(slope), abs=0.01)


# ------------------------------------------------------------------------------------------------
# retime
# ------------------------------------------------------------------------------------------------


def test_speed_scale_follows_the_same_path_slower(scene):
    out = retime(scene, 1, speed_scale=0.5).tracks[0]
    assert np.array_equal(out.frame_indices, scene.frame_indices)  # twice as long, cut at the clip end
    t = out.frame_indices / FPS
    assert np.allclose(out.translations[:, 0], 8.0 + 0.5 * 8.0 * t)
    assert np.allclose(out.translations[:, 1], -LANE / 2)
    assert np.allclose(np.diff(out.translations[:, 0]) * FPS, 4.0)
    fast = retime(scene, 1, speed_scale=2.0).tracks[0]
    assert fast.frame_indices[-1] == 19  # 3.9 s of track played in 1.95 s: frames up to 1.9 s
    assert np.allclose(fast.translations[:, 0], 8.0 + 16.0 * fast.frame_indices / FPS)


def test_time_offset_shifts_and_drops_what_leaves_the_clip(scene):
    out = retime(scene, 4, time_offset_s=1.0).tracks[3]
    assert np.array_equal(out.frame_indices, np.arange(10, N))
    assert np.allclose(out.translations, scene.tracks[3].translations[: N - 10])
    early = retime(scene, 4, time_offset_s=-0.55).tracks[3]  # not a whole frame: interpolated
    assert early.frame_indices[0] == 0 and early.frame_indices[-1] == 33
    assert np.allclose(early.translations[:, 0], 30.0 + 8.0 * (early.frame_indices / FPS + 0.55))
    with pytest.raises(InputError, match="leave the clip"):
        retime(scene, 4, time_offset_s=10.0)


def test_reverse_drives_the_path_backwards_facing_forward(scene):
    out = retime(scene, 1, reverse=True).tracks[0]
    src = scene.tracks[0]
    assert np.allclose(out.translations, src.translations[::-1])
    assert np.allclose(np.cos(yaw_of(out.quaternions_xyzw)), -1.0)  # turned round
    v = np.diff(out.translations[:, 0]) * FPS
    assert np.allclose(v, -8.0)


def test_freeze_parks_the_vehicle_for_the_whole_clip(scene):
    out = retime(scene, 4, freeze=2.0).tracks[3]
    assert np.array_equal(out.frame_indices, scene.frame_indices)
    assert np.allclose(out.translations, [30.0 + 16.0, -LANE / 2, 0.0])
    first = retime(scene, 4, freeze=True).tracks[3]
    assert np.allclose(first.translations, [30.0, -LANE / 2, 0.0])
    with pytest.raises(InputError, match="freeze time 9.0 s lies outside"):
        retime(scene, 4, freeze=9.0)
    with pytest.raises(InputError, match="cannot be combined"):
        retime(scene, 4, freeze=True, speed_scale=2.0)


# ------------------------------------------------------------------------------------------------
# swap / insert / mirror
# ------------------------------------------------------------------------------------------------


def test_swap_with_a_captured_track_takes_its_asset_keeps_the_poses(scene):
    out = swap(scene, 1, with_track=4).tracks[0]
    src, other = scene.tracks[0], scene.tracks[3]
    assert out.vehicle_type == "hatchback" and out.mesh is other.mesh and out.texture is other.texture
    assert np.array_equal(out.translations, src.translations)
    assert np.array_equal(out.quaternions_xyzw, src.quaternions_xyzw)


def test_swap_with_a_model_vehicle_of_a_type_and_colour(scene):
    from perceive.vehicle_model.model import load_default_model
    from synth.appearance import PAINT, material_atlas

    model = load_default_model()
    out = swap(scene, 4, type="van", colour="red").tracks[3]
    assert out.vehicle_type == "van"
    assert np.allclose(out.shape_coeffs, model.type_mean_coeffs("van"))
    assert np.allclose(out.dimensions_lwh, model.dimensions(model.vertices(model.type_mean_coeffs("van"))))
    assert out.mesh.vertices.shape == model.template.mesh.vertices.shape
    paint = material_atlas(np.asarray(model.template.prior_atlas), np.asarray(model.template.atlas_part)) == PAINT
    r, g, b = np.median(out.texture.atlas[paint].astype(float), axis=0)
    assert r > 2 * g and r > 2 * b  # red paint
    assert np.array_equal(out.translations, scene.tracks[3].translations)


def test_colours_by_name_hex_and_rgb():
    assert parse_colour("Red") == (150, 20, 24)
    assert parse_colour("#0a0B0c") == (10, 11, 12)
    assert parse_colour([1, 2, 3.4]) == (1, 2, 3)
    with pytest.raises(InputError, match="unknown colour 'mauve'"):
        parse_colour("mauve")


def test_insert_a_copy_with_offset_and_an_asset(scene):
    ed = EditableScene(scene, allow_overlap=True).insert(copy_of=1, lateral_m=LANE, type="suv", colour="blue")
    new = ed.track(5)
    src = scene.tracks[0]
    assert ed.track_ids == [1, 2, 3, 4, 5]
    assert np.allclose(new.translations, src.translations + [0.0, LANE, 0.0])  # into the oncoming lane...
    assert np.array_equal(new.frame_indices, src.frame_indices) and not new.observed.any()
    assert new.vehicle_type == "suv" and new.mesh is not src.mesh
    # ... where it meets oncoming track 2 (the model suv is 4.6 m long)
    assert [(o.track_a, o.track_b, o.frames[0]) for _, o in ed.overlaps] == [(2, 5, 34)]
    same_look = EditableScene(scene).insert(copy_of=4, longitudinal_m=-11.0, id=9).track(9)
    assert same_look.mesh is scene.tracks[3].mesh
    assert np.allclose(same_look.translations[:, 0], scene.tracks[3].translations[:, 0] - 11.0)


def test_insert_on_waypoints_passes_through_them(scene):
    wp = [[0.5, 5.0, -5.5, 0.0], [1.5, 12.0, -5.0, 0.2], [3.5, 20.0, -4.0, 0.0]]
    ed = EditableScene(scene).insert(type="hatchback", colour="#ffffff", waypoints=wp)
    new = ed.track(5)
    assert new.frame_indices[0] == 5 and new.frame_indices[-1] == 35
    for t, x, y, yaw in wp:
        i = int(np.flatnonzero(new.frame_indices == round(t * FPS))[0])
        assert np.allclose(new.translations[i], [x, y, 0.0]) and yaw_of(new.quaternions_xyzw[i]) == pytest.approx(yaw)
    # monotone cubic: no overshoot between waypoints
    assert new.translations[:, 1].max() <= -4.0 + 1e-9 and new.translations[:, 1].min() >= -5.5 - 1e-9
    with pytest.raises(InputError, match="waypoint times must increase"):
        EditableScene(scene).insert(type="suv", waypoints=[[1, 0, 0, 0], [1, 1, 0, 0]])
    with pytest.raises(InputError, match="outside the clip"):
        EditableScene(scene).insert(type="suv", waypoints=[[10, 0, 0, 0], [11, 1, 0, 0]])


def test_mirror_swaps_left_and_right_and_mirrors_the_image(scene):
    out = mirror(scene)
    for a, b in zip(scene.tracks, out.tracks):
        assert np.allclose(b.translations, a.translations * [1, -1, 1])
        assert np.allclose(yaw_of(b.quaternions_xyzw), -yaw_of(a.quaternions_xyzw))
        assert np.allclose(np.linalg.det(Rotation.from_quat(b.quaternions_xyzw).as_matrix()), 1.0)
    # every world point projects to the mirrored pixel (u -> W - 1 - u)
    X = np.array([[20.0, -3.0, 0.5], [12.0, 4.0, 1.0]])

    def project(s, pts):
        T = s.T_world_from_cam[0]
        pc = (pts - T[:3, 3]) @ T[:3, :3]
        return pc[:, :2] / pc[:, 2:] * [s.camera.fx, s.camera.fy] + [s.camera.cx, s.camera.cy]

    uv, uv_m = project(scene, X), project(out, X * [1, -1, 1])
    assert np.allclose(uv_m[:, 0], scene.camera.width - 1 - uv[:, 0]) and np.allclose(uv_m[:, 1], uv[:, 1])
    twice = mirror(out)
    assert np.allclose(twice.T_world_from_cam, scene.T_world_from_cam)
    assert all(np.allclose(a.translations, b.translations) for a, b in zip(scene.tracks, twice.tracks))


# ------------------------------------------------------------------------------------------------
# overlap
# ------------------------------------------------------------------------------------------------


def test_box_intersection_agrees_with_opencv_rotated_rectangles():
    """Level boxes at the same height intersect exactly when their footprints do
    (cv2.rotatedRectangleIntersection); lifted above the other's roof they never do."""
    import cv2

    rng = np.random.default_rng(0)
    h = np.array([2.1, 0.9, 0.75])
    n = 400
    cB = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-3.5, 3.5, n), np.full(n, 0.75)])
    yaw = rng.uniform(-np.pi, np.pi, n)
    RA = np.repeat(np.eye(3)[None], n, 0)
    RB = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    got = boxes_intersect(np.tile([0.0, 0.0, 0.75], (n, 1)), RA, h, cB, RB, h)
    rect_a = ((0.0, 0.0), (4.2, 1.8), 0.0)
    want = np.array([cv2.rotatedRectangleIntersection(rect_a, ((x, y), (4.2, 1.8), np.degrees(a)))[0]
                     != cv2.INTERSECT_NONE for (x, y, _), a in zip(cB, yaw)])
    assert 0.2 < want.mean() < 0.8  # both outcomes well represented
    assert np.array_equal(got, want)
    lifted = cB + [0.0, 0.0, 1.6]
    assert not boxes_intersect(np.tile([0.0, 0.0, 0.75], (n, 1)), RA, h, lifted, RB, h).any()


def test_an_edit_that_creates_an_overlap_is_refused_with_the_frames(scene):
    # into the oncoming lane: tracks 1 (x = 8 + 8t) and 2 (x = 60 - 6t) meet near t = 3.7 s, boxes
    # 4.2 m long touch when |x1 - x2| < 4.2, i.e. from t = (52 - 4.2) / 14 = 3.41 s
    with pytest.raises(OverlapError) as e:
        EditableScene(scene).move(1, lateral_m=LANE)
    msg = str(e.value)
    assert "tracks 1 and 2 overlap at frames 35-39" in msg and "\n" not in msg
    ed = EditableScene(scene, allow_overlap=True).move(1, lateral_m=LANE)
    assert [(label, o.track_a, o.track_b, o.frames) for label, o in ed.overlaps] == [("move", 1, 2, (35, 36, 37, 38, 39))]
    assert ed.track(1).translations[0, 1] == pytest.approx(LANE / 2)
    # a lane change that is over before they meet is refused as well; one that turns back in time is not
    with pytest.raises(OverlapError):
        EditableScene(scene).move(1, lateral_m=LANE, from_s=0.5, to_s=2.0)


def test_slowing_down_into_the_vehicle_behind_is_refused(scene):
    # 4 (22 m ahead of 1) at a quarter speed: 1 catches up at 8 t - 2 t = 22 - 4.2 -> t = 2.97 s
    with pytest.raises(OverlapError, match="tracks 1 and 4 overlap at frames 30-39"):
        EditableScene(scene).retime(4, speed_scale=0.25)


def test_overlaps_already_in_the_capture_are_not_blamed_on_an_edit(scene):
    crowded = EditableScene(scene, allow_overlap=True).insert(copy_of=1, longitudinal_m=1.0).scene  # track 5 in 1
    assert [(o.track_a, o.track_b) for o in overlaps(crowded)] == [(1, 5)]
    EditableScene(crowded).move(3, longitudinal_m=1.0)  # touches neither: accepted
    EditableScene(crowded).remove(2)
    with pytest.raises(OverlapError, match="tracks 2 and 5"):
        EditableScene(crowded).move(5, lateral_m=LANE)


def test_frame_ranges():
    assert frame_ranges([1, 2, 3, 7, 9, 10]) == "1-3, 7, 9-10"
    assert frame_ranges([]) == ""


# ------------------------------------------------------------------------------------------------
# the edit file
# ------------------------------------------------------------------------------------------------

ISSUE_EXAMPLES = """
- {op: remove, track: 3}
- {op: move, track: 5, lateral_m: 3.5}
- {op: move, track: 5, lateral_m: 3.5, longitudinal_m: 2, from_s: 1.0, to_s: 3.0}
- {op: retime, track: 2, speed_scale: 0.5}
- {op: retime, select: {type: van, max_distance_m: 30}, freeze: true}
- {op: retime, track: [1, 2], time_offset_s: -0.5, reverse: true}
- {op: swap, track: 4, type: suv, colour: red}
- {op: swap, track: 4, with_track: 7}
- {op: insert, type: suv, copy_of: 6, lateral_m: -3.5}
- {op: insert, type: suv, colour: [20, 30, 40], waypoints: [[0, 1, 2, 0], [2, 10, 2, 0.1]]}
- {op: keep_only, select: {from_s: 1, to_s: 2}}
- {op: mirror}
"""


def test_every_issue_example_parses(tmp_path):
    p = tmp_path / "edits.yaml"
    p.write_text(ISSUE_EXAMPLES)
    edits = load_edits(p)
    assert [e.op for e in edits] == ["remove", "move", "move", "retime", "retime", "retime", "swap", "swap",
                                     "insert", "insert", "keep_only", "mirror"]
    assert edits[1].kwargs() == {"target": 5, "lateral_m": 3.5}
    assert edits[4].kwargs() == {"target": Selection(type="van", max_distance_m=30), "freeze": True}
    assert edits[9].kwargs()["waypoints"] == [[0, 1, 2, 0], [2, 10, 2, 0.1]]
    j = tmp_path / "edits.json"
    j.write_text('[{"op": "remove", "track": 3}, {"op": "mirror"}]')
    assert [e.op for e in load_edits(j)] == ["remove", "mirror"]


@pytest.mark.parametrize("text, message", [
    ("- {op: delete, track: 3}", "edit 1: unknown op 'delete'"),
    ("- {op: remove, track: 3}\n- {op: move, track: 5, latreal_m: 3.5}",
     "edit 2 (move): unknown field 'latreal_m' (did you mean 'lateral_m'?)"),
    ("- {op: mirror, track: 1}", "edit 1 (mirror): unknown field 'track'"),
    ("- {op: remove, select: {colour: red}}", "unknown select field 'colour'"),
    ("- {op: move, track: 5, lateral_m: wide}", "lateral_m must be a number, got 'wide'"),
    ("- {op: move, track: 5}", "give lateral_m and/or longitudinal_m"),
    ("- {op: move, track: 5, lateral_m: 1, from_s: 1}", "needs both from_s and to_s"),
    ("- {op: remove}", "give exactly one of track or select"),
    ("- {op: retime, track: true, reverse: true}", "track must be a track id"),
    ("- {op: swap, track: 1, with_track: 2, type: suv}", "either with_track or type"),
    ("- {op: insert, type: suv}", "either copy_of or waypoints"),
    ("- {op: insert, type: suv, waypoints: [[0, 1, 2]]}", "at least two [t, x, y, yaw] rows"),
    ("- {op: swap, track: 1, with_track: 2, colour: red}", "colour goes with type"),
    ("{op: remove, track: 3}", "is a list of mappings"),
    ("- remove", "each edit is a mapping"),
    ("- {track: 3}", "missing 'op'"),
    ("- {op: remove, track: [3, 4}", "not valid YAML"),
])
def test_bad_edit_files_are_one_line_errors_naming_the_problem(tmp_path, text, message):
    p = tmp_path / "edits.yaml"
    p.write_text(text)
    with pytest.raises(InputError) as e:
        load_edits(p)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_semantic_errors_name_the_edit(scene):
    from scenes.edit import apply_edits

    edits = parse_edits([{"op": "remove", "track": 3}, {"op": "move", "track": 3, "lateral_m": 1.0}])
    with pytest.raises(InputError, match=r"^edit 2 \(move\): no track 3 in the scene"):
        apply_edits(scene, edits)
    with pytest.raises(OverlapError, match=r"^edit 1 \(move\): tracks 1 and 2 overlap"):
        apply_edits(scene, parse_edits([{"op": "move", "track": 1, "lateral_m": LANE}]))
