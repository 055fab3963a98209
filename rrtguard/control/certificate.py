"""The certificate: an independent float64 re-check of one control, the guard's last word (Props. 1-3).

``certify`` recomputes the certified next-state box at a given u~ by plain interval propagation
(``ReluMLP.interval_bounds(outward=True)``), with no solver involved:

    [a0, b0] = [max(x_lo, y - eps_y), min(x_hi, y + eps_y)] x [max(u_lo, u~ - eps_u), min(u_hi, u~ + eps_u)]
    (eq. mip_input_x, mip_input_u),  propagated through every layer (eq. mip_struct_linear/relu/out),
    grown by eps_x (eq. mip_actual_reachable),

every operation rounded outward, so the box contains the exact real-number image of the input box (plus
W_x).  It passes when the box lies in X and every obstacle is separated from it by more than ``margin``
along some axis (eq. mip_out_unsafe; closed boxes, so touching fails), and, with a safe polytope P
(``GuardProblem.faces``), every face of P by more than ``margin`` (``boxes.polytope_slack``).

Why the margins suffice.  The MILP is solved against X shrunk and obstacles grown by the solver margin
m_s (guard), with HiGHS feasibility and integrality tolerances tau = 1e-9.  A returned solution can
violate a row by tau, and a binary can sit tau away from 0/1, loosening a big-M row by tau * M; these
slacks pass through the layers amplified by at most prod_i ||W_i||_inf (interval propagation is
Lipschitz with that constant in the ends of its input box).  The guard chooses
m_s = max(1e-6 scale, 10 tau (1 + M_max)(layers + 1) prod_i max(1, ||W_i||_inf)), so the MILP's own box,
and hence the exact box at u~ (which differs from it only by those slacks), keeps a distance of
roughly m_s from every obstacle and from the edge of X; the certificate demands only ``margin``
(default m_s / 100 plus the outward rounding), so tolerance effects can never turn a box that touches an
obstacle into "optimal".  Soundness does not rest on that argument: a control the certificate rejects is
never applied ("uncertified").

Obstacles.  Every obstacle is checked, through the problem's index (``obstacles.ObstacleIndex``): the boxes
within a growing distance of B are searched until the nearest is found, which is exactly the scan's minimum
(tests/test_obstacle_index.py), at a cost that does not grow with the map.

Pass-through nets.  Where the problem carries an ``increments.IncrementTable`` (a k-step set's grid controls on a
net that passes the state through, the car's), a control of that grid gets the table's box too, intersected in:
both enclose the exact reachable set, so their intersection does; it is the box the set's search computed.

Horizons.  A plan of N > 1 controls that the interval chain rejects is checked once more with every box
intersected with the symbolic chain's box at the same controls (``certify_chain``, ``rrtguard.symbolic``:
one-shot propagation of the unrolled horizon, rounded outward with Higham's gamma bounds like
``interval_affine``), which does not blow up along the chain; both are enclosures of the exact reachable
set, so the intersection is one.  Plans the interval chain passes keep their boxes bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..boxes import Box, as_vector, polytope_slack
from ..measurement import MeasuredSet
from ..periodic import normalize, seam_parts, shift_out
from ..symbolic import symbolic_boxes
from .problem import GuardProblem

__all__ = ["Certificate", "certify", "certify_plan", "certify_chain", "certify_box", "DEFAULT_MARGIN"]

DEFAULT_MARGIN = 1e-9
_SAME = 1e-9  # relative: a symbolic bound tighter by less than this is taken as the interval bound's equal


@dataclass(frozen=True)
class Certificate:
    ok: bool
    box: Box | None          # the recomputed certified next-state box (None if the input box is empty)
    reason: str              # "" when ok
    min_separation: float    # smallest per-obstacle separation (inf without obstacles)


def certify(model, state_box: Box, control_box: Box, eps_x, eps_u, obstacles, y, eps_y, u,
            margin: float = DEFAULT_MARGIN) -> Certificate:
    """Recheck control ``u`` (clipped into U first) for measurement ``y`` with bound ``eps_y``: the public,
    self-contained form (a guard re-checks through ``certify_plan`` on its ``GuardProblem``).

    ``obstacles``: boxes of the full state space (all of them are checked).  Bad input -> ValueError."""
    problem = GuardProblem.build(model, state_box, control_box, eps_x, eps_u, obstacles, margin=0.0,
                                 cert_margin=margin, where="certify")
    uv = as_vector(u, "certify: u", control_box.dim)
    return certify_plan(problem, MeasuredSet(y, eps_y, state_box, where="certify"), [uv])[0]


def certify_box(problem: GuardProblem, lo_x, hi_x, u, margin: float | None = None, within=None) -> Certificate:
    """The certificate for the state box [lo_x, hi_x] (the measured box, or a predicted box of the horizon) at
    control ``u`` (clipped into U first): Props. 1-3 in float64, rounded outward; ``margin``: the separation
    demanded (default the problem's certificate margin).  ``within``: another certified enclosure (lo, hi) of the
    same next state (the symbolic chain's), intersected in."""
    X, U = problem.state_box, problem.control_box
    margin = problem.cert_margin if margin is None else margin
    uv = U.clip_point(u)  # a solver may return u~ a hair outside U
    lo_u = np.maximum(U.lower, np.nextafter(uv - problem.eps_u, -np.inf))
    hi_u = np.minimum(U.upper, np.nextafter(uv + problem.eps_u, np.inf))
    out_lo, out_hi = problem.model.interval_bounds(np.concatenate([lo_x, lo_u]), np.concatenate([hi_x, hi_u]),
                                                   outward=True).output
    lo = np.nextafter(out_lo - problem.eps_x, -np.inf)  # eq. mip_actual_reachable, rounded outward (as Box.grow)
    hi = np.nextafter(out_hi + problem.eps_x, np.inf)
    table = problem.increments
    a = None if table is None else table.index(uv)
    if a is not None:   # a pass-through net at a table control: the table's box, intersected in (``increments``)
        tl, th = table.image(np.asarray(lo_x, np.float64)[:, None], np.asarray(hi_x, np.float64)[:, None],
                             np.array([a]))
        tl, th = np.nextafter(tl[:, 0] - problem.eps_x, -np.inf), np.nextafter(th[:, 0] + problem.eps_x, np.inf)
        if np.isfinite(tl).all() and np.isfinite(th).all():
            lo, hi = np.maximum(lo, tl), np.minimum(hi, th)
            hi = np.maximum(lo, hi)  # both contain the (nonempty) reachable set: only rounding slack can cross
    if within is not None and np.isfinite(within[0]).all() and np.isfinite(within[1]).all():
        # either bound is valid per coordinate; the other's only where it is tighter by more than rounding
        # noise, so a box the interval chain gets right (an affine net) stays bit for bit the same
        tol = _SAME * (1.0 + np.abs(lo) + np.abs(hi))
        lo = np.where(within[0] > lo + tol, within[0], lo)
        hi = np.where(within[1] < hi - tol, within[1], hi)
        hi = np.maximum(lo, hi)  # both contain the (nonempty) reachable set: only rounding slack can cross
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        return Certificate(False, None, "the propagated box overflowed", float("nan"))
    box = Box(lo, hi)
    # the nearest obstacle, exactly (the index searches outward from B until it finds one)
    sep = problem.index.min_separation(lo, hi, _search_start(lo, hi, margin))
    # fl is monotone, so fl(a - b) > margin >= 0 implies a > b exactly: the float checks are sound
    if not ((lo >= X.lower + margin).all() and (hi <= X.upper - margin).all()):
        gap = float(np.min(np.minimum(lo - X.lower, X.upper - hi)))
        return Certificate(False, box, f"the certified box leaves X (slack {gap:.3g} <= margin {margin:.3g})", sep)
    if not sep > margin:
        return Certificate(False, box, f"the certified box comes within {sep:.3g} of an obstacle "
                                       f"(needs separation > {margin:.3g})", sep)
    if problem.faces is not None:   # a safe polytope P (``polytope``): every face by more than the margin
        slack = polytope_slack(*problem.faces, lo, hi)
        if not slack > margin:
            return Certificate(False, box, f"the certified box leaves the safe polytope (slack {slack:.3g} <= margin "
                                           f"{margin:.3g})", sep)
    return Certificate(True, box, "", sep)


def certify_plan(problem: GuardProblem, meas: MeasuredSet, controls, symbolic: bool = True,
                 margin: float | None = None) -> list:
    """Certificates of the predicted boxes B_1..B_N: B_1 from the input set ``meas`` (the measured box cap X
    cap prior, eq. mip_input_x) at controls[0], B_{i+1} recomputed from the certified B_i at controls[i].
    Stops at the first failure (the last certificate of the list is then the failing one); an empty input
    set is one failing certificate with its reason."""
    if meas.empty:
        return [Certificate(False, None, meas.reason, float("nan"))]
    return certify_chain(problem, meas.lower, meas.upper, controls, symbolic, margin)


def certify_chain(problem: GuardProblem, lo_x, hi_x, controls, symbolic: bool = True,
                  margin: float | None = None) -> list:
    """Certificates of the boxes reached from the state box [lo_x, hi_x] under ``controls`` one after the
    other (each from the previous certified box); stops at the first failure.

    With more than one control, box i is the interval image of box i - 1 intersected with the symbolic
    chain's box i at these controls (``rrtguard.symbolic.symbolic_boxes``: one-shot propagation of the
    unrolled horizon that keeps x_0's, every w_u's and every w_x's symbol, so it does not blow up along the
    chain).  Sound: both are enclosures of the same exact real reachable set -- the interval image by
    Props. 1-3 rounded outward (``interval_affine(outward=True)``), the symbolic box because every form
    carries Higham's gamma bound of its float rounding and every relaxation is valid over pre-bounds that
    are themselves rounded outward -- so their intersection is one, and the next interval image starts from
    an enclosure.  It can only shrink every box, so a plan the interval chain certifies still passes; it is
    computed only for a plan the interval chain rejects, so every plan that chain passes keeps its boxes
    (and the objective measured on them) bit for bit, at no extra cost.  ``symbolic=False``: the interval
    chain alone.

    Periodic dims (``problem.periodic``, a heading): ``_periodic_chain``, the interval chain alone."""
    if problem.periodic:
        return _periodic_chain(problem, lo_x, hi_x, controls, margin)
    certs = _chain(problem, lo_x, hi_x, controls, margin, None)
    if symbolic and len(controls) > 1 and not certs[-1].ok:
        U = problem.control_box
        Uc = U.clip_point(np.atleast_2d(np.asarray(controls, np.float64)))
        within = symbolic_boxes(problem.model, lo_x, hi_x, Uc, U.lower, U.upper, eps_x=problem.eps_x,
                                eps_u=problem.eps_u)
        certs = _chain(problem, lo_x, hi_x, controls, margin, within)
    return certs


def _chain(problem, lo_x, hi_x, controls, margin, within) -> list:
    within = [None] * len(controls) if within is None else within
    certs = [certify_box(problem, lo_x, hi_x, controls[0], margin, within[0])]
    for u, w in zip(controls[1:], within[1:], strict=True):
        if not certs[-1].ok:
            break
        b = certs[-1].box
        certs.append(certify_box(problem, b.lower, b.upper, u, margin, w))
    if problem.terminal and len(certs) == len(controls) and certs[-1].ok:
        certs[-1] = _terminal(problem, certs[-1], problem.cert_margin if margin is None else margin)
    return certs


def _periodic_chain(problem, lo_x, hi_x, controls, margin) -> list:
    """The chain with periodic dims (``rrtguard.periodic``): each box, normalized, is cut at the seam into parts
    inside X's range (where the net is defined and eps_x holds); each part is certified by ``certify_box`` on
    ``problem.wide`` (X widened a period in those dims, obstacles repeated a period either way), and the next box is
    the hull of the parts' boxes with the wrapped part's shifted back, normalized.  It holds every next state
    modulo the period, since the true system is periodic there.  The last box of a plan is checked against the
    terminal boxes and their copies.  Stops at the first failing part."""
    X, per, wide = problem.state_box, problem.periodic, problem.wide
    lo, hi = normalize(lo_x, hi_x, X, per)
    certs = []
    for u in controls:
        out_lo, out_hi, sep = np.full(X.dim, np.inf), np.full(X.dim, -np.inf), np.inf
        for p_lo, p_hi, _, shift in seam_parts(lo[:, None], hi[:, None], X, per):
            cert = certify_box(wide, p_lo[:, 0], p_hi[:, 0], u, margin)
            if not cert.ok:
                return certs + [cert]
            a, b = shift_out(cert.box.lower, cert.box.upper, shift[:, 0])
            out_lo, out_hi, sep = np.minimum(out_lo, a), np.maximum(out_hi, b), min(sep, cert.min_separation)
        lo, hi = normalize(out_lo, out_hi, X, per)
        certs.append(Certificate(True, Box(lo, hi), "", sep))
    if problem.terminal and certs:
        certs[-1] = _terminal(wide, certs[-1], problem.cert_margin if margin is None else margin)
    return certs


def _search_start(lo, hi, margin: float) -> float:
    """The first pad of an index's nearest-box search from [lo, hi] (``ObstacleIndex.min_separation``)."""
    return max(4.0 * margin, float(np.max(hi - lo)), 1e-9 * (1.0 + float(np.max(np.abs(np.r_[lo, hi])))))


def _terminal(problem: GuardProblem, cert: Certificate, margin: float) -> Certificate:
    """The plan's last certified box against the terminal boxes (X minus a k-step set C): it must lie in C,
    i.e. keep more than ``margin`` from each of them (the same exact nearest-box search as the obstacles')."""
    b = cert.box
    sep = problem.term_index.min_separation(b.lower, b.upper, _search_start(b.lower, b.upper, margin))
    if sep > margin:
        return cert
    why = (f"the plan's last certified box is not inside the invariant set C (it comes within {sep:.3g} of X minus "
           f"C; needs separation > {margin:.3g})")
    return Certificate(False, b, why, cert.min_separation)
