"""What every MILP backend shares: the outcome type, the tolerances, and the protocol a backend implements.

A backend (``highs_backend.HighsBackend``, ``cvxpy_backend.CvxpyBackend``; a Gurobi or SCIP one would be one
more file) takes a solver-neutral ``milp.MilpData`` and returns a ``SolveOutcome``:

    backend.solve(milp, hint=None) -> SolveOutcome

``hint``: an optional partial assignment ``(columns, values)`` the solver may use as a starting point (a MIP
start); it never changes which optimum is returned, only how fast it is found, and a backend is free to
ignore it.  Every returned point is re-checked by the float64 certificate (``certificate``), so the
tolerances below only have to be tight enough for the certificate's margin argument to hold.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

__all__ = ["SolveOutcome", "MilpBackend", "TOL", "MIP_ABS_GAP"]

TOL = 1e-9           # primal / dual / integrality feasibility tolerance (certificate margin argument)
MIP_ABS_GAP = 1e-10  # with a zero relative gap: the proven optimum, not a near-optimal point


class SolveOutcome:
    """status: "optimal", "infeasible", "timeout" (the time limit hit; never a control) or "error" (a backend may add
    its own); z: the column values when optimal."""

    __slots__ = ("status", "z", "objective", "solver_ms", "message")

    def __init__(self, status, z=None, objective=None, solver_ms=0.0, message=""):
        self.status, self.z, self.objective, self.solver_ms, self.message = status, z, objective, solver_ms, message


class MilpBackend(Protocol):
    def solve(self, milp, hint: tuple[np.ndarray, np.ndarray] | None = None) -> SolveOutcome: ...
