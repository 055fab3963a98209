"""The goal of a system with inertia: the goal waypoint at rest (``systems.rest``), and ``[task] goal_state``."""
from __future__ import annotations

import numpy as np
from conftest import MAPS
from hypothesis import given, settings
from hypothesis import strategies as st

from rrtguard.step_scales import step_reach
from rrtguard.systems import load_scenario, make_platform
from rrtguard.systems.rest import rest_state

DI, UNI = MAPS / "di_inertia.toml", MAPS / "unicycle.toml"
_PLATFORMS: dict = {}


def _platform(path):
    if path not in _PLATFORMS:
        _PLATFORMS[path] = make_platform(load_scenario(path))
    return _PLATFORMS[path]


@settings(max_examples=25, deadline=None)
@given(st.floats(0.5, 11.5), st.floats(0.5, 11.5), st.floats(-1, 1), st.floats(-1, 1))
def test_the_double_integrators_rest_is_stopped_and_a_fixed_point_of_its_net(px, py, vx, vy):
    p = _platform(DI)
    sc = p.scenario
    r = rest_state(p.model, sc.state_box, sc.control_box, [px, py, vx, vy], sc.plane,
                   step_reach(p.model, sc.state_box, sc.control_box), p.eps_x)
    assert r[0] == px and r[1] == py                  # the plane is kept
    assert np.all(np.abs(r[2:]) <= 1e-9)              # the velocities go to rest, from any speed
    # the exact net leaves it where it is under a = 0, and moves every state with a nonzero speed
    assert np.allclose(p.model.step(r, np.zeros(2)), r, atol=1e-9)
    assert not np.allclose(p.model.step(np.r_[px, py, 0.3, 0.0], np.zeros(2)), [px, py, 0.3, 0.0], atol=1e-3)


@settings(max_examples=15, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(0.0, 1.0))
def test_the_unicycles_rest_keeps_its_heading_and_stops(theta, v):
    # the fitted net: at speed 0 the heading moves nothing (within the net's noise), so it keeps the last one
    p = _platform(UNI)
    sc = p.scenario
    r = rest_state(p.model, sc.state_box, sc.control_box, [2.0, 8.5, theta, v], sc.plane,
                   step_reach(p.model, sc.state_box, sc.control_box), p.eps_x)
    assert r[0] == 2.0 and r[1] == 8.5 and r[2] == theta
    assert r[3] <= 0.05                               # the speed grid's first points (0, 0.05): at rest


def test_the_goal_waypoint_and_the_targets_past_the_path_are_the_goal_at_rest():
    p = _platform(DI)
    sc = p.scenario
    last = np.r_[sc.goal - [0.05, 0.05], 0.6, 0.8]    # the path's last waypoint: near the goal, at speed
    g = p.goal_waypoint(last)
    assert np.array_equal(g[:2], sc.goal) and np.all(g[2:] == 0.0)
    w1 = np.r_[sc.goal - [0.2, 0.2], 0.6, 0.8]
    T = p.targets([w1, last], prior=None, horizon=4)  # two waypoints left, four predicted boxes
    assert np.array_equal(T[0], w1) and np.array_equal(T[1], last)
    assert np.array_equal(T[2], g) and np.array_equal(T[3], g)
    assert np.array_equal(p.targets([w1, last], prior=None, horizon=2), np.stack([w1, last]))
