"""The plan view of a road (chains of arcs): closed-form points against numerical integration, and
road coordinates (s, t) as the exact inverse of their world points."""

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from core.road import arc_chain_coordinates, arc_chain_points, arc_chain_world

CHAIN = ((10.0, 0.0), (25.0, 0.02), (15.0, -0.05), (8.0, 0.0))
START, HEADING = (3.0, -2.0), 0.4


def test_points_follow_the_curvature_integrated_numerically():
    s = np.linspace(0.0, 58.0, 58001)
    k = np.select([s < 10, s < 35, s < 50], [0.0, 0.02, -0.05], 0.0)
    h = HEADING + cumulative_trapezoid(k, s, initial=0.0)
    x = START[0] + cumulative_trapezoid(np.cos(h), s, initial=0.0)
    y = START[1] + cumulative_trapezoid(np.sin(h), s, initial=0.0)
    got = arc_chain_points(START, HEADING, CHAIN, s[::500])
    assert np.allclose(got[:, 0], x[::500], atol=1e-3) and np.allclose(got[:, 1], y[::500], atol=1e-3)
    assert np.allclose(got[:, 2], h[::500], atol=1e-4)  # the trapezoids blur each jump of curvature
    assert got[-1, 2] == pytest.approx(HEADING + 25 * 0.02 - 15 * 0.05)


def test_the_ends_are_extended_along_the_first_and_last_pieces():
    before, start = arc_chain_points(START, HEADING, CHAIN, np.array([-5.0, 0.0]))
    assert np.allclose(start[:2] - before[:2], 5.0 * np.array([np.cos(HEADING), np.sin(HEADING)]))
    end, after = arc_chain_points(START, HEADING, CHAIN, np.array([58.0, 61.0]))
    assert np.allclose(after[:2] - end[:2], 3.0 * np.array([np.cos(end[2]), np.sin(end[2])]))


def test_road_coordinates_invert_world_points():
    rng = np.random.default_rng(0)
    st = np.stack([rng.uniform(-3.0, 61.0, 200), rng.uniform(-9.0, 9.0, 200)], axis=1)
    world = arc_chain_world(START, HEADING, CHAIN, st)
    back = arc_chain_coordinates(START, HEADING, CHAIN, world[:, :2])
    assert np.allclose(back, st, atol=1e-6)
    # t is to the left: a point left of the start heading has t > 0
    left = np.array(START) + 2.0 * np.array([-np.sin(HEADING), np.cos(HEADING)])
    assert arc_chain_coordinates(START, HEADING, CHAIN, left[None])[0] == pytest.approx([0.0, 2.0], abs=1e-9)
