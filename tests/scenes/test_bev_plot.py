"""permo scene plot: the bird's-eye view puts each track where its states are and marks static ones."""

from __future__ import annotations

import dataclasses
import subprocess

import cv2
import numpy as np

from scenes.bev_plot import bev_image, bev_mapping
from scenes.preview import track_colour
from tests.cli_probe import BIN


def _pixels_of(img: np.ndarray, rgb) -> np.ndarray:
    return np.argwhere(np.all(img == np.asarray(rgb, np.uint8), axis=2))


def test_each_track_is_drawn_in_its_colour_where_it_goes(moving_scene):
    img = bev_image(moving_scene, 600)
    to_pixel, w, h, _, _ = bev_mapping(moving_scene, 600)
    assert img.shape == (h, w, 3) and max(h, w) <= 600 + 2
    for t in moving_scene.tracks:
        colour = np.asarray(track_colour(t.track_id), np.uint8)
        for k in (0, len(t.translations) // 2, len(t.translations) - 1):
            c, r = to_pixel(t.translations[k, :2])[0]
            window = img[max(r - 2, 0):r + 3, max(c - 2, 0):c + 3]
            assert np.all(window == colour, axis=2).any(), f"track {t.track_id} state {k} is not drawn at its place"
    # The camera's path in white from its first position.
    c, r = to_pixel(moving_scene.T_world_from_cam[0, :2, 3])[0]
    assert np.all(img[r, c] == 255)


def test_a_static_track_is_filled(moving_scene):
    t = moving_scene.tracks[0]
    moving = bev_image(dataclasses.replace(moving_scene, tracks=(dataclasses.replace(t, motion="moving"),)))
    static = bev_image(dataclasses.replace(moving_scene, tracks=(dataclasses.replace(t, motion="static"),)))
    colour = track_colour(t.track_id)
    assert len(_pixels_of(static, colour)) > 1.5 * len(_pixels_of(moving, colour))


def test_plot_command_writes_a_png_and_refuses_bad_output(tmp_path, moving_scene):
    from scenes.capture_file import write_capture_file

    cap = tmp_path / "s.permo.json"
    write_capture_file(cap, moving_scene, tmp_path / "s_assets", write_assets=True)
    r = subprocess.run([str(BIN / "permo"), "scene", "plot", str(cap), "--out", str(tmp_path / "bev.png")],
                       capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    assert cv2.imread(str(tmp_path / "bev.png")) is not None
    for bad, words in ((["--out", str(tmp_path / "bev.jpg")], "give a .png path"),
                       (["--out", str(tmp_path / "bev.png")], "exists"),
                       (["--out", str(tmp_path / "b2.png"), "--size", "5"], "--size must be")):
        r = subprocess.run([str(BIN / "permo"), "scene", "plot", str(cap), *bad], capture_output=True, text=True,
                           timeout=300, check=False)
        assert r.returncode == 2 and words in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
