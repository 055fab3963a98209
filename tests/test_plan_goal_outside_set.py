"""A plan with [guard] invariant keeps every tree node in the set: a goal whose tolerance box misses the set is
refused at once, naming the set's span (not searched for until the time limit)."""
from __future__ import annotations

import copy
import time

import numpy as np
import pytest
from conftest import ROBOT_MAZE

from rrtguard.boxes import Box
from rrtguard.control.invariant import InvariantSet
from rrtguard.planning.rrt import PlanningError
from rrtguard.systems import load_scenario, make_platform


@pytest.fixture(scope="module")
def robot():
    pf = make_platform(load_scenario(ROBOT_MAZE))
    sc = pf.scenario
    C = InvariantSet.compute(pf.model, sc.state_box, sc.control_box, pf.eps_x, pf.eps_u, sc.eps_y,
                             pf.guard_obstacles, cells=40, controls=5, progress=False)
    return pf, C


def _goal_box(pf, tol):
    sc = pf.scenario
    lo, hi = sc.state_box.lower.copy(), sc.state_box.upper.copy()
    P = list(sc.plane)
    lo[P], hi[P] = np.asarray(sc.goal) - tol, np.asarray(sc.goal) + tol
    return Box(lo, hi)


def test_meets_and_extent_of_a_cell_set(robot):
    pf, C = robot
    assert C.meets(_goal_box(pf, 0.5))
    ext = C.extent()
    pts = pf.scenario.state_box.sample(np.random.default_rng(0), 20000)
    inside = pts[C.contains(pts)]
    assert inside.size and np.all((inside >= ext.lower) & (inside <= ext.upper))
    # a box beyond the set's span in one dimension meets nothing; one over a cell of C meets it
    far = Box(ext.lower - 10.0, np.r_[ext.lower[0] - 1.0, ext.upper[1:] + 10.0])
    assert not C.meets(far)
    lo, hi = C.cells.bounds(np.flatnonzero(C.alive)[:1])
    assert C.meets(Box(lo[0], hi[0]))


def test_a_goal_outside_the_set_is_refused_at_once(robot):
    pf, C = robot
    goal_x = float(pf.scenario.goal[0])
    cut = copy.copy(C)   # its own alive and mask below; cells and witnesses shared
    lo, hi = cut.cells.bounds()
    cut.alive = cut.alive & (np.abs(0.5 * (lo[:, 0] + hi[:, 0]) - goal_x) > 3.0)   # C without the cells near the goal
    cut._mask = cut._complement = None
    assert cut.n_cells > 0 and not cut.meets(_goal_box(pf, 0.5))
    pf._invariant = cut
    try:
        t = time.perf_counter()
        with pytest.raises(PlanningError, match=r"lies outside the set of \[guard\] invariant.*spans x0 in \["):
            pf.plan(seed=0, time_limit=30.0)
        assert time.perf_counter() - t < 5.0   # refused before any search, not at the time limit
    finally:
        pf._invariant = None
