"""An invariant set's grid controls, scored: the one-step plans that end in C, best objective first.

A k-step set C (``InvariantSet``) was searched on a grid of controls, and a net that passes the state through (the
car's) has tight certified boxes exactly there (``increments``).  This rung certifies the one-step plan of each grid
control from the step's input set -- B_1 inside X, off every obstacle and, as a plan's last box, inside C
(``certificate``) -- and proposes the certified ones by the step's objective (``tier.objective``: toward the
reference, or toward the nominal control), best first.  A plan of one step that ends in C is a plan of the k-step
theorem (README, "Safe for good"), so the next step has C's witnesses again.  No solver, so it runs after the
deadline too (``cheap``), and where the MILP of a large net cannot answer in time (the hand-built car net's 191
neurons) the step still moves toward its reference instead of only along a witness.

Few certificates: each control's objective has a lower bound that costs one batched forward pass
(``lower_bounds``), so the controls are certified in the order of their bounds and the search stops once the next
bound exceeds the best certified objective -- the same answer as certifying every control (tests/test_grid_tier.py),
with a certificate or a few instead of one a control.  Past the step's deadline it stops after one certificate
and proposes the best it has.  Without an invariant set (a horizon-1 guard) the same rung scores the grid of U
alone: one safe step, no promise for the next.  It is not eq. (mip)'s optimum over U: the exact rungs, when
they answer in time, come first; when the deadline cut them short with a solver's incumbent, this rung's best is
weighed against it (``competes``) and the lower objective is applied.
"""
from __future__ import annotations

import time
from collections import deque

import numpy as np

from ...periodic import near, wrap_point
from ..certificate import certify_plan
from ..problem import GuardProblem
from ..tier import Candidate, Query, Tier, objective

__all__ = ["GridTier", "GRID", "grid_controls", "lower_bounds", "POINTS"]

GRID = "grid controls"
#: the grid of U the rung adds to the set's own controls: this many points a control dimension (ends included), while
#: the grid has at most ``MAX_GRID`` points
POINTS, MAX_GRID = 5, 125
#: the deadline keeps back the time of the most certificates one of the last ``RECENT`` steps needed
RECENT = 32
_TOL = 1e-9   # relative: a bound computed in float64 without outward rounding may exceed the exact one by rounding


def grid_controls(set_controls, U) -> np.ndarray:
    """The set's grid controls (their boxes are the table's, where a net passes the state through), then the points of
    a ``POINTS``-per-dimension grid of U not among them (a finer choice of steering and speed; none past
    ``MAX_GRID``)."""
    n_u = U.dim
    own = np.asarray(set_controls, dtype=np.float64).reshape(-1, n_u)
    if POINTS ** n_u > MAX_GRID:
        return own
    axes = [np.linspace(U.lower[j], U.upper[j], POINTS) for j in range(n_u)]
    more = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, n_u)
    new = ~np.any(np.all(np.isclose(more[:, None], own[None]), axis=2), axis=1)
    return np.vstack([own, more[new]])


def _sample_points(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Points of the box [lo, hi]: its centre and corners (up to 4 dims), else its centre and the middles of its
    faces."""
    n, c = lo.size, 0.5 * (lo + hi)
    if n <= 4:
        pick = np.array(np.meshgrid(*[(0, 1)] * n, indexing="ij")).reshape(n, -1).T.astype(bool)
        return np.vstack([c, np.where(pick, hi, lo)])
    faces = np.repeat(c[None], 2 * n, axis=0)
    faces[np.arange(n), np.arange(n)] = lo
    faces[n + np.arange(n), np.arange(n)] = hi
    return np.vstack([c, faces])


def lower_bounds(problem: GuardProblem, q: Query, controls: np.ndarray) -> np.ndarray:
    """(m,): for each control, a number no larger than ``objective`` on its certified one-step box.

    The certified box B_1 holds f~(x, u) + w for every x of the input set and every |w_d| <= eps_x,d (eq.
    mip_actual_reachable), so its worst-case distance to the reference in dim d is at least |f~(x, u)_d - r_d| +
    eps_x,d for each sampled x (``_sample_points``); in a periodic dim a copy of f~(x, u) lies in the normalized box,
    and ``objective`` measures round the circle, so the circular distance counts (at most half the period).
    Filtering: the objective does not depend on the box, so it is its own bound."""
    if q.u_nom is not None:
        return np.abs(controls - q.u_nom) @ problem.u_weights
    X = problem.state_box
    # wrapped into X's range: where the net is evaluated (``certificate._periodic_chain`` cuts at the seam)
    pts = wrap_point(_sample_points(q.meas.lower, q.meas.upper), X, problem.periodic)
    m, k = len(controls), len(pts)
    f = problem.model.step(np.tile(pts, (m, 1)), np.repeat(controls, k, axis=0)).reshape(m, k, -1)
    d = np.abs(f - q.x_refs[0])
    for j in problem.periodic:
        d[..., j] = np.abs(near(f[..., j], q.x_refs[0][j], X.width[j]) - q.x_refs[0][j])
    d = d.max(axis=1) + problem.eps_x
    for j in problem.periodic:   # no point of a circle is farther than half its period
        d[:, j] = np.minimum(d[:, j], 0.5 * X.width[j])
    lb = d @ problem.weights
    return lb - _TOL * (1.0 + np.abs(lb))


class GridTier(Tier):
    """``controls``: (m, n_u), the set's grid (``InvariantSet.controls``) and more (``grid_controls``); ``in_set``
    False: a guard without a set (one safe step, no promise for the next)."""

    name, cheap, horizon, competes = GRID, True, 1, True

    def __init__(self, controls, in_set: bool = True):
        self.controls = np.atleast_2d(np.asarray(controls, dtype=np.float64))
        self.message = ("an invariant set's grid control, one step into C" if in_set else
                        "a grid control of U, one certified step (no invariant set)")
        self._used = deque([len(self.controls)], maxlen=RECENT)   # certificates per step (the first: every control)

    @property
    def certificates(self) -> int:
        """The certificates the deadline keeps back for this rung: the most one of the recent steps needed."""
        return max(self._used)

    def try_step(self, problem: GuardProblem, q: Query):
        if not len(self.controls):
            return
        lb = lower_bounds(problem, q, self.controls)
        order, best, passed, n = np.argsort(lb, kind="stable"), np.inf, [], 0
        end = None if q.clock.deadline is None else q.clock.t0 + q.clock.deadline
        for i in order:
            if lb[i] > best:   # every later control's objective is at least its bound: none beats the best
                break
            if n and end is not None and time.perf_counter() >= end:
                q.clock.cut = True   # past the step's deadline: one certificate, then the best found so far
                break
            n += 1
            cert = certify_plan(problem, q.meas, self.controls[i][None])[0]
            if cert.ok:
                obj = objective(problem, q, self.controls[i][None], [cert.box])
                passed.append((obj, int(i)))
                best = min(best, obj)
        self._used.append(n)
        for _, i in sorted(passed):   # the runner certifies again (the same certificate: the first passes)
            yield Candidate(controls=self.controls[i][None], message=self.message)
