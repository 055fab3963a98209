"""The theorem's policy for a recurrent set C, written with the certificate alone (no MILP): the reference the guard's
"C's witness" tier implements, and what the tests and benchmarks roll out.

Each step, from the measured set Y = [y -+ eps_y] cap X cap prior (``MeasuredSet``; the prior is the last
certified B_1):

1. a nominal control u (optional) is applied when its certified box B_1 lies in X, off every obstacle and in C (a
   plan of one step that ends in C: the tail is then empty);
2. else, while a tail is held, its next control, with the tail re-certified from Y (every box safe, the last in C);
   (periodic dims: the measured box wraps instead of being cut by X, and each certified step cuts a box at the
   seam into parts that ``certify_box`` checks one by one);
3. else (the state is in C), the witness of a cell of C that meets Y (``InvariantSet.witnesses_for``), certified
   from Y; its tail is kept.

Every plan is certified by ``certificate.certify_chain`` (the project's float64 certificate, through
``invariant_certify.Checker``) against the
obstacles, and its last box separated from every box of X \\ C (``complement_boxes``) by more than the margin.  By
the theorem (``invariant``) step 3 always finds a certified witness and step 2 never fails, under (A1)-(A6).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..boxes import Box
from ..measurement import MeasuredSet
from .increments import cached_table
from .invariant_certify import Checker, stack_obstacles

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
        self.ex, self.eu = np.asarray(eps_x, float), np.asarray(eps_u, float)
        self.obs_lo, self.obs_hi = stack_obstacles(list(obstacles), state_box.dim)
        comp = C.complement_boxes()
        self.c_lo, self.c_hi = stack_obstacles(comp, state_box.dim)
        self.margin = C.separation / 200 if margin is None else float(margin)
        self.table = cached_table(model, state_box, control_box, self.eu, C.controls)
        self.check = Checker(model, state_box, control_box, eps_x, eps_u, (self.obs_lo, self.obs_hi), self.margin,
                             self.table)
        self._wide = None   # periodic dims: the certificate on X widened a period, obstacles repeated
        self.reset()

    def reset(self) -> None:
        self.tail: list[np.ndarray] = []
        self.prior: Box | None = None

    def certify(self, lo, hi, controls) -> Box | None:
        """B_1 when the chain of ``controls`` from [lo, hi] is certified (boxes safe, the last in C), else None."""
        if self.C.periodic:
            return self._certify_periodic(lo, hi, controls)
        certs = self.check.chain(lo, hi, controls)
        if len(certs) != len(controls) or not certs[-1].ok:
            return None
        return certs[0].box if self._ends_in_c(certs[-1].box.lower, certs[-1].box.upper) else None

    def _ends_in_c(self, lo, hi) -> bool:
        for c_lo, c_hi in self._copies(self.c_lo, self.c_hi):
            gap = np.max(np.maximum(c_lo - hi, lo - c_hi), axis=1) if c_lo.shape[0] else np.zeros(0)
            if not np.all(gap > self.margin):
                return False
        return True

    def _copies(self, lo, hi):
        """The boxes (N, n), and in periodic dims their copies one period below and above."""
        yield lo, hi
        for d in self.C.periodic:
            for k in (-1.0, 1.0):
                s = np.zeros(self.X.dim)
                s[d] = k * self.X.width[d]
                yield lo + s, hi + s

    def _certify_periodic(self, lo, hi, controls) -> Box | None:
        """The chain with periodic dims: each box (lower end in [x_lo, x_hi), possibly running past x_hi) is cut at
        the seam into parts inside X's range, each part certified by ``certify_box`` (X widened by a period in the
        periodic dims, obstacles repeated a period either way), and the images joined with the wrapped part's
        periodic outputs one period up (``invariant_image``'s semantics, with the project's certificate)."""
        X, per = self.X, self.C.periodic
        if self._wide is None:
            wide_lo, wide_hi = X.lower.copy(), X.upper.copy()
            for d in per:
                wide_lo[d], wide_hi[d] = X.lower[d] - X.width[d], X.upper[d] + X.width[d]
            o_lo = np.vstack([a for a, _ in self._copies(self.obs_lo, self.obs_hi)])
            o_hi = np.vstack([b for _, b in self._copies(self.obs_lo, self.obs_hi)])
            self._wide = Checker(self.model, Box(wide_lo, wide_hi), self.U, self.ex, self.eu, (o_lo, o_hi),
                                 self.margin, self.table)
        lo, hi = _normalize(np.asarray(lo, float), np.asarray(hi, float), X, per)
        first = None
        for u in np.atleast_2d(controls):
            parts = [(lo, hi, 0.0 * lo)]
            for d in per:   # cut at the seam, as ``invariant_image.Images.image``
                x0, x1, P = X.lower[d], X.upper[d], X.width[d]
                nxt = []
                for plo, phi, shift in parts:
                    m_lo, m_hi = plo.copy(), phi.copy()
                    m_lo[d], m_hi[d] = max(plo[d], x0), min(phi[d], x1)
                    nxt.append((m_lo, m_hi, shift))
                    if phi[d] > x1:
                        b_lo, b_hi, sh = plo.copy(), phi.copy(), shift.copy()
                        b_lo[d], b_hi[d] = x0, min(x1, np.nextafter(phi[d] - P, np.inf))
                        sh[d] += P
                        nxt.append((b_lo, b_hi, sh))
                    if plo[d] < x0:
                        b_lo, b_hi, sh = plo.copy(), phi.copy(), shift.copy()
                        b_lo[d], b_hi[d] = max(x0, np.nextafter(plo[d] + P, -np.inf)), x1
                        sh[d] -= P
                        nxt.append((b_lo, b_hi, sh))
                parts = nxt
            out_lo, out_hi = np.full(X.dim, np.inf), np.full(X.dim, -np.inf)
            for plo, phi, shift in parts:
                cert = self._wide.box(plo, phi, u)
                if not cert.ok:
                    return None
                out_lo = np.minimum(out_lo, np.nextafter(cert.box.lower + shift, -np.inf))
                out_hi = np.maximum(out_hi, np.nextafter(cert.box.upper + shift, np.inf))
            lo, hi = _normalize(out_lo, out_hi, X, per)
            if first is None:
                first = (lo, hi)
        if first is None or not self._ends_in_c(lo, hi):
            return None
        return Box(*first)

    def step(self, y, eps_y, u_nominal=None) -> PolicyStep:
        if self.C.periodic:
            lo, hi = self._measure_periodic(y, eps_y)
        else:
            meas = MeasuredSet(y, eps_y, self.X, self.prior, where="WitnessPolicy")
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

    def _measure_periodic(self, y, eps_y):
        """[y -+ eps_y] cut by X in the non-periodic dims, by the prior in all (modulo the period), normalized."""
        X, per = self.X, self.C.periodic
        y, e = np.asarray(y, float), np.asarray(eps_y, float)
        lo, hi = np.nextafter(y - e, -np.inf), np.nextafter(y + e, np.inf)
        for d in range(X.dim):
            if d not in per:
                lo[d], hi[d] = max(lo[d], X.lower[d]), min(hi[d], X.upper[d])
        lo, hi = _normalize(lo, hi, X, per)
        if self.prior is not None:
            p_lo, p_hi = self.prior.lower, self.prior.upper
            for d in per:   # the prior's copy nearest to the measured box
                k = np.round(((lo[d] + hi[d]) - (p_lo[d] + p_hi[d])) / 2 / X.width[d])
                p_lo, p_hi = p_lo.copy(), p_hi.copy()
                p_lo[d] += k * X.width[d]
                p_hi[d] += k * X.width[d]
            lo, hi = np.maximum(lo, p_lo), np.minimum(hi, p_hi)
        if np.any(lo > hi):
            return None, None
        return _normalize(lo, hi, X, per)

    def _apply(self, u, tail, b1, source) -> PolicyStep:
        self.tail, self.prior = [np.asarray(t, float) for t in tail], b1
        return PolicyStep(np.asarray(u, float), source, b1, len(self.tail))


def _normalize(lo, hi, X: Box, periodic) -> tuple[np.ndarray, np.ndarray]:
    """Periodic dims: the box moved by whole periods, rounded outward, so that its lower end lies in [x_lo, x_hi)
    up to rounding (a hair below x_lo is cut off as one more part by the chain); a box as wide as a period: all."""
    lo, hi = lo.copy(), hi.copy()
    for d in periodic:
        P = X.width[d]
        if hi[d] - lo[d] >= P:
            lo[d], hi[d] = X.lower[d], X.upper[d]
            continue
        k = np.floor((lo[d] - X.lower[d]) / P)
        if lo[d] - k * P >= X.upper[d]:
            k += 1
        if k:
            lo[d], hi[d] = np.nextafter(lo[d] - k * P, -np.inf), np.nextafter(hi[d] - k * P, np.inf)
    return lo, hi
