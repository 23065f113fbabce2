"""Re-identification after the fact: colour histograms of observed texels and the appearance veto."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.tracking.scenario import box_mesh
from core.types import VehicleTexture
from tracking.config import DEFAULT
from tracking.finalize import finalize
from tracking.reid import colour_histogram
from tracking.tracker import Tracker
from tracking.types import T_from_xyz_yaw, TrackObservation


def _texture(rgb, observed=1.0):
    atlas = np.zeros((8, 8, 3), np.uint8)
    atlas[:] = rgb
    source = np.full((8, 8), 4, np.uint8)  # prior-filled texels must not count
    source[: int(8 * observed)] = 1
    atlas[source == 4] = (0, 255, 0)
    return VehicleTexture(atlas=atlas, confidence=np.ones((8, 8), np.float32), source=source)


def test_colour_histogram_counts_observed_texels_only():
    h = colour_histogram([_texture((250, 10, 10), observed=0.5), None])
    assert h.shape == (64,) and h.sum() == pytest.approx(1.0)
    assert h[(3 * 4 + 0) * 4 + 0] == pytest.approx(1.0)  # all red, none of the green prior
    assert colour_histogram([None]) is None
    white, red = colour_histogram([_texture((240, 240, 240))]), colour_histogram([_texture((250, 10, 10))])
    assert float(np.sum(np.sqrt(white * red))) == pytest.approx(0.0)


def _run(colour_after):
    seen = [f for f in range(40) if not 12 <= f < 24]
    tr = Tracker(DEFAULT.with_(reid_max_gap_s=1.5))
    for f in range(40):
        tex = _texture((250, 10, 10) if f < 12 else colour_after)
        obs = [TrackObservation(T_world_from_vehicle=T_from_xyz_yaw([5.0 + 0.8 * f, 0.0, 0.0], 0.0), texture=tex)]
        tr.update(obs if f in seen else [], f, f / 10.0)
    return finalize(tr, box_mesh)


def test_a_differently_coloured_vehicle_is_not_reidentified():
    assert len(_run((250, 10, 10))) == 1
    assert len(_run((240, 240, 240))) == 2
