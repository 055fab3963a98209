"""A small LP-based branch and bound on one HiGHS LP, its bounds changed in place (``solver.MilpBackend``).

The guard's MILPs have few free binaries (the unstable neurons, the control clip, the obstacle faces) and
tens to hundreds of rows.  HiGHS's MIP solver spends most of its time on those in root-node machinery
(probing, clique tables, cut rounds: ~20 ms for a 7-binary car step whose LP relaxation takes ~2 ms).  Here
the relaxation is passed once per step and every node only changes the free binaries' column bounds in
place (``changeColsBounds``), so HiGHS's dual simplex starts from the last basis (a node costs a few
pivots).

Search: best-first on the node's LP value (ties: deepest first), branching on the most fractional binary.
More than ``MAX_FREE`` free binaries, or more than ``MAX_NODES`` nodes: HiGHS's MIP solves it instead.
A node is pruned when its LP value is >= incumbent - gap with gap = ``REL_GAP`` max(1, |incumbent|): the
returned point is optimal up to that gap (HiGHS's own MIP runs use a zero relative and 1e-10 absolute
gap; the two agree to 1e-9 relative on the tests' random nets).  A binary counts as integral within
``solver.TOL`` (HiGHS's ``mip_feasibility_tolerance``).

What it does not trust itself with: an "infeasible" verdict (every node's LP infeasible) and any LP status
other than optimal / infeasible are handed to the full HiGHS MIP backend (``highs_backend``, with its own
infeasible re-check), so a wrong LP infeasibility claim can at worst cost time.  Every optimal point is
re-checked by the float64 certificate as always.
"""
from __future__ import annotations

import heapq
import time

import numpy as np

from .highs_backend import HighsBackend, _new_highs, highs_options
from .milp import drop_entries
from .solver import SolveOutcome

__all__ = ["BnbBackend", "REL_GAP"]

REL_GAP = 1e-9
# Without HiGHS's propagation and cuts the plain search needs many nodes once the big-M relaxation is weak
# (the full horizon-5 car MILP, ~30 binaries: seconds); HiGHS's MIP takes over beyond these.
MAX_FREE = 16
MAX_NODES = 100


class BnbBackend:
    """``solve(milp, hint=None)``: the optimum by best-first branch and bound (``hint`` is ignored)."""

    def __init__(self, time_limit: float | None, tol: float, max_nodes: int = MAX_NODES, max_free: int = MAX_FREE):
        import highspy

        self._hp = highspy
        self.h = _new_highs(highspy)
        self.h.setOptionValue("output_flag", False)
        for k, v in highs_options(None, tol).items():
            if not k.startswith("mip_"):
                self.h.setOptionValue(k, v)
        self.h.setOptionValue("presolve", "off")  # a hot-started dual simplex per node needs the same LP
        self.tol, self.time_limit, self.max_nodes, self.max_free = tol, time_limit, max_nodes, max_free
        self.mip = HighsBackend(time_limit, tol)  # the fallback (and the infeasible verdict)
        self.nodes = 0                             # nodes of the last solve (benchmarks)
        s = highspy.HighsModelStatus
        self._ok, self._inf = s.kOptimal, (s.kInfeasible, s.kUnboundedOrInfeasible)

    def _fallback(self, d, t0, why: str) -> SolveOutcome:
        out = self.mip.solve(d)
        out.solver_ms = (time.perf_counter() - t0) * 1e3
        if why and out.status != "optimal":
            out.message = f"{out.message} ({why}; then HiGHS's MIP)"
        return out

    def solve(self, d, hint=None) -> SolveOutcome:
        t0 = time.perf_counter()
        h, tol = self.h, self.tol
        d = drop_entries(d)
        free = np.flatnonzero(d.integer & (d.col_lo < d.col_hi)).astype(np.int32)
        self.nodes = 0
        if free.size > self.max_free:
            return self._fallback(d, t0, "")
        h.clearModel()
        st = h.passModel(int(d.n_col), int(d.n_row), int(d.values.size), 2, 1, 0.0, d.c, d.col_lo, d.col_hi,
                         d.row_lo, d.row_hi, d.indptr[:-1].astype(np.int32), d.indices.astype(np.int32), d.values,
                         np.zeros(d.n_col, np.int32))
        if st == self._hp.HighsStatus.kError:
            return SolveOutcome("error", message="HiGHS rejected the model")
        best, best_z = np.inf, None
        heap = [(-np.inf, 0, d.col_lo[free].copy(), d.col_hi[free].copy())]
        count = 0
        while heap:
            bound, _, blo, bhi = heapq.heappop(heap)
            if bound >= best - REL_GAP * max(1.0, abs(best)):
                break  # best-first: every open node is at least as bad
            if self.time_limit is not None and time.perf_counter() - t0 > self.time_limit:
                return SolveOutcome("timeout", solver_ms=(time.perf_counter() - t0) * 1e3,
                                    message=f"branch and bound: time limit {self.time_limit:g} s reached")
            if self.nodes >= self.max_nodes:
                return self._fallback(d, t0, "branch and bound: node limit")
            self.nodes += 1
            if free.size:
                h.changeColsBounds(free.size, free, blo, bhi)
            h.run()
            ms = h.getModelStatus()
            if ms in self._inf:
                continue
            if ms != self._ok:
                return self._fallback(d, t0, f"branch and bound: LP status {h.modelStatusToString(ms)}")
            obj = h.getObjectiveValue()
            if obj >= best - REL_GAP * max(1.0, abs(best)):
                continue
            z = np.array(h.getSolution().col_value)
            zf = z[free]
            frac = np.abs(zf - np.round(zf))
            if not free.size or frac.max() <= tol:
                best, best_z = obj, z
                continue
            j = int(np.argmax(frac))
            for side in ((0.0, 0.0), (1.0, 1.0)):
                lo, hi = blo.copy(), bhi.copy()
                lo[j], hi[j] = side
                count += 1
                heapq.heappush(heap, (obj, -count, lo, hi))
        if best_z is None:  # every node infeasible: HiGHS's MIP (with its re-check) decides
            return self._fallback(d, t0, "")
        return SolveOutcome("optimal", best_z, best, (time.perf_counter() - t0) * 1e3)
