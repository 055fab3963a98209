"""An invariant set's grid controls, scored: the one-step plans that end in C, best objective first.

A k-step set C (``InvariantSet``) was searched on a grid of controls, and a net that passes the state through (the
car's) has tight certified boxes exactly there (``increments``).  This rung certifies the one-step plan of each grid
control from the step's input set -- B_1 inside X, off every obstacle and, as a plan's last box, inside C
(``certificate``) -- and proposes the certified ones by the step's objective (``tier.objective``: toward the
reference, or toward the nominal control), best first.  A plan of one step that ends in C is a plan of the k-step
theorem (README, "Safe for good"), so the next step has C's witnesses again.  No solver: a certificate per grid
control, so it runs after the deadline too (``cheap``), and where the MILP of a large net cannot answer in time
(the hand-built car net's 191 neurons) the step still moves toward its reference instead of only along a witness.
It is not eq. (mip)'s optimum over U: the exact rungs, when they answer in time, come first; when the deadline cut
them short with a solver's incumbent, this rung's best is weighed against it (``competes``) and the lower objective
is applied.
"""
from __future__ import annotations

import numpy as np

from ..certificate import certify_plan
from ..problem import GuardProblem
from ..tier import Candidate, Query, Tier, objective

__all__ = ["GridTier", "GRID", "grid_controls", "POINTS"]

GRID = "grid controls"
#: the grid of U the rung adds to the set's own controls: this many points a control dimension (ends included), while
#: the grid has at most ``MAX_GRID`` points
POINTS, MAX_GRID = 5, 125


def grid_controls(set_controls, U) -> np.ndarray:
    """The set's grid controls (their boxes are the table's, where a net passes the state through), then the points of
    a ``POINTS``-per-dimension grid of U not among them (a finer choice of steering and speed; none past
    ``MAX_GRID``)."""
    own = np.atleast_2d(np.asarray(set_controls, dtype=np.float64))
    n_u = U.dim
    if POINTS ** n_u > MAX_GRID:
        return own
    axes = [np.linspace(U.lower[j], U.upper[j], POINTS) for j in range(n_u)]
    more = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, n_u)
    new = ~np.any(np.all(np.isclose(more[:, None], own[None]), axis=2), axis=1)
    return np.vstack([own, more[new]])


class GridTier(Tier):
    """``controls``: (m, n_u), the set's grid (``InvariantSet.controls``)."""

    name, cheap, horizon, competes = GRID, True, 1, True

    def __init__(self, controls):
        self.controls = np.atleast_2d(np.asarray(controls, dtype=np.float64))
        self.certificates = len(self.controls)   # one a control: the deadline keeps their time back

    def try_step(self, problem: GuardProblem, q: Query):
        scored = []
        for i, u in enumerate(self.controls):
            cert = certify_plan(problem, q.meas, u[None])[0]
            if cert.ok:
                scored.append((objective(problem, q, u[None], [cert.box]), i))
        for _, i in sorted(scored):
            yield Candidate(controls=self.controls[i][None], message="an invariant set's grid control, one step into C")
