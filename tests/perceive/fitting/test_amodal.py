"""The amodal box of a car cut by the image border, from a fit to its visible parts (exact render labels)."""

from __future__ import annotations

import numpy as np
import pytest

from core.types import Detection
from perceive.fitting.boxes import amodal_box
from perceive.fitting.config import PRESETS
from perceive.fitting.fit import Fitter

pytestmark = pytest.mark.slow


def test_truncated_car_amodal_box_within_10_percent_of_its_full_extent():
    from benchmarks.network.oracle import dense_from_labels
    from perceive.vehicle_model import load_default_model
    from synth.dataset import camera_rig
    from synth.sample import ShapeSource, generate_sample

    model = load_default_model()
    rig = camera_rig("kitti")
    s = generate_sample(ShapeSource(model), rig, seed=3, index=6, min_vehicles=1, max_vehicles=6)
    v = next(v for v in s.vehicles if v.instance_id == 1)
    full = np.asarray(v.box_full)
    assert v.truncation > 0.4 and v.box_visible[0] == 0.0 and full[0] < -100  # half of it is left of the image
    det = Detection(np.asarray(v.box_visible, np.float32), 0.9, "car", "gt")
    dense = dense_from_labels(s.labels.instance, s.labels.part, s.labels.uv, 1, det, v.spec.vehicle_type)
    fit = Fitter(model, PRESETS["lm"]).fit(dense, rig.intrinsics)
    assert fit is not None
    box = amodal_box(fit, rig.intrinsics)
    w, h = full[2] - full[0], full[3] - full[1]
    err = np.abs(box - full) / np.array([w, h, w, h])
    assert np.all(err <= 0.10), (box, full)
    assert box[0] < -0.9 * (-full[0])  # the extent beyond the border is recovered, not the border itself
