"""The theorem's policy for a recurrent set C, written with the certificate alone (no MILP): the reference the guard's
"C's witness" tier implements, and what the tests and benchmarks roll out.

Each step, from the measured set Y = [y -+ eps_y] cap X cap prior (``MeasuredSet``; the prior is the last
certified B_1):

1. a nominal control u (optional) is applied when its certified box B_1 lies in X, off every obstacle and in C (a
   plan of one step that ends in C: the tail is then empty);
2. else, while a tail is held, its next control, with the tail re-certified from Y (every box safe, the last in C);
   (periodic dims: the measured box wraps instead of being cut by X, ``MeasuredSet``, and each certified step cuts
   a box at the seam into parts, ``certificate``'s periodic chain);
3. else (the state is in C), the witness of a cell of C that meets Y (``InvariantSet.witnesses_for``), certified
   from Y; its tail is kept.

Every plan is certified by ``certificate.certify_chain`` (the project's float64 certificate, through
``invariant_certify.Checker``) against the obstacles, and its last box separated from every box of X \\ C
(``complement_boxes``, the certificate's terminal boxes) by more than the margin.  By
the theorem (``invariant``) step 3 always finds a certified witness and step 2 never fails, under (A1)-(A6).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..boxes import Box
from ..measurement import MeasuredSet
from .increments import cached_table
from .invariant_certify import Checker

__all__ = ["WitnessPolicy", "PolicyStep"]


@dataclass
class PolicyStep:
    u: np.ndarray | None      # the control to apply (None: nothing certified)
    source: str               # "nominal", "tail", "witness" or "none"
    box: Box | None           # the certified B_1 (holds the true next state)
    tail: int                 # controls left in the tail after this one


class WitnessPolicy:
    """The theorem's policy (module docstring) for the set C on these inputs; ``margin`` is the certificate's
    (default: C's separation / 200, the guard's certificate margin m_s / 100 when s = 2 m_s)."""

    def __init__(self, C, model, state_box: Box, control_box: Box, eps_x, eps_u, obstacles=(), margin=None):
        self.C, self.model, self.X, self.U = C, model, state_box, control_box
        self.margin = C.separation / 200 if margin is None else float(margin)
        self.table = cached_table(model, state_box, control_box, np.asarray(eps_u, float), C.controls)
        # the plan's last box in C: X minus C as terminal boxes; periodic dims wrap (``certificate``)
        self.check = Checker(model, state_box, control_box, eps_x, eps_u, list(obstacles), self.margin, self.table,
                             terminal=C.complement_boxes(), periodic=C.periodic)
        self.reset()

    def reset(self) -> None:
        self.tail: list[np.ndarray] = []
        self.prior: Box | None = None

    def certify(self, lo, hi, controls) -> Box | None:
        """B_1 when the chain of ``controls`` from [lo, hi] is certified (boxes safe, the last in C), else None."""
        certs = self.check.chain(lo, hi, controls)
        return certs[0].box if len(certs) == len(controls) and certs[-1].ok else None

    def step(self, y, eps_y, u_nominal=None) -> PolicyStep:
        meas = MeasuredSet(y, eps_y, self.X, self.prior, where="WitnessPolicy", periodic=self.C.periodic)
        lo, hi = meas.lower, meas.upper
        if lo is None:
            self.reset()
            return PolicyStep(None, "none", None, 0)
        if u_nominal is not None:
            u = self.U.clip_point(np.asarray(u_nominal, float))
            b1 = self.certify(lo, hi, [u])
            if b1 is not None:
                return self._apply(u, [], b1, "nominal")
        if self.tail:
            b1 = self.certify(lo, hi, self.tail)
            if b1 is not None:
                return self._apply(self.tail[0], self.tail[1:], b1, "tail")
        for w in self.C.witnesses_for(lo, hi):
            b1 = self.certify(lo, hi, w)
            if b1 is not None:
                return self._apply(w[0], list(w[1:]), b1, "witness")
        self.reset()
        return PolicyStep(None, "none", None, 0)

    def _apply(self, u, tail, b1, source) -> PolicyStep:
        self.tail, self.prior = [np.asarray(t, float) for t in tail], b1
        return PolicyStep(np.asarray(u, float), source, b1, len(self.tail))

