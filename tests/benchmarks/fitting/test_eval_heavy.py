"""``permo eval heavy`` on one rendered image of heavy vehicles and one of cars."""

from __future__ import annotations

import pytest

from benchmarks.fitting.eval_heavy import EvalHeavyJob, run
from core.errors import InputError


def test_bad_jobs_are_refused_before_any_work():
    with pytest.raises(InputError, match="images"):
        EvalHeavyJob(images=0, car_images=0)
    with pytest.raises(InputError, match="min-px"):
        EvalHeavyJob(min_px=0)


@pytest.mark.slow
def test_eval_heavy_reports_every_setting_with_and_without_the_heavy_templates():
    r = run(EvalHeavyJob(images=1, car_images=1))
    s = r["settings"]
    assert {"heavy/coco=right/heavy", "heavy/coco=right/car_only", "heavy/coco=car/heavy",
            "cars/coco=truck/heavy", "cars/coco=bus/car_only"} <= set(s)
    # Without the heavy templates nothing is fitted with one; with them and COCO right, some are.
    assert s["heavy/coco=right/car_only"]["heavy_template_share"] == 0.0
    assert s["heavy/coco=right/heavy"]["vehicles"] > 0
    assert 0.0 <= s["heavy/coco=right/heavy"]["right_class_share"] <= 1.0
    assert 0.0 <= s["cars/coco=truck/heavy"]["turned_large_share"] <= 1.0
