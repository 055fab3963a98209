"""The goal of a system with inertia: the goal waypoint at rest (``systems.rest``), and ``[task] goal_state``."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import MAPS
from hypothesis import given, settings
from hypothesis import strategies as st

from rrtguard.boxes import Box
from rrtguard.step_scales import step_reach
from rrtguard.systems import load_scenario, make_platform
from rrtguard.systems.rest import rest_state
from rrtguard.tracking import RunStatus, track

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
@given(st.floats(-1.5, 4.6), st.floats(0.0, 1.0))   # headings inside the map's X, theta in [-pi/2, 3 pi/2]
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


STOPPED = "goal_state = {dims = [2, 3], value = [0.0, 0.0], tolerance = [0.1, 0.1]}   # stopped at the goal\n"


def _di_map(tmp_path, goal_state: str = ""):
    """maps/double_integrator.toml (|a| <= 10: plans in a second), with ``goal_state`` in its [task] table."""
    text = (MAPS / "double_integrator.toml").read_text().replace(
        'file  = "double_integrator.npz"', f'file  = "{MAPS / "double_integrator.npz"}"')
    m = tmp_path / f"di{len(goal_state)}.toml"
    text = text.replace("eps_u = [0.5, 0.5]", "eps_u = [0.1, 0.1]")   # a tighter speed box: it stops sooner
    m.write_text(text.replace("[task]\n", "[task]\n" + goal_state, 1))
    return make_platform(load_scenario(m))


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_reached_with_a_goal_state_means_the_true_state_meets_every_tolerance(seed):
    p = _PLATFORMS.get("stopped")
    if p is None:
        import tempfile
        from pathlib import Path

        p = _PLATFORMS["stopped"] = _di_map(Path(tempfile.mkdtemp()), STOPPED)
    gs, goal, tol = p.scenario.goal_state, p.scenario.goal, p.policy.goal_tolerance
    assert gs.dims == (2, 3) and np.all(gs.value == 0) and np.all(gs.tolerance == 0.1)
    rng = np.random.default_rng(seed)
    x = np.r_[goal + rng.uniform(-tol, tol, 2) / 2, rng.uniform(-0.3, 0.3, 2)]      # the true state
    box = Box(x - rng.uniform(0, 0.1, 4), x + rng.uniform(0, 0.1, 4))
    if p.goal_reached(box):
        assert np.abs(x[:2] - goal).sum() <= tol and np.all(np.abs(x[2:]) <= 0.1)
    err = p.goal_error(x)
    assert err[:2] == pytest.approx(list(x[:2] - goal)) and err[2:] == pytest.approx(list(x[2:]))
    # at the goal in the plane, but moving: not reached with the goal state, reached without it
    moving = Box(np.r_[goal - 0.01, 0.15, -0.02], np.r_[goal + 0.01, 0.18, 0.02])
    assert not p.goal_reached(moving) and p.goal_reached(Box(np.r_[goal - 0.01, -0.05, -0.05],
                                                             np.r_[goal + 0.01, 0.05, 0.05]))
    assert _PLATFORMS.setdefault("free", make_platform(load_scenario(MAPS / "double_integrator.toml"))
                                 ).goal_reached(moving)


def test_a_run_with_goal_state_stopped_ends_at_rest_and_one_cut_short_is_not_reached(tmp_path):
    free, stopped = _di_map(tmp_path), _di_map(tmp_path, STOPPED)
    r = free.plan(seed=1)
    # without a goal state the run ends at the goal still moving (the path arrives at speed) ...
    tf = track(free, r.reference, seed=1, max_steps=600)
    assert tf.status == RunStatus.REACHED and np.max(np.abs(tf.records[-1].x_next[2:])) > 0.1
    # ... with "stopped" the goal waypoint is at rest and the run ends only once the true speed is within 0.1
    ts = track(stopped, r.reference, seed=1, max_steps=1500)
    assert ts.status == RunStatus.REACHED, ts.message
    assert ts.collisions == 0 and ts.box_escapes == 0
    x = np.asarray(ts.records[-1].x_next)
    assert np.all(np.abs(x[2:]) <= 0.1) and np.abs(x[:2] - stopped.scenario.goal).sum() <= stopped.policy.goal_tolerance
    prev = ts.records[-2]
    assert not stopped.goal_reached(Box(prev.box_lower, prev.box_upper))
    err = stopped.goal_error(x)
    assert all(e is not None for e in err) and np.allclose(err, np.r_[x[:2] - stopped.scenario.goal, x[2:]])
    # cut short before the goal (the free run needed tf.steps): the step limit, not reached, and truly short
    cut = track(stopped, r.reference, seed=1, max_steps=tf.steps - 10)
    assert cut.status == RunStatus.STEP_LIMIT and not cut.reached_goal
    xc = np.asarray(cut.records[-1].x_next)
    assert np.abs(xc[:2] - stopped.scenario.goal).sum() > stopped.policy.goal_tolerance
