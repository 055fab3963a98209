"""The invariant set's grid rung (``tiers.grid``): its answer is the brute-force best certified one-step plan into C
(found with fewer certificates: its lower bounds never exceed the certified objective), and an answer the deadline
cut short competes with it (the lower objective is applied).

The k-step set of ``test_invariant_steps`` (a 1-D double integrator with a post)."""
from __future__ import annotations

import time

import numpy as np
import pytest
from test_invariant_steps import EPS_U, EPS_X, EPS_Y, NET, POST, SEP, U, X, compute

from rrtguard.control.certificate import certify_plan
from rrtguard.control.guard import SafetyGuard
from rrtguard.control.ladder import FUTILE, PROBE, Ladder
from rrtguard.control.tier import Candidate, Tier, objective
from rrtguard.control.tiers.grid import GRID, POINTS, GridTier, grid_controls, lower_bounds


@pytest.fixture(scope="module")
def guard():
    return SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST], invariant=compute(10), margin=SEP / 4)


def test_the_grid_holds_the_sets_controls_and_a_grid_of_u():
    g = grid_controls([[0.0], [1.0]], U)
    assert g[:2].tolist() == [[0.0], [1.0]] and len(g) == 5   # -1, -0.5, 0.5 added; 0 and 1 not twice
    assert len(grid_controls(np.zeros((1, 4)), U.__class__(np.zeros(4), np.ones(4)))) == 1   # 5^4 > 125: its own


def brute_force_check(guard, queries, answer):
    """For each query: every grid control's lower bound is at most its certified objective, and ``answer(q)`` (the
    rung's result) is the least certified objective over the grid, computed here control by control."""
    grid = grid_controls(guard.invariant.controls, guard.problem.control_box)
    for q in queries:
        certs = [certify_plan(guard.problem, q.meas, u[None])[0] for u in grid]
        objs = np.array([objective(guard.problem, q, u[None], [c.box]) if c.ok else np.inf
                         for u, c in zip(grid, certs, strict=True)])
        lb = lower_bounds(guard.problem, q, grid)
        ok = np.isfinite(objs)
        assert ok.any() and np.all(lb[ok] <= objs[ok]), (lb[ok] - objs[ok]).max()
        r = answer(q)
        assert r.ok and r.tier == GRID
        assert np.isclose(r.objective, objs.min()) and np.allclose(r.u, grid[int(np.argmin(objs))])


def _states(guard, rng, n):
    C = guard.invariant
    c_lo, c_hi = C.cells.bounds()
    ids = np.flatnonzero(C.alive)
    for _ in range(n):
        k = ids[rng.integers(ids.size)]
        x = rng.uniform(c_lo[k], c_hi[k])
        yield x + rng.uniform(-1, 1, x.size) * guard.invariant.eps_y


def test_the_grid_rung_is_the_brute_force_best(guard):
    """From states of C toward random references: the rung's control is the least objective among the grid's
    certified one-step plans into C, and it certified fewer controls than the grid holds."""
    rng = np.random.default_rng(0)
    tier = guard.ladder.tier(GRID)
    used = []

    def answer(q):
        r = guard.solve(q.meas.y, EPS_Y, q.x_refs[0], only=[GRID])
        used.append(tier._used[-1])
        return r

    brute_force_check(guard, [guard.query(y, EPS_Y, rng.uniform(X.lower, X.upper)) for y in _states(guard, rng, 60)],
                      answer)
    assert np.mean(used) < 0.5 * len(tier.controls), used


def test_the_grid_rung_filtering_is_the_brute_force_best(guard):
    """Filtering a random nominal control: the least l1 distance to it among the certified grid controls."""
    rng = np.random.default_rng(1)
    qs = []
    for y in _states(guard, rng, 40):
        u_nom = rng.uniform(U.lower, U.upper)
        qs.append(guard.query(y, EPS_Y, u_nominal=u_nom, where="guard.filter"))
    brute_force_check(guard, qs, lambda q: guard.filter(q.meas.y, EPS_Y, q.u_nom, only=[GRID]))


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


class _Slow(Tier):
    """A solving rung that the deadline always cuts (it waits for it), or, with ``answer``, answers at once."""

    name = "slow solver"

    def __init__(self):
        self.calls, self.answer = 0, None

    def try_step(self, problem, q):
        self.calls += 1
        if self.answer is not None:
            yield Candidate(controls=np.atleast_2d(self.answer), message="solver", exact=True)
            return
        time.sleep(max(0.0, q.clock.left()))
        q.clock.check()   # raises DeadlineReached: the runner marks the step cut


def test_solving_rungs_that_the_deadline_always_cuts_rest_and_are_probed(guard):
    """After FUTILE steps on which the deadline cut the solving rung and the grid answered, the steps apply the grid's
    answer without running it, except every PROBE-th step; once it answers on a probe it runs every step again; a
    step the grid cannot answer runs the whole ladder."""
    slow = _Slow()
    grid = GridTier(grid_controls(guard.invariant.controls, U))
    ladder = Ladder(guard.problem, [slow, grid], 1)
    y, ref = np.array([1.0, 0.5]), np.array([2.0, 1.0])
    alone = Ladder(guard.problem, [grid], 1).run(guard.query(y, EPS_Y, ref))
    results = [ladder.run(guard.query(y, EPS_Y, ref, deadline=0.05)) for _ in range(40)]
    assert all(r.ok and r.tier == GRID and r.deadline and r.objective == alone.objective for r in results)
    assert slow.calls == FUTILE + len([k for k in range(FUTILE + 1, 41) if k % PROBE == 0])
    rested = [("rest" in r.message) for k, r in enumerate(results, 1) if k > FUTILE]
    assert rested == [bool(k % PROBE) for k in range(FUTILE + 1, 41)]
    slow.answer = alone.u   # it answers on the next probe (step 48), and then runs every step
    more = [ladder.run(guard.query(y, EPS_Y, ref, deadline=0.05)) for _ in range(12)]
    assert [r.tier for r in more[-4:]] == [slow.name] * 4 and slow.calls == 10 + 1 + 4
    never = GridTier(np.atleast_2d([1.0]))   # full force at X's far end: never certified
    slow2 = _Slow()
    lad2 = Ladder(guard.problem, [slow2, never], 1)
    lad2._futile = FUTILE   # as if it had rested: the grid has nothing, so the whole ladder runs
    r = lad2.run(guard.query(np.array([X.upper[0] - 0.05, 1.0]), EPS_Y, ref, deadline=0.05))
    assert slow2.calls == 1 and not r.ok


def test_without_a_set_the_grid_of_u_is_a_horizon_1_rung_of_one_safe_step():
    """No invariant set: at N = 1 the ladder still has the grid rung (the grid of U alone), its answer the brute-force
    best one-step certified control, and past a deadline that cuts every solving rung the step applies it; at N > 1
    no grid rung (a one-step plan is not a plan there)."""
    g = SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST], deadline=1e-9)
    assert GRID in [t.name for t in g.ladder.tiers]
    assert GRID not in [t.name for t in SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST], horizon=3).ladder.tiers]
    grid = g.ladder.tier(GRID).controls
    assert len(grid) == POINTS
    rng = np.random.default_rng(2)
    for _ in range(20):
        y, ref = rng.uniform([0.5, -0.5], [2.5, 0.5]), rng.uniform(X.lower, X.upper)
        r = g.solve(y, EPS_Y, ref)
        q = g.query(y, EPS_Y, ref)
        certs = [certify_plan(g.problem, q.meas, u[None])[0] for u in grid]
        objs = [objective(g.problem, q, u[None], [c.box]) if c.ok else np.inf for u, c in zip(grid, certs, strict=True)]
        assert r.ok and r.tier == GRID and r.deadline and np.isclose(r.objective, min(objs))
        x0 = rng.uniform(q.meas.lower, q.meas.upper, (50, 2))
        x1 = NET.step(x0, np.tile(r.u, (50, 1))) + rng.uniform(-EPS_X, EPS_X, (50, 2))
        assert np.all((x1 >= r.box.lower) & (x1 <= r.box.upper))
