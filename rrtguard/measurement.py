"""The guard's input set: the measured box intersected with X and, optionally, a prior box (eq. mip_input_x).

``MeasuredSet(y, eps_y, state_box, prior=None)`` is the one place this set is formed; the guard (``solve``,
``filter``, ``recertify``), the certificate, the Gymnasium wrapper and the closed loop's re-check all use it,
so the loop's independent re-check starts from exactly the box the guard used.

    box = [max(x_lo, y - eps_y), min(x_hi, y + eps_y)] cap prior    (each bound rounded outward by one ulp)

The prior is a box known to hold the true state (the last step's certified box B_1): under the paper's
bounds (eqs. y_bound, bound_cube) both sets hold the true state, so their intersection does too.

Empty intersections -- one behaviour: ``box`` is None and ``reason`` says which set was missed (X, or the
prior: ``missed_prior``, a model breach).  An empty set means an assumption failed (the state left X, or a
bound eps_x / eps_u / eps_y was violated since the prior was certified); nothing is certified from it and
nothing falls back silently to the measurement alone: the guard reports status "infeasible" (``solve`` /
``filter``) or "uncertified" (``recertify``) with that reason.  Plain numpy.

Periodic dims (``periodic``, a heading; ``rrtguard.periodic``): there X's range is one period, not a wall, so the
measured box is not cut by it; the prior is intersected in through its copy nearest the measured box, and the
set is normalized (its lower end in [x_lo, x_hi), possibly running past x_hi).
"""
from __future__ import annotations

import numpy as np

from .boxes import Box, as_vector
from .periodic import nearest_copy, normalize

__all__ = ["MeasuredSet"]


class MeasuredSet:
    """The validated measurement (y, eps_y) with its box inside X (and the prior); see the module docstring.

    Bad input (wrong length, NaN, negative eps_y, a prior that is not a Box of X's dimension) raises a
    ValueError starting with ``where``."""

    __slots__ = ("y", "eps_y", "state_box", "prior", "lower", "upper", "reason", "missed_prior", "periodic")

    def __init__(self, y, eps_y, state_box: Box, prior: Box | None = None, where: str = "measurement",
                 periodic=()):
        n = state_box.dim
        self.y = as_vector(y, f"{where}: y (measurement)", n)
        self.eps_y = as_vector(eps_y, f"{where}: eps_y", n, nonneg=True)
        if prior is not None and not isinstance(prior, Box):
            raise ValueError(f"{where}: prior must be a Box (a box known to hold the state) or None, "
                             f"got {type(prior).__name__}")
        if prior is not None and prior.dim != n:
            raise ValueError(f"{where}: prior has {prior.dim} dimensions, the state has {n}")
        self.state_box, self.prior, self.periodic = state_box, prior, tuple(periodic)
        X, per = state_box, self.periodic
        lo, hi = np.nextafter(self.y - self.eps_y, -np.inf), np.nextafter(self.y + self.eps_y, np.inf)
        wall = np.array([d not in per for d in range(n)], bool)
        lo, hi = np.where(wall, np.maximum(X.lower, lo), lo), np.where(wall, np.minimum(X.upper, hi), hi)
        p_lo, p_hi = (None, None) if prior is None else (prior.lower, prior.upper)
        if per:
            lo, hi = normalize(lo, hi, X, per)
            if prior is not None:   # the prior's copy that can meet the measured box (``periodic.nearest_copy``)
                p_lo, p_hi = nearest_copy(lo, hi, p_lo, p_hi, X, per)
        self.reason, self.missed_prior = "", False
        if np.any(lo > hi):
            j = int(np.argmax(lo > hi))
            self.reason = (f"the measured box [y - eps_y, y + eps_y] misses X in dimension {j} "
                           f"(y[{j}] = {self.y[j]}, eps_y[{j}] = {self.eps_y[j]})")
        elif prior is not None:
            lo, hi = np.maximum(lo, p_lo), np.minimum(hi, p_hi)
            if np.any(lo > hi):
                j = int(np.argmax(lo > hi))
                self.missed_prior = True   # a model breach: the prior was certified to hold this state
                self.reason = (f"the measured box misses the prior box in dimension {j} (a bound eps_x, eps_u or "
                               f"eps_y was violated since the prior was certified)")
            elif per:
                lo, hi = normalize(lo, hi, X, per)
        self.lower, self.upper = (None, None) if self.reason else (lo, hi)

    @property
    def empty(self) -> bool:
        return self.lower is None

    @property
    def box(self) -> Box | None:
        """The input set as a Box (None when it is empty; see ``reason``)."""
        return None if self.lower is None else Box(self.lower, self.upper, name="measured box")

    def __repr__(self) -> str:
        inside = self.reason if self.empty else f"[{self.lower.tolist()}, {self.upper.tolist()}]"
        return f"MeasuredSet({inside})"
