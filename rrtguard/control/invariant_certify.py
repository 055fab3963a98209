"""The project's float64 certificate as the invariant-set code calls it, in one place.

``Checker`` holds a ``GuardProblem`` of the set's inputs (the obstacles as given, the separation the set demands as
the certificate's margin) and calls ``certificate.certify_box`` / ``certify_chain`` on it, so the set's re-checks,
the theorem's policy and the tests always run the project's own certificate.
"""
from __future__ import annotations

import numpy as np

from ..boxes import Box
from .certificate import certify_box, certify_chain
from .problem import GuardProblem, stack_obstacles

__all__ = ["Checker", "solver_margin", "stack_obstacles"]


class Checker:
    """``certify_box`` / ``certify_chain`` on fixed inputs: the model, X, U, eps_x, eps_u, the obstacles (boxes, or
    stacked (lo, hi) arrays) and the separation the certificate demands (``margin``); ``increments``: a set's
    ``IncrementTable`` (or None), which the certificate uses at the set's controls; ``terminal``: boxes a chain's
    last box must miss (X minus C); ``periodic``: the state dims that wrap (the certificate's periodic chain)."""

    def __init__(self, model, state_box: Box, control_box: Box, eps_x, eps_u, obstacles, margin: float,
                 increments=None, terminal=(), periodic=()):
        if isinstance(obstacles, tuple) and len(obstacles) == 2 and isinstance(obstacles[0], np.ndarray):
            boxes = [Box(a, b) for a, b in zip(*obstacles, strict=True)]
        else:
            boxes = list(obstacles)
        self.margin = float(margin)
        self.problem = GuardProblem.build(model, state_box, control_box, eps_x, eps_u, boxes, margin=0.0,
                                          cert_margin=self.margin, increments=increments, terminal=terminal,
                                          periodic=periodic, where="InvariantSet")

    def box(self, lo, hi, u):
        """The certificate of the next box from the state box [lo, hi] at control u."""
        return certify_box(self.problem, lo, hi, u)

    def chain(self, lo, hi, controls, symbolic: bool = True) -> list:
        """The certificates of the chain from [lo, hi] under ``controls`` (stops at the first failure)."""
        return certify_chain(self.problem, lo, hi, np.atleast_2d(np.asarray(controls, float)), symbolic)


def solver_margin(model, state_box: Box, control_box: Box, eps_x, eps_u) -> float:
    """The guard's default solver margin m_s for these inputs (the set's separation defaults to 2 m_s)."""
    return GuardProblem.build(model, state_box, control_box, eps_x, eps_u).solver_margin
