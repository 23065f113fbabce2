"""Shared scene fixtures (built once per session: the exports are pure functions of the scene)."""

import pytest
from export_fixtures import demo_scene


@pytest.fixture(scope="session")
def static_scene():
    return demo_scene(moving_camera=False)


@pytest.fixture(scope="session")
def moving_scene():
    return demo_scene(moving_camera=True)
