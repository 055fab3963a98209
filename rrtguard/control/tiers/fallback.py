"""The ladder's certified fallbacks: no solver, certificate-sized work, so they run even after the deadline.

* ``ShiftedTailTier``: the hint as given -- in the closed loop the last applied plan without its first control,
  u_{k+1} .. u_{k+N-1} -- re-certified from this step's input set (the measured box cap X cap the prior, the last
  certified box B_1).  It passes whenever interval propagation is monotone in its input box: the new input set
  lies inside B_1, so each new box lies inside the old plan's B_2 .. B_N, which passed (README, "Recursive
  feasibility"): a certified continuation for N - 1 steps after any solved step.
* ``WitnessTier``: an invariant set's witness controls (``InvariantSet``) of the cells that meet the input set,
  the cell holding its centre first, each certified from the input set.  The witness of the cell that holds the
  true state was certified from every measured box that state allows (the cell grown by 2 eps_y, cut by X), so
  one of them passes whenever the state is in C and the bounds hold (README, "Safe for good").
* ``PolytopeWitnessTier``: a safe polytope's linear witness at the measured centre (``polytope``).
"""
from __future__ import annotations

import numpy as np

from ..problem import GuardProblem
from ..tier import Candidate, Query, Tier

__all__ = ["ShiftedTailTier", "WitnessTier", "PolytopeWitnessTier", "TAIL", "WITNESS", "POLYTOPE_WITNESS"]

TAIL = "shifted tail"
WITNESS = "invariant witness"
POLYTOPE_WITNESS = "polytope witness"


class ShiftedTailTier(Tier):
    name, cheap = TAIL, True

    def __init__(self, horizon: int):
        self.horizon = horizon

    def try_step(self, problem: GuardProblem, q: Query):
        if q.tail is not None and len(q.tail):
            yield Candidate(controls=q.tail, scored=False, message="the last plan's shifted tail, re-certified")


class WitnessTier(Tier):
    """``invariant``: an ``InvariantSet`` (its ``witnesses_for(lo, hi)``, or its mask, edges and witness table)."""

    name, cheap, horizon = WITNESS, True, 1

    def __init__(self, invariant, max_cells: int = 64):
        self.C, self.max_cells = invariant, max_cells

    def _witnesses(self, lo, hi) -> list:
        C = self.C
        if hasattr(C, "witnesses_for"):
            return list(C.witnesses_for(lo, hi))[:self.max_cells]
        # the cells of C meeting [lo, hi] (closed), nearest to the centre first
        ranges, c = [], (lo + hi) / 2
        for d, e in enumerate(C.edges):
            a = int(np.clip(np.searchsorted(e, lo[d], side="right") - 1, 0, e.size - 2))
            b = int(np.clip(np.searchsorted(e, hi[d], side="left") - 1, 0, e.size - 2))
            ranges.append(np.arange(a, b + 1))
        grid = np.stack(np.meshgrid(*ranges, indexing="ij"), -1).reshape(-1, len(ranges))
        keep = C.mask[tuple(grid.T)]
        grid = grid[keep]
        if not grid.size:
            return []
        mid = np.stack([(C.edges[d][grid[:, d]] + C.edges[d][grid[:, d] + 1]) / 2 for d in range(len(ranges))], 1)
        grid = grid[np.argsort(np.abs(mid - c).sum(axis=1), kind="stable")][:self.max_cells]
        flat = np.ravel_multi_index(tuple(grid.T), C.mask.shape)
        w = C.witness[flat]
        rows = dict.fromkeys(tuple(r) for r in w[np.all(np.isfinite(w), axis=1)])   # nearest first, each once
        return [np.array(r)[None] for r in rows]

    def try_step(self, problem: GuardProblem, q: Query):
        for w in self._witnesses(q.meas.lower, q.meas.upper):
            yield Candidate(controls=np.atleast_2d(w), scored=True, message="an invariant set's witness control")


class PolytopeWitnessTier(Tier):
    """A safe polytope's witness (``PolytopeSet``): u(y) = u0 + K (y - x0) at the measured centre, certified from
    the input set.  It was proven for every measured box of every state of P (``polytope``), so it passes whenever
    the state is in P and the bounds hold; a centre outside P's domain yields nothing (the state left P)."""

    name, cheap, horizon = POLYTOPE_WITNESS, True, 1

    def __init__(self, polytope):
        self.P = polytope

    def try_step(self, problem: GuardProblem, q: Query):
        if self.P.in_domain(q.meas.y):
            yield Candidate(controls=np.atleast_2d(self.P.witness(q.meas.y)), scored=True,
                            message="the safe polytope's witness control")
