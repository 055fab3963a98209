"""The certificate: an independent float64 re-check of one control, the guard's last word (Props. 1-3).

``certify`` recomputes the certified next-state box at a given u~ by plain interval propagation
(``ReluMLP.interval_bounds(outward=True)``), with no solver involved:

    [a0, b0] = [max(x_lo, y - eps_y), min(x_hi, y + eps_y)] x [max(u_lo, u~ - eps_u), min(u_hi, u~ + eps_u)]
    (eq. mip_input_x, mip_input_u),  propagated through every layer (eq. mip_struct_linear/relu/out),
    grown by eps_x (eq. mip_actual_reachable),

every operation rounded outward, so the box contains the exact real-number image of the input box (plus
W_x).  It passes when the box lies in X and every obstacle is separated from it by more than ``margin``
along some axis (eq. mip_out_unsafe; closed boxes, so touching fails).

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

Horizons.  A plan of N > 1 controls that the interval chain rejects is checked once more with every box
intersected with the symbolic chain's box at the same controls (``certify_chain``, ``rrtguard.symbolic``:
one-shot propagation of the unrolled horizon, rounded outward with Higham's gamma bounds like
``interval_affine``), which does not blow up along the chain; both are enclosures of the exact reachable
set, so the intersection is one.  Plans the interval chain passes keep their boxes bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..boxes import Box, as_vector
from ..measurement import MeasuredSet
from ..model import ReluMLP
from ..symbolic import symbolic_boxes

__all__ = ["certify_chain", "Certificate", "certify", "certify_arrays", "certify_box", "certify_horizon",
           "certify_measured", "stack_obstacles"]

DEFAULT_MARGIN = 1e-9
_SAME = 1e-9  # relative: a symbolic bound tighter by less than this is taken as the interval bound's equal


@dataclass(frozen=True)
class Certificate:
    ok: bool
    box: Box | None          # the recomputed certified next-state box (None if the input box is empty)
    reason: str              # "" when ok
    min_separation: float    # smallest per-obstacle separation (inf without obstacles)


def certify(model: ReluMLP, state_box: Box, control_box: Box, eps_x, eps_u, obstacles, y, eps_y, u,
            margin: float = DEFAULT_MARGIN) -> Certificate:
    """Recheck control ``u`` (clipped into U first) for measurement ``y`` with bound ``eps_y``.

    ``obstacles``: boxes of the full state space (all of them are checked).  Bad input -> ValueError.
    """
    n_x, n_u = state_box.dim, control_box.dim
    model.check_io(n_x, n_u, "certify: model")
    ex = as_vector(eps_x, "certify: eps_x", n_x, nonneg=True)
    eu = as_vector(eps_u, "certify: eps_u", n_u, nonneg=True)
    yv = as_vector(y, "certify: y", n_x)
    ey = as_vector(eps_y, "certify: eps_y", n_x, nonneg=True)
    uv = as_vector(u, "certify: u", n_u)
    if not (np.isfinite(margin) and margin >= 0):
        raise ValueError(f"certify: margin must be finite and >= 0, got {margin}")
    lo, hi = stack_obstacles(obstacles, n_x)
    return certify_arrays(model, state_box, control_box, ex, eu, lo, hi, yv, ey, uv, margin)


def stack_obstacles(obstacles, n_x: int) -> tuple[np.ndarray, np.ndarray]:
    """(lowers, uppers) as (N, n_x) arrays; ValueError on a dimension mismatch."""
    obs = list(obstacles)
    for i, o in enumerate(obs):
        if not isinstance(o, Box):
            raise ValueError(f"obstacles[{i}]: expected a Box, got {type(o).__name__}")
        if o.dim != n_x:
            raise ValueError(f"obstacles[{i}]: has {o.dim} dimensions, the state has {n_x} "
                             f"(obstacles are boxes of the full state space)")
    if not obs:
        return np.zeros((0, n_x)), np.zeros((0, n_x))
    return np.stack([o.lower for o in obs]), np.stack([o.upper for o in obs])


def certify_arrays(model, state_box, control_box, ex, eu, obs_lo, obs_hi, yv, ey, uv, margin,
                   prior: Box | None = None) -> Certificate:
    """``certify`` on validated float64 vectors and stacked obstacles (the guard's fast path); the state box
    is the ``MeasuredSet`` of (y, eps_y, X, prior)."""
    return certify_measured(model, state_box, control_box, ex, eu, obs_lo, obs_hi,
                            MeasuredSet(yv, ey, state_box, prior, where="certify"), [uv], margin)[0]


def certify_box(model, state_box, control_box, ex, eu, obs_lo, obs_hi, lo_x, hi_x, uv, margin,
                within=None) -> Certificate:
    """The certificate for the state box [lo_x, hi_x] (the measured box, or a predicted box of the horizon)
    at control ``uv`` (clipped into U first): Props. 1-3 in float64, rounded outward.  ``within``: another
    certified enclosure (lo, hi) of the same next state (the symbolic chain's), intersected in."""
    uv = control_box.clip_point(uv)  # a solver may return u~ a hair outside U
    lo_u = np.maximum(control_box.lower, np.nextafter(uv - eu, -np.inf))
    hi_u = np.minimum(control_box.upper, np.nextafter(uv + eu, np.inf))
    out_lo, out_hi = model.interval_bounds(np.concatenate([lo_x, lo_u]), np.concatenate([hi_x, hi_u]),
                                           outward=True).output
    lo = np.nextafter(out_lo - ex, -np.inf)  # eq. mip_actual_reachable, rounded outward (as Box.grow)
    hi = np.nextafter(out_hi + ex, np.inf)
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
    # fl is monotone, so fl(a - b) > margin >= 0 implies a > b exactly: the float checks are sound
    if not ((lo >= state_box.lower + margin).all() and (hi <= state_box.upper - margin).all()):
        gap = float(np.min(np.minimum(lo - state_box.lower, state_box.upper - hi)))
        return Certificate(False, box, f"the certified box leaves X (slack {gap:.3g} <= margin {margin:.3g})",
                           _min_sep(box, obs_lo, obs_hi))
    sep = _min_sep(box, obs_lo, obs_hi)
    if not sep > margin:
        return Certificate(False, box, f"the certified box comes within {sep:.3g} of an obstacle "
                                       f"(needs separation > {margin:.3g})", sep)
    return Certificate(True, box, "", sep)


def certify_horizon(model, state_box, control_box, ex, eu, obs_lo, obs_hi, yv, ey, controls, margin,
                    prior: Box | None = None) -> list:
    """``certify_measured`` from the ``MeasuredSet`` of (y, eps_y, X, prior)."""
    return certify_measured(model, state_box, control_box, ex, eu, obs_lo, obs_hi,
                            MeasuredSet(yv, ey, state_box, prior, where="certify"), controls, margin)


def certify_measured(model, state_box, control_box, ex, eu, obs_lo, obs_hi, meas: MeasuredSet, controls,
                     margin, symbolic: bool = True) -> list:
    """Certificates of the predicted boxes B_1..B_N: B_1 from the input set ``meas`` (the measured box cap X
    cap prior, eq. mip_input_x) at controls[0], B_{i+1} recomputed from the certified B_i at controls[i].
    Stops at the first failure (the last certificate of the list is then the failing one); an empty input
    set is one failing certificate with its reason."""
    if meas.empty:
        return [Certificate(False, None, meas.reason, float("nan"))]
    return certify_chain(model, state_box, control_box, ex, eu, obs_lo, obs_hi, meas.lower, meas.upper, controls,
                         margin, symbolic)


def certify_chain(model, state_box, control_box, ex, eu, obs_lo, obs_hi, lo_x, hi_x, controls, margin,
                  symbolic: bool = True) -> list:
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
    chain alone."""
    certs = _chain(model, state_box, control_box, ex, eu, obs_lo, obs_hi, lo_x, hi_x, controls, margin, None)
    if symbolic and len(controls) > 1 and not certs[-1].ok:
        U = control_box.clip_point(np.atleast_2d(np.asarray(controls, np.float64)))
        within = symbolic_boxes(model, lo_x, hi_x, U, control_box.lower, control_box.upper, eu, ex)
        certs = _chain(model, state_box, control_box, ex, eu, obs_lo, obs_hi, lo_x, hi_x, controls, margin, within)
    return certs


def _chain(model, state_box, control_box, ex, eu, obs_lo, obs_hi, lo_x, hi_x, controls, margin, within) -> list:
    within = [None] * len(controls) if within is None else within
    certs = [certify_box(model, state_box, control_box, ex, eu, obs_lo, obs_hi, lo_x, hi_x, controls[0], margin,
                         within[0])]
    for u, w in zip(controls[1:], within[1:], strict=True):
        if not certs[-1].ok:
            break
        b = certs[-1].box
        certs.append(certify_box(model, state_box, control_box, ex, eu, obs_lo, obs_hi, b.lower, b.upper, u, margin,
                                 w))
    return certs


def _min_sep(box: Box, lo: np.ndarray, hi: np.ndarray) -> float:
    if lo.shape[0] == 0:
        return float("inf")
    gaps = np.maximum(lo - box.upper, box.lower - hi).max(axis=1)
    return float(gaps.min())
