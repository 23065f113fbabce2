"""report.json records the configuration tree of values (and the preset names as provenance); the
defaults are today's; the ground plane is a value type."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from core.geometry import invert_T
from core.road import camera_pose, ground_plane
from core.types import GroundPlane
from perceive.config import CameraConfig, PerceiveConfig
from perceive.detect import PRESETS as DETECTOR_PRESETS
from perceive.detect import GtBoxes
from perceive.fitting.config import PRESETS as FIT_PRESETS
from perceive.fitting.config import fit_config
from perceive.pipeline import DEFAULT_GROUND
from scenes.capture import CaptureConfig, resolved_config
from tracking.config import PRESETS as TRACKER_PRESETS


def test_resolved_config_is_the_tree_of_values():
    cfg = CaptureConfig(perceive=PerceiveConfig(fit=fit_config("fast", "model")), tracker=TRACKER_PRESETS["default"])
    r = json.loads(json.dumps(resolved_config(cfg), default=str))  # what report.json holds
    assert set(r) >= {"perceive", "tracker", "camera", "camera_motion"}
    assert r["perceive"]["fit"]["size_source"] == "model"  # the data's size prior, not the preset's
    fast = dataclasses.asdict(FIT_PRESETS["fast"])
    assert {k: v for k, v in r["perceive"]["fit"].items() if k != "size_source"} == \
        json.loads(json.dumps({k: v for k, v in fast.items() if k != "size_source"}, default=str))
    assert r["tracker"]["max_age"] == TRACKER_PRESETS["default"].max_age
    assert r["perceive"]["detect"]["backend"] == "ssd-mobilenet"
    assert r["perceive"]["detect"]["full_pixels"] == DETECTOR_PRESETS["default"].full_pixels
    assert r["camera"] == {"height_m": 1.65, "pitch_rad": 0.0, "roll_rad": None}
    gt = dataclasses.replace(cfg, perceive=dataclasses.replace(cfg.perceive, detect=GtBoxes()))
    assert resolved_config(gt)["perceive"]["detect"] == {"backend": "gt"}  # label boxes: no detector settings


def test_default_configs_are_todays_defaults():
    """``PerceiveConfig()`` and ``CaptureConfig()`` are what permo perceive / the capture ran by default
    when they held preset names: detector preset 'default', fit 'lm' with the KITTI size prior, tracker
    'default', a level camera 1.65 m up for the ground prior."""
    p = PerceiveConfig()
    assert p.detect == DETECTOR_PRESETS["default"]
    assert p.fit == dataclasses.replace(FIT_PRESETS["lm"], size_source="kitti")
    assert p.network.dense_weights is None and p.network.device == "cpu" and p.network.torch_threads == 1
    c = CaptureConfig()
    assert c.perceive == p and c.tracker == TRACKER_PRESETS["default"]
    assert not c.camera.estimated and c.camera.plane().offset == pytest.approx(1.65)
    np.testing.assert_array_equal(DEFAULT_GROUND.normal, ground_plane(1.65).normal)
    assert DEFAULT_GROUND.offset == 1.65


@pytest.mark.parametrize("bad", [{"height_m": 0.0}, {"height_m": float("nan")}, {"pitch_rad": 2.0},
                                 {"roll_rad": -1.6}])
def test_camera_config_is_checked_when_made(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        CameraConfig(**bad)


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
        CaptureConfig(**bad)
