"""report.json records the values behind the preset names, and the ground plane is a value type."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from perceive.fitting.config import PRESETS as FIT_PRESETS
from perceive.fitting.ground import camera_pose, ground_plane
from perceive.geometry import invert_T
from perceive.pipeline import PerceiveConfig
from perceive.types import GroundPlane
from scenes.capture import CaptureConfig, resolved_config
from tracking.config import PRESETS as TRACKER_PRESETS


def test_resolved_config_holds_the_preset_values():
    cfg = CaptureConfig(perceive=PerceiveConfig(fit_preset="fast", size_prior="model"), tracker_preset="default")
    r = json.loads(json.dumps(resolved_config(cfg), default=str))  # what report.json holds
    assert r["fit"]["size_source"] == "model"  # the data's size prior, not the preset's
    fast = dataclasses.asdict(FIT_PRESETS["fast"])
    assert {k: v for k, v in r["fit"].items() if k != "size_source"} == \
        json.loads(json.dumps({k: v for k, v in fast.items() if k != "size_source"}, default=str))
    assert r["fit"] != json.loads(json.dumps(resolved_config(dataclasses.replace(
        cfg, perceive=dataclasses.replace(cfg.perceive, fit_preset="lm")))["fit"], default=str))
    assert r["tracker"]["max_age"] == TRACKER_PRESETS["default"].max_age
    assert r["detector"] is not None
    gt = dataclasses.replace(cfg, perceive=dataclasses.replace(cfg.perceive, detector="gt"))
    assert resolved_config(gt)["detector"] is None  # label boxes: no detector settings apply


@pytest.mark.parametrize("h, pitch, roll", [(1.65, 0.0, 0.0), (1.4, 0.08, -0.03)])
def test_ground_plane_is_the_world_ground_in_the_camera_frame(h, pitch, roll):
    plane = ground_plane(h, pitch, roll)
    assert isinstance(plane, GroundPlane) and plane.offset == pytest.approx(h)
    n, d = plane  # still unpacks as the (n, d) pair
    T_cw = invert_T(camera_pose(h, pitch, roll))
    for x, y in [(5.0, 0.0), (20.0, -3.0), (8.0, 4.0)]:
        X = T_cw[:3, :3] @ np.array([x, y, 0.0]) + T_cw[:3, 3]
        assert n @ X + d == pytest.approx(0.0, abs=1e-9)
    above = T_cw[:3, :3] @ np.array([5.0, 0.0, 1.0]) + T_cw[:3, 3]
    assert n @ above + d == pytest.approx(1.0)  # the normal points up, distances in metres


@pytest.mark.parametrize("bad", [{"camera_motion": "moving"}, {"texture_views": 0}, {"calibration_frames": 0},
                                 {"calibration_target_std_m": 0.0}])
def test_capture_config_is_checked_when_made(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        CaptureConfig(perceive=PerceiveConfig(), **bad)
