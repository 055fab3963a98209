"""Solve a ``MilpData`` with highspy directly: one Highs object, a fresh model passed as arrays each step.

Passing the arrays costs microseconds; it avoids the per-step canonicalisation of a modelling layer.
Exact zeros are dropped (HiGHS rejects explicit zeros); the model is otherwise identical to the one
the cvxpy backend builds from the same ``MilpData``.  Implements ``solver.MilpBackend``: a ``hint`` is
passed as a MIP start (``setSolution``).
"""
from __future__ import annotations

import time

import numpy as np

from .milp import drop_entries
from .solver import MIP_ABS_GAP, SolveOutcome

__all__ = ["HighsBackend", "SolveOutcome", "highs_options", "SEARCHES"]


# Search settings only (never tolerances): they change how fast HiGHS proves the optimum, not which one.
# The feasibility-jump heuristic costs ~9 ms per call on these tiny MILPs and is always off.  With a
# handful of free binaries (the robot: the control clip only) HiGHS's defaults are fastest (~1.1 ms);
# with more, its heuristics, symmetry detection, restarts, node cuts and reliability branching cost more
# than they save (medians under load: shipped car 9.2 -> 4.7 ms, car-like 8-4 55 -> 22 ms).
# (mip_pool_soft_limit = 1 was faster still but, combined with the rest, made HiGHS 1.16 report a
# suboptimal point as optimal on one random 5-4 net found by the tests; it is not used.)
BASE_SEARCH = {"mip_heuristic_run_feasibility_jump": False, "mip_heuristic_effort": 0.05,
               "mip_heuristic_run_rins": True, "mip_heuristic_run_rens": True,
               "mip_heuristic_run_root_reduced_cost": True, "mip_allow_cut_separation_at_nodes": True,
               "mip_detect_symmetry": True, "mip_pscost_minreliable": 8, "mip_allow_restart": True,
               "presolve": "choose"}
LEAN_SEARCH = {"mip_heuristic_run_feasibility_jump": False, "mip_heuristic_effort": 0.0,
               "mip_heuristic_run_rins": False, "mip_heuristic_run_rens": False,
               "mip_heuristic_run_root_reduced_cost": False, "mip_allow_cut_separation_at_nodes": False,
               "mip_detect_symmetry": False, "mip_pscost_minreliable": 0,
               # mip_allow_restart = False made HiGHS 1.16 return a suboptimal point as optimal (objective
               # 3.5952 vs 3.5892 on test_random_nets_sound_and_exact, seed 526, hidden (6, 5)): keep restarts
               "mip_allow_restart": True, "presolve": "off"}
SMALL_MAX_BINARIES = 6
# HiGHS 1.16's MIP presolve (its aggregator and probing reductions, also in the presolve of a restart) cuts
# off the optimum of about 1 in 100 of these MILPs while the run still reports "optimal": the returned point
# is feasible (so certified) but suboptimal, in the compact and the full layout alike (filter, random_problem
# seed 58848, hidden (4, 3): 0.908 instead of 0.738; the same model with presolve off, or brute force over
# its binaries, gives 0.738).  With presolve off no such case was seen in ~500 random models, at no cost in
# solve time on these MILPs: LEAN_SEARCH (more than SMALL_MAX_BINARIES free binaries) turns it off.  With a
# handful of binaries (the robot: the control clip only) presolve stays on: there it halves HiGHS's time
# (robot maze 4.7 -> 2.5 ms median per solve) and no such case was seen.  Either way an "infeasible" claim
# is re-checked once with the other presolve setting.


# Named search settings for benchmarks (``HighsBackend(search=...)``): "ours" picks by free binaries as
# above; "lean+presolve" is the lean search with presolve on ("choose"); "defaults" is HiGHS's own.
SEARCHES = {"ours": None, "lean+presolve": {**LEAN_SEARCH, "presolve": "choose"},
            "defaults": {**BASE_SEARCH, "mip_heuristic_run_feasibility_jump": True}}


def search_options(n_binaries: int) -> dict:
    return BASE_SEARCH if n_binaries <= SMALL_MAX_BINARIES else LEAN_SEARCH


def highs_options(time_limit: float | None, tol: float, n_binaries: int = 10**9) -> dict:
    """Tight tolerances (the certificate margin argument needs them), a zero relative gap (exact optimum)
    and the search settings for ``n_binaries`` free binaries."""
    opts = {"mip_feasibility_tolerance": tol, "primal_feasibility_tolerance": tol,
            "dual_feasibility_tolerance": tol, "mip_rel_gap": 0.0, "mip_abs_gap": MIP_ABS_GAP, "threads": 1,
            **search_options(n_binaries)}
    if time_limit is not None:
        opts["time_limit"] = float(time_limit)
    return opts


def _new_highs(highspy):
    """A Highs instance without the copyright banner HiGHS writes to fd 1 at its first construction
    (``output_flag`` is not yet set then, so only a redirect silences it)."""
    import os
    import sys

    sys.stdout.flush()
    saved, devnull = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    try:
        return highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


class HighsBackend:
    """``search``: a name in ``SEARCHES`` ("ours", the default, picks by the number of free binaries)."""

    def __init__(self, time_limit: float | None, tol: float, search: str = "ours"):
        import highspy

        if search not in SEARCHES:
            raise ValueError(f"HighsBackend: search must be one of {tuple(SEARCHES)}, got {search!r}")
        self.fixed_search = SEARCHES[search]
        self._hp = highspy
        self.time_limit = time_limit
        self.h = _new_highs(highspy)
        self.h.setOptionValue("output_flag", False)
        for k, v in highs_options(time_limit, tol).items():
            self.h.setOptionValue(k, v)
        self._search = LEAN_SEARCH
        self._ok = highspy.HighsModelStatus.kOptimal
        self._infeasible = (highspy.HighsModelStatus.kInfeasible,)
        self._maybe_inf = highspy.HighsModelStatus.kUnboundedOrInfeasible

    def solve(self, d, hint=None) -> SolveOutcome:
        hp = self._hp
        h = self.h
        d = drop_entries(d)
        indptr, indices, values = d.indptr, d.indices, d.values
        integrality = d.integer.astype(np.int32)
        args = (int(d.n_col), int(d.n_row), int(values.size), 2, 1, 0.0, d.c, d.col_lo, d.col_hi, d.row_lo,
                d.row_hi, indptr[:-1].astype(np.int32), indices.astype(np.int32), values)
        search = self.fixed_search or search_options(d.n_free_binaries())
        if search is not self._search:
            for k, v in search.items():
                h.setOptionValue(k, v)
            self._search = search
        h.clearModel()
        st = h.passModel(*args, integrality)
        if st == hp.HighsStatus.kError:
            return SolveOutcome("error", message="HiGHS rejected the model")
        if hint is not None:  # a MIP start: HiGHS completes and checks it, and ignores it if infeasible
            cols, vals = hint
            h.setSolution(int(np.size(cols)), np.asarray(cols, np.int32), np.asarray(vals, np.float64))
        t0 = time.perf_counter()
        h.run()
        ms = h.getModelStatus()
        if ms in self._infeasible or ms == self._maybe_inf:
            # HiGHS at tolerance 1e-9 can prove a feasible MILP infeasible (its propagation and conflicts
            # prune a valid region; tests/test_guard.py, paper regression; cf. ERGO-Code/HiGHS#3258). No
            # certificate checks that claim, so re-check it once on another search path (the other presolve
            # setting; a point it finds is certified like any other).
            h.setOptionValue("presolve", "on" if search["presolve"] == "off" else "off")
            h.clearSolver()
            h.run()
            ms = h.getModelStatus()
            h.setOptionValue("presolve", search["presolve"])
        solver_ms = (time.perf_counter() - t0) * 1e3
        if ms == self._ok:
            z = np.array(h.getSolution().col_value)
            return SolveOutcome("optimal", z, h.getObjectiveValue(), solver_ms)  # = info.objective_function_value
        if ms in self._infeasible or ms == self._maybe_inf:
            return SolveOutcome("infeasible", solver_ms=solver_ms, message="HiGHS: the MILP is infeasible "
                                "(no control keeps the certified box inside X and off every obstacle)")
        if ms == hp.HighsModelStatus.kTimeLimit:  # an incumbent, if any, is not proved optimal: not applied
            return SolveOutcome("timeout", solver_ms=solver_ms, message=f"HiGHS: time limit of "
                                f"{self.time_limit:g} s reached")
        return SolveOutcome("error", solver_ms=solver_ms, message=f"HiGHS: {h.modelStatusToString(ms)}")
