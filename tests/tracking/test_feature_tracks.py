"""Multi-frame corner tracks on tiny generated images."""

from __future__ import annotations

import numpy as np

from tracking.feature_tracks import FeatureTrackConfig, FeatureTracks


def picture(shift_px: int = 0) -> np.ndarray:
    """(120, 200, 3) uint8: textured squares (corners) and one long horizontal line (an edge), all
    moved right by ``shift_px``."""
    rng = np.random.default_rng(0)
    img = np.full((120, 220), 40, np.uint8)
    for x0, y0 in [(30, 20), (90, 30), (150, 15)]:
        img[y0:y0 + 20, x0:x0 + 20] = 200
    img[90:93, 20:200] = 220
    img = np.clip(img.astype(np.int16) + rng.integers(-2, 3, img.shape), 0, 255).astype(np.uint8)
    img = img[:, 10 - shift_px:210 - shift_px]  # the whole scene, noise included, moves
    return np.repeat(img[:, :, None], 3, axis=2)


def test_edge_corners_left_out_and_tracks_follow_motion():
    cfg = FeatureTrackConfig(max_corners=50, road_corners=20, min_isotropy=0.2)
    tracks = FeatureTracks(road_row=60.0, cfg=cfg)
    first = tracks.update(picture())
    on_line = (np.abs(first.uv[:, 1] - 91) < 4) & (first.uv[:, 0] > 20) & (first.uv[:, 0] < 180)
    assert len(first.ids) >= 12 and not on_line.any()
    second = tracks.update(picture(shift_px=3))
    common, i0, i1 = np.intersect1d(first.ids, second.ids, return_indices=True)
    assert len(common) >= 10
    np.testing.assert_allclose(second.uv[i1] - first.uv[i0], np.tile([3.0, 0.0], (len(common), 1)), atol=0.3)


def test_without_the_check_the_line_gives_corners():
    tracks = FeatureTracks(road_row=60.0, cfg=FeatureTrackConfig(max_corners=50, road_corners=20, min_isotropy=0.0))
    uv = tracks.update(picture()).uv
    assert ((np.abs(uv[:, 1] - 91) < 4) & (uv[:, 0] > 20) & (uv[:, 0] < 180)).any()


def test_blocked_pixels_start_no_corner():
    blocked = np.zeros((120, 200), bool)
    blocked[:, :70] = True
    uv = FeatureTracks(road_row=60.0).update(picture(), blocked).uv
    assert len(uv) and np.all(uv[:, 0] >= 70)
