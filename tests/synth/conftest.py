from __future__ import annotations

import json

import pytest


@pytest.fixture(scope="session")
def small_camera(tmp_path_factory):
    """A KITTI-like camera at a quarter of the size (fast tests)."""
    p = tmp_path_factory.mktemp("cam") / "small.json"
    p.write_text(json.dumps({"fx": 180.4, "fy": 180.4, "cx": 152.4, "cy": 43.2, "width": 310, "height": 94}))
    return str(p)
