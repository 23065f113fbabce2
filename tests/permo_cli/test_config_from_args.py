"""Each command turns its arguments into the typed configuration in one place, preset names resolved
into values there; the defaults are those of the configuration types."""

from __future__ import annotations

import argparse
import math

import pytest

from core.errors import InputError
from perceive.config import CameraConfig, NetworkConfig, PerceiveConfig
from perceive.detect import PRESETS as DETECTOR_PRESETS
from perceive.detect import GtBoxes
from perceive.fitting.config import fit_config
from scenes.config import CaptureConfig
from tracking.config import PRESETS as TRACKER_PRESETS


def test_capture_arguments_become_the_tree_and_the_preset_names():
    from permo_cli.capture import build_parser, capture_config_from_args, capture_presets_from_args

    args = build_parser().parse_args(["clip.mp4", "--out", "scene.usd", "--fit", "fast", "--camera-pitch", "2"])
    cfg = capture_config_from_args(args)
    assert cfg.perceive == PerceiveConfig(fit=fit_config("fast", "kitti"), network=NetworkConfig(device="auto"))
    assert cfg.perceive.detect == DETECTOR_PRESETS["default"] and cfg.tracker == TRACKER_PRESETS["default"]
    assert cfg.camera == CameraConfig(height_m=None, pitch_rad=math.radians(2.0), roll_rad=None)
    assert cfg.calibration_max_frames == 30 and cfg.texture_views == 3
    assert capture_presets_from_args(args) == {"detector": "ssd-mobilenet", "detector_preset": "default",
                                               "fit": "fast", "size_prior": "kitti", "tracker": "default"}
    gt = build_parser().parse_args(["c.mp4", "--out", "s.usd", "--detector", "gt", "--labels", "L",
                                    "--texture-views", "0", "--no-texture"])
    cfg = capture_config_from_args(gt)
    assert cfg.perceive.detect == GtBoxes() and cfg.texture_views is None and not cfg.perceive.texture
    assert cfg.camera == CameraConfig(height_m=None, pitch_rad=None)
    online = capture_config_from_args(build_parser().parse_args(["c.mp4", "--out", "s.usd", "--online"]))
    assert online.tracker == TRACKER_PRESETS["default"].with_(online=True)
    assert not online.refit and not online.plausibility.enabled  # both use whole tracks
    assert cfg.refit and cfg.plausibility.enabled
    assert not capture_config_from_args(build_parser().parse_args(["c.mp4", "--out", "s.usd", "--no-refit"])).refit
    with pytest.raises(InputError, match="--camera-height"):
        capture_config_from_args(build_parser().parse_args(["c.mp4", "--out", "s.usd", "--camera-height", "-1"]))


def test_perceive_arguments_become_the_config_and_the_camera():
    from permo_cli.main import build_permo_parser
    from permo_cli.perceive import camera_config_from_args, perceive_config_from_args

    def parse(*extra):
        return build_permo_parser("perceive").parse_args(["perceive", "a.png", "--out", "a.json", *extra])

    assert perceive_config_from_args(parse()) == PerceiveConfig(texture=False)
    assert perceive_config_from_args(parse("--assets-dir", "A", "--initial-position", "geometric")) == \
        PerceiveConfig(initial_position="geometric")
    assert camera_config_from_args(parse()) == CameraConfig(height_m=None, pitch_rad=None, roll_rad=None)
    assert camera_config_from_args(parse("--camera-height", "0")) is None  # no ground prior
    assert camera_config_from_args(parse("--camera-height", "1.4")) == CameraConfig(1.4, 0.0)
    with pytest.raises(InputError, match="--camera-height"):
        camera_config_from_args(parse("--camera-height", "40"))


def test_eval_capture_arguments_become_the_tree():
    from permo_cli.evaluation.capture import capture_config_from_args

    ns = argparse.Namespace(detector="gt", fit="lm", size_prior="none", texture=False, tracker_preset="kitti",
                            camera_motion="static", no_refit=True, no_plausibility=True, track_search=None)
    cfg = capture_config_from_args(ns)
    assert not cfg.refit and not cfg.plausibility.enabled
    assert cfg.track_search == CaptureConfig.track_search
    assert capture_config_from_args(argparse.Namespace(**{**vars(ns), "track_search": "on"})).track_search
    assert not capture_config_from_args(argparse.Namespace(**{**vars(ns), "track_search": "off"})).track_search
    assert cfg.perceive.detect == GtBoxes() and cfg.perceive.fit == fit_config("lm", None)
    assert cfg.tracker == TRACKER_PRESETS["kitti"] and cfg.camera_motion == "static"
