"""The invariant set's grid rung (``tiers.grid``): its answer is the brute-force best certified one-step plan into C,
and an answer the deadline cut short competes with it (the lower objective is applied).

The k-step set of ``test_invariant_steps`` (a 1-D double integrator with a post)."""
from __future__ import annotations

import numpy as np
import pytest
from test_invariant_steps import EPS_U, EPS_X, EPS_Y, NET, POST, SEP, U, X, compute

from rrtguard.control.certificate import certify_plan
from rrtguard.control.guard import SafetyGuard
from rrtguard.control.ladder import Ladder
from rrtguard.control.tier import Candidate, Tier, objective
from rrtguard.control.tiers.grid import GRID, GridTier, grid_controls


@pytest.fixture(scope="module")
def guard():
    return SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST], invariant=compute(10), margin=SEP / 4)


def test_the_grid_holds_the_sets_controls_and_a_grid_of_u():
    g = grid_controls([[0.0], [1.0]], U)
    assert g[:2].tolist() == [[0.0], [1.0]] and len(g) == 5   # -1, -0.5, 0.5 added; 0 and 1 not twice
    assert len(grid_controls(np.zeros((1, 4)), U.__class__(np.zeros(4), np.ones(4)))) == 1   # 5^4 > 125: its own


def test_the_grid_rung_is_the_brute_force_best(guard):
    """From states of C toward random references: the rung's control is the least objective among the grid's
    certified one-step plans into C (computed here by the certificate, control by control)."""
    rng = np.random.default_rng(0)
    C = guard.invariant
    c_lo, c_hi = C.cells.bounds()
    ids = np.flatnonzero(C.alive)
    grid = grid_controls(C.controls, U)
    answered = 0
    for _ in range(60):
        k = ids[rng.integers(ids.size)]
        x = rng.uniform(c_lo[k], c_hi[k])
        y, ref = x + rng.uniform(-1, 1, 2) * EPS_Y, rng.uniform(X.lower, X.upper)
        q = guard.query(y, EPS_Y, ref)
        certs = [certify_plan(guard.problem, q.meas, u[None])[0] for u in grid]
        best = min((objective(guard.problem, q, u[None], [c.box]), i) for i, (u, c) in enumerate(zip(grid, certs))
                   if c.ok)
        r = guard.solve(y, EPS_Y, ref, only=[GRID])
        assert r.ok and r.tier == GRID
        assert np.isclose(r.objective, best[0]) and np.allclose(r.u, grid[best[1]])
        answered += 1
    assert answered == 60


class _Cut(Tier):
    """A solving rung whose answer the deadline cut short (an incumbent): these controls, marked cut."""

    name = "cut incumbent"

    def __init__(self, u):
        self.u = u

    def try_step(self, problem, q):
        yield Candidate(controls=np.atleast_2d(self.u), message="incumbent", cut=True)


@pytest.mark.parametrize("u_cut, grid_wins", [([-1.0], True), ([0.7], False)])
def test_a_cut_answer_competes_with_the_grid(guard, u_cut, grid_wins):
    """Toward the post's far side: the cut answer is kept when its objective is lower, else the grid's."""
    y, ref = np.array([1.0, 0.5]), np.array([2.0, 1.0])
    g = GridTier([[0.0], [0.7]])   # 0.7 is not in the grid's own U points
    q = guard.query(y, EPS_Y, ref)
    r = Ladder(guard.problem, [_Cut(u_cut), g], 1).run(q)
    alone = Ladder(guard.problem, [g], 1).run(guard.query(y, EPS_Y, ref))
    cut = Ladder(guard.problem, [_Cut(u_cut)], 1).run(guard.query(y, EPS_Y, ref))
    assert r.ok and alone.ok and cut.ok
    assert r.objective == min(alone.objective, cut.objective)
    assert (r.tier == GRID) == grid_wins, (r.tier, alone.objective, cut.objective)
