"""Systems with inertia (issue 17): the double integrator with |a| <= 1 plans with the full-state metric."""
from __future__ import annotations

import importlib.util

import numpy as np
from conftest import MAPS, ROOT
from hypothesis import given, settings
from hypothesis import strategies as st

from rrtguard.boxes import Box
from rrtguard.model import ReluMLP
from rrtguard.planning.rrt import metric_weights, step_reach
from rrtguard.systems import load_scenario, make_platform

DI = MAPS / "di_inertia.toml"


def _script():
    spec = importlib.util.spec_from_file_location("make_inertia_systems", ROOT / "scripts" / "make_inertia_systems.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_shipped_net_is_the_saturated_double_integrator(seed):
    mod = _script()
    net, _ = ReluMLP.load_with_extras(MAPS / "di_inertia.npz")
    rng = np.random.default_rng(seed)
    x = rng.uniform([0, 0, -1, -1], [12, 12, 1, 1], (64, 4))
    u = rng.uniform(-1, 1, (64, 2))
    np.testing.assert_allclose(net.step(x, u), mod.di_inertia_step(x, u), atol=1e-12, rtol=0)
    assert np.all(np.abs(net.step(x, u)[:, 2:]) <= 1.0 + 1e-12)   # the speed saturates


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_step_reach_of_a_linear_net(seed):
    # x+ = A x + B u on a box: the largest change per dimension is |(A - I) x + B u| maximised over corners
    rng = np.random.default_rng(seed)
    A, B = np.eye(3) + 0.1 * rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    net = ReluMLP([(np.hstack([A, B]), np.zeros(3))])
    X, U = Box([-1, -2, 0], [1, 2, 3]), Box([-0.5, -1], [0.5, 1])
    r = step_reach(net, X, U, n=4096)
    M = np.hstack([A - np.eye(3), B])
    true_max = np.max(np.abs(np.stack([M @ np.r_[c] for c in Box(np.r_[X.lower, U.lower],
                                                                   np.r_[X.upper, U.upper]).corners()])), axis=0)
    assert np.all(r <= true_max + 1e-12) and np.all(r >= 0.5 * true_max)   # a sampled lower estimate
    w = metric_weights(r, (0, 1))
    assert w[:2] == (1.0, 1.0) and np.isclose(w[2], max(r[0], r[1]) / r[2])


def test_double_integrator_with_inertia_plans_in_budget():
    sc = load_scenario(DI)
    p = make_platform(sc)
    st_ = p.planner_settings
    assert sc.planner == {} and st_.metric == "full"        # no [planner] table: defaults from the system
    r = p.plan(seed=0, max_nodes=20_000, time_limit=120.0)  # the budget is in nodes (no timed test)
    assert r.solved and r.n_nodes < 20_000
    # consecutive nodes of the path are one model step apart under the edge's control
    path = r.path
    u = r.controls[path[1:] - 1]                            # edge k ends at node k (edges in node order)
    np.testing.assert_array_equal(r.edges[path[1:] - 1, 1], path[1:])
    np.testing.assert_allclose(p.model.step(r.nodes[path[:-1]], u), r.nodes[path[1:]], atol=1e-12, rtol=0)
    assert np.all(sc.control_box.contains(u))
    # inside the safe set: in X, every node off every obstacle grown by the clearance (the goal node: by 0)
    assert np.all(sc.state_box.contains(r.nodes))
    c = st_.clearance
    for k in path[1:-1]:
        for o in sc.obstacles:
            assert not Box(o.lower - c, o.upper + c).contains(r.nodes[k, :2])
    assert not any(o.contains(r.nodes[path[-1], :2]) for o in sc.obstacles)
    assert np.abs(r.nodes[path[-1], :2] - sc.goal).sum() <= st_.goal_tolerance
    assert np.allclose(r.nodes[0], sc.start) and np.all(r.nodes[0, 2:] == 0)   # from rest
