"""The polytope set's policy (``polytope``'s theorem), written with the certificate alone: a safety filter.

Each step, from the measurement y and the measured set Y = [y -+ eps_y] cap X cap prior (``MeasuredSet``; the prior is
the last certified box):

1. a nominal control is applied when the certificate passes it (its box in X, off every obstacle) and its box lies
   in P by more than the margin;
2. else the witness u(y) = u0 + K (y - x0), through the same two checks: by the theorem it passes whenever y is in
   P's domain D and (A1)-(A4) hold;
3. else nothing is certified: ``source`` "none" and ``reason`` says which assumption or check failed (a measured
   centre outside D means the state left P or a bound was broken).

Every applied control is re-checked by ``certificate.certify_box`` (float64, rounded outward); P-containment by
``PolytopeSet.box_slack`` (rounded down).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..boxes import Box
from ..measurement import MeasuredSet
from .certificate import certify_box
from .problem import GuardProblem

__all__ = ["PolytopePolicy", "PolytopeStep"]


@dataclass
class PolytopeStep:
    u: np.ndarray | None      # the control to apply (None: nothing certified)
    source: str               # "nominal", "witness" or "none"
    box: Box | None           # the certified next-state box (holds the true next state)
    reason: str = ""


class PolytopePolicy:
    """The filter for ``P`` on the inputs it was proven for (``check_matches``); ``margin``: the slack demanded of
    every face and of the certificate (default P.separation / 200, as the cell sets' witness policy)."""

    def __init__(self, P, model, state_box: Box, control_box: Box, eps_x, eps_u, eps_y=None, obstacles=(),
                 margin=None):
        P.check_matches("PolytopePolicy", model, state_box, control_box, eps_x, eps_u, eps_y, list(obstacles))
        self.P = P
        self.margin = P.separation / 200 if margin is None else float(margin)
        self.problem = GuardProblem.build(model, state_box, control_box, eps_x, eps_u, list(obstacles), margin=0.0,
                                          cert_margin=self.margin, where="PolytopePolicy")
        self.reset()

    def reset(self) -> None:
        self.prior: Box | None = None

    def _check(self, Y: MeasuredSet, u) -> tuple[Box | None, str]:
        cert = certify_box(self.problem, Y.lower, Y.upper, u)
        if not cert.ok:
            return None, cert.reason
        slack = self.P.box_slack(cert.box.lower, cert.box.upper)
        if not slack > self.margin:
            return None, f"the certified box leaves P (slack {slack:.3g} <= margin {self.margin:.3g})"
        return cert.box, ""

    def step(self, y, eps_y, u_nominal=None) -> PolytopeStep:
        Y = MeasuredSet(y, eps_y, self.P.state_box, self.prior, where="PolytopePolicy")
        if Y.empty:
            self.prior = None
            return PolytopeStep(None, "none", None, Y.reason)
        if u_nominal is not None:
            u = self.P.control_box.clip_point(np.asarray(u_nominal, float))
            box, _ = self._check(Y, u)
            if box is not None:
                self.prior = box
                return PolytopeStep(u, "nominal", box)
        if not self.P.in_domain(Y.y):
            self.prior = None
            return PolytopeStep(None, "none", None, "the measured centre is outside P's domain (the state left P, "
                                                    "or eps_y / eps_x / eps_u was exceeded)")
        u = self.P.witness(Y.y)
        box, why = self._check(Y, u)
        self.prior = box
        if box is None:
            return PolytopeStep(None, "none", None, f"the witness failed the certificate: {why}")
        return PolytopeStep(u, "witness", box)
