"""The amodal box of a car cut by the image border, from a fit to its visible parts (exact render labels)."""

from __future__ import annotations

import numpy as np
import pytest

from core.types import Detection
from perceive.fitting.boxes import amodal_box, truncation
from perceive.fitting.config import PRESETS
from perceive.fitting.fit import Fitter

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def truncated_car():
    """(model, rig, sample, vehicle label) of a render whose car 1 is half left of the image."""
    from perceive.vehicle_model import load_default_model
    from synth.dataset import camera_rig
    from synth.sample import ShapeSource, generate_sample

    model = load_default_model()
    rig = camera_rig("kitti")
    s = generate_sample(ShapeSource(model), rig, seed=3, index=6, min_vehicles=1, max_vehicles=6)
    v = next(v for v in s.vehicles if v.instance_id == 1)
    full = np.asarray(v.box_full)
    assert v.truncation > 0.4 and v.box_visible[0] == 0.0 and full[0] < -100  # half of it is left of the image
    return model, rig, s, v


def _amodal_of_fit(truncated_car, det_box):
    from benchmarks.network.oracle import dense_from_labels

    model, rig, s, v = truncated_car
    det = Detection(np.asarray(det_box, np.float32), 0.9, "car", "gt")
    dense = dense_from_labels(s.labels.instance, s.labels.part, s.labels.uv, 1, det, v.spec.vehicle_type)
    fit = Fitter(model, PRESETS["lm"]).fit(dense, rig.intrinsics)
    assert fit is not None
    return amodal_box(fit, rig.intrinsics)


@pytest.mark.parametrize("short_px", [0.0, 6.0])
def test_truncated_car_amodal_box_within_10_percent_of_its_full_extent(truncated_car, short_px):
    """Also when the detector's box stops ``short_px`` before the border the mask runs into (the cut
    edge must then weigh nothing in the fit, or it pulls the car's end to the border)."""
    _, rig, _, v = truncated_car
    full = np.asarray(v.box_full)
    box = _amodal_of_fit(truncated_car, np.asarray(v.box_visible) + np.array([short_px, 0, 0, 0]))
    w, h = full[2] - full[0], full[3] - full[1]
    err = np.abs(box - full) / np.array([w, h, w, h])
    assert np.all(err <= 0.10), (box, full)
    assert box[0] < -0.9 * (-full[0])  # the extent beyond the border is recovered, not the border itself
    true_trunc = truncation(full, (rig.intrinsics.width, rig.intrinsics.height))
    assert truncation(box, (rig.intrinsics.width, rig.intrinsics.height)) == pytest.approx(true_trunc, abs=0.05)
