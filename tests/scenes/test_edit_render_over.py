"""render-over: removed vehicles filled from neighbouring frames (static and moving camera) and
inpainting, inserted vehicles drawn with a contact shadow, and the command on a frame folder."""

import cv2
import numpy as np
import pytest
from export_fixtures import R_WORLD_FROM_CAM_FORWARD_X, box_vehicle_mesh, straight_track

from core.geometry import make_T
from core.types import CameraIntrinsics, TrafficScene
from scenes.edit import EditableScene, remove
from scenes.render_over import FillConfig, map_pixels, psnr, render_over, render_tracks

FPS = 10.0
N = 24
CAM = CameraIntrinsics(fx=250.0, fy=250.0, cx=159.5, cy=89.5, width=320, height=180)
SKY = np.array([170, 190, 215], np.float64)


def scene_for(camera_speed: float) -> TrafficScene:
    frames = np.arange(N, dtype=np.int64)
    poses = np.stack([make_T(R_WORLD_FROM_CAM_FORWARD_X @ _pitch(0.08), [camera_speed * f / FPS, 0.0, 1.5])
                      for f in frames])
    tracks = (
        straight_track(1, frames, FPS, start_xy=(9.0, -1.75), speed=9.0),
        straight_track(3, frames, FPS, start_xy=(16.0, 4.2), speed=0.0, vehicle_type="van",
                       mesh=box_vehicle_mesh(5.0, 2.0, 2.2)),
    )
    return TrafficScene(fps=FPS, frame_indices=frames, camera=CAM, T_world_from_cam=poses, tracks=tracks)


def _pitch(a: float) -> np.ndarray:
    """Camera tilted down by ``a`` rad (about its x axis)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def background(scene: TrafficScene, i: int) -> np.ndarray:
    """The true background of frame i: a smooth pattern painted on the ground plane, sky above."""
    v, u = np.mgrid[0:CAM.height, 0:CAM.width]
    pix = np.column_stack([u.ravel(), v.ravel()]).astype(np.float64)
    T = scene.T_world_from_cam[i]
    rays = np.column_stack([(pix[:, 0] - CAM.cx) / CAM.fx, (pix[:, 1] - CAM.cy) / CAM.fy, np.ones(len(pix))])
    d = rays @ T[:3, :3].T
    s = np.where(d[:, 2] < -1e-6, -T[2, 3] / np.minimum(d[:, 2], -1e-6), -1.0)
    ground = (s > 0) & (s < 400)
    s = np.where(ground, s, 0.0)
    x, y = T[0, 3] + s * d[:, 0], T[1, 3] + s * d[:, 1]
    g = 110 + 40 * np.sin(x / 1.3) * np.cos(y / 0.9) + 25 * np.sin(0.4 * x + y)
    img = np.where(ground[:, None], np.column_stack([g, g * 0.95, g * 0.9]), SKY)
    return np.clip(np.round(img), 0, 255).astype(np.uint8).reshape(CAM.height, CAM.width, 3)


def video(scene: TrafficScene) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(frames with the vehicles drawn over the background, the backgrounds)."""
    frames, bgs = [], []
    ids_all = {t.track_id for t in scene.tracks}
    for i in range(N):
        bg = background(scene, i)
        ids, rgb, _, _ = render_tracks(scene, i, CAM, textured=ids_all)
        img = bg.copy()
        img[ids > 0] = rgb[ids > 0]
        frames.append(img)
        bgs.append(bg)
    return frames, bgs


def fill_psnr(scene, frames, bgs, edited):
    """(PSNR of the filled region, of its pixels taken from other frames, of inpainting it all;
    share taken from other frames)."""
    got, want, inp, nb_got, nb_want, n_hole, n_left = [], [], [], [], [], 0, 0
    for i, (img, hole, left) in enumerate(render_over(frames, scene, edited, FillConfig())):
        got.append(img[hole])
        want.append(bgs[i][hole])
        nb_got.append(img[hole & ~left])
        nb_want.append(bgs[i][hole & ~left])
        inp.append(cv2.inpaint(frames[i], hole.astype(np.uint8), 5, cv2.INPAINT_TELEA)[hole])
        n_hole += int(hole.sum())
        n_left += int(left.sum())
    cat = np.concatenate
    return (psnr(cat(got), cat(want)), psnr(cat(nb_got), cat(nb_want)), psnr(cat(inp), cat(want)),
            1 - n_left / n_hole)


@pytest.fixture(scope="module")
def static():
    s = scene_for(0.0)
    return (s, *video(s))


@pytest.fixture(scope="module")
def moving():
    s = scene_for(6.0)
    return (s, *video(s))


def test_static_camera_fill_is_the_true_background(static):
    scene, frames, bgs = static
    ps, ps_nb, ps_inpaint, share = fill_psnr(scene, frames, bgs, remove(scene, 1))
    # the car drives away at 0.9 m a frame: what it hides is seen in other frames, pixel for pixel,
    # except around its vanishing direction (covered in every frame: inpainted)
    assert 0.8 < share < 0.95
    assert ps_nb > 45.0 and ps > ps_inpaint + 5.0
    # untouched: the parked van and everything outside the hole
    img, hole, _ = next(iter(render_over(frames, scene, remove(scene, 1))))
    assert np.array_equal(img[~hole], frames[0][~hole])


def test_moving_camera_fill_goes_through_the_ground_plane(moving):
    scene, frames, bgs = moving
    ps, ps_nb, ps_inpaint, share = fill_psnr(scene, frames, bgs, remove(scene, 1))
    assert share > 0.8
    assert ps_nb > 27.0 and ps > ps_inpaint + 5.0  # bilinear resampling of the ground pattern
    # a ground point maps to where the other camera sees it; the horizon (infinity) only rotates
    T0, T5 = scene.T_world_from_cam[0], scene.T_world_from_cam[5]
    X = np.array([14.0, 1.0, 0.0])
    def proj(T, P):
        pc = (P - T[:3, 3]) @ T[:3, :3]
        return pc[:2] / pc[2] * [CAM.fx, CAM.fy] + [CAM.cx, CAM.cy]
    assert np.allclose(map_pixels(proj(T0, X)[None], T0, T5, CAM, 0.0)[0], proj(T5, X), atol=1e-6)


def test_a_parked_vehicle_is_inpainted_where_no_frame_saw_the_ground(static):
    scene, frames, bgs = static
    *_, share = fill_psnr(scene, frames, bgs, remove(scene, 3))
    assert share < 0.05  # a static camera never sees behind a parked van


def test_inserted_vehicle_is_drawn_with_a_contact_shadow(static):
    scene, frames, _ = static
    edited = EditableScene(scene).insert(type="hatchback", colour="red",
                                         waypoints=[[0.0, 12.0, 1.6, 0.0], [2.3, 12.0, 1.6, 0.0]]).scene
    img, hole, _ = next(iter(render_over(frames, scene, edited)))
    assert not hole.any()  # nothing removed
    ids, *_ = render_tracks(edited, 0, CAM)
    car = ids == 4
    assert car.sum() > 500
    assert np.median(img[car][:, 0]) > 2 * np.median(img[car][:, 2])  # red
    # the ground just below the car (inside its footprint, not covered by it) is darker than before
    below = np.zeros_like(car)
    rows = np.flatnonzero(car.any(axis=1))
    cols = np.flatnonzero(car.any(axis=0))
    below[rows[-1] + 1: rows[-1] + 4, cols[0] + 5: cols[-1] - 5] = True
    below &= ids == 0
    assert below.sum() > 20
    assert img[below].mean() < 0.85 * frames[0][below].mean()


def test_render_over_command_on_a_frame_folder(static, tmp_path, capsys):
    from permo_cli.main import permo_main
    from scenes.capture_file import write_capture_file

    scene, frames, _ = static
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"{i:06d}.png"), f[:, :, ::-1])
    write_capture_file(tmp_path / "scene.permo.json", scene, tmp_path / "assets", write_assets=True)
    (tmp_path / "edits.yaml").write_text("- {op: remove, track: 1}\n")
    args = ["scene", "render-over", str(folder), str(tmp_path / "scene.permo.json"), "--edits", str(tmp_path / "edits.yaml")]
    assert permo_main([*args, "--out", str(tmp_path / "out.mp4"), "--frames-dir", str(tmp_path / "png"), "-q"]) == 0
    assert "24 frames" in capsys.readouterr().out
    cap = cv2.VideoCapture(str(tmp_path / "out.mp4"))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    assert n == N
    assert len(list((tmp_path / "png").glob("*.png"))) == N
    # bad input: one line, exit 2, nothing written
    small = tmp_path / "small"
    small.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(small / f"{i:06d}.png"), f[::2, ::2, ::-1])
    for bad, message in (([*args, "--out", str(tmp_path / "x.avi")], "give a name ending in .mp4"),
                         (["scene", "render-over", str(small), *args[3:], "--out", str(tmp_path / "m.mp4")],
                          "frames are 160x90, the capture's camera 320x180")):
        assert permo_main([*bad, "-q"]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x.avi").exists() and not (tmp_path / "m.mp4").exists()


def test_a_vehicle_behind_the_removed_one_is_taken_from_other_frames():
    """Track 5 drives between the camera and the parked van; removed, the van's hidden side comes
    back from the frames where it was in view (the van's own surface, not the ground behind it)."""
    from dataclasses import replace

    base = scene_for(0.0)
    frames_idx = np.arange(N, dtype=np.int64)
    passing = straight_track(5, frames_idx, FPS, start_xy=(6.0, 2.2), speed=5.0, vehicle_type="hatchback")
    scene = replace(base, tracks=(*base.tracks, passing))
    frames, _ = video(scene)
    truth, _ = video(remove(scene, 5))
    ids_van = [render_tracks(remove(scene, 5), i, CAM)[0] == 3 for i in range(N)]
    got, want, n_van = [], [], 0
    for i, (img, hole, left) in enumerate(render_over(frames, scene, remove(scene, 5))):
        van = hole & ids_van[i] & ~left
        n_van += int(van.sum())
        got.append(img[van])
        want.append(truth[i][van])
    assert n_van > 1000
    assert psnr(np.concatenate(got), np.concatenate(want)) > 35.0
