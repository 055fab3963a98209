"""Warm start and trust region for the horizon-N guard: the last plan shifted, and u_i in u_bar_i +- delta.

A step of the closed loop usually wants controls close to the tail of the last certified plan.  Restricting
each decision control to a small box around it (the trust region) shrinks the set of control boxes the net
can see in stage i, so the per-stage pre-bounds (interval propagation over [R_i] x [the region grown by
eps_u]) are much tighter: most neurons become stable, their binaries disappear, and the chained reachable
boxes R_i stop growing with all of U.

What it costs: the trust-region MILP is the full MILP with the extra bounds u_i in [lo_i, hi_i], a
*restriction*.  Every point it returns is feasible for the full MILP (and certified like any other), but
its optimum can be worse than the full MILP's (the gap is measured in benchmarks/guard_speed.py); when it
has no certified point the guard falls back to the full MILP (``SafetyGuard.solve``).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..boxes import Box
from .milp import MilpData

__all__ = ["plan_hint", "control_regions", "shifted_plan", "restrict_controls", "LOOP_TRUST"]

# The closed loop's trust region (``Platform.make_guard`` with a horizon > 1): u_i within 10 % of U's width
# of the last plan's tail (car maze, horizons 5 and 10: 0.02 and 0.1 gave the same speed; 0.1 lets the plan
# move further per step).
LOOP_TRUST = 0.1


def shifted_plan(controls) -> np.ndarray | None:
    """The last plan without its applied first control (u_{k+1}..u_{k+N-1}), or None for a one-step plan;
    ``plan_hint`` repeats its last control to fill the horizon."""
    if controls is None or len(controls) < 2:
        return None
    return np.asarray(controls, dtype=np.float64)[1:]


def plan_hint(hint, horizon: int, control_box: Box, field: str) -> np.ndarray:
    """``hint`` (1 to ``horizon`` rows of n_u finite controls, or one control) clipped into U and padded to
    ``horizon`` rows by repeating its last row; a ValueError naming ``field`` otherwise."""
    n_u = control_box.dim
    try:
        H = np.atleast_2d(np.asarray(hint, dtype=np.float64))
    except (TypeError, ValueError):
        H = None
    if H is None or H.ndim != 2 or H.shape[1] != n_u or not 1 <= len(H) <= horizon or not np.all(np.isfinite(H)):
        shape = None if H is None else H.shape
        raise ValueError(f"{field} must be 1 to {horizon} finite rows of {n_u} controls, got shape {shape}")
    H = control_box.clip_point(H)
    if len(H) < horizon:
        H = np.vstack([H, np.repeat(H[-1:], horizon - len(H), axis=0)])
    return H


def control_regions(control_box: Box, eps_u, hint: np.ndarray, delta):
    """Per stage: the trust region of the decision control [lo_i, hi_i], and the box every control box
    [a0u_i, b0u_i] of eq. (mip_input_u) lies in, [max(U_lo, lo_i - eps_u), min(U_hi, hi_i + eps_u)]
    (a0u = max(U_lo, u - eps_u) and b0u = min(U_hi, u + eps_u) are monotone in u): the input box of the
    per-stage pre-bounds (``reach``).  Returns (lo, hi, in_lo, in_hi), each (horizon, n_u).

    [lo_i, hi_i] is [hint_i - delta, hint_i + delta] cap U, cut at each clip threshold (U_lo + eps_u,
    U_hi - eps_u) it straddles, keeping the wider part: every control of the region is then clipped the
    same way, so the clip's binaries are decided (``restrict_controls``) -- near U's faces, where optima
    sit, they were most of the binaries left.  The wider part, not the hint's side: a hint on a face
    (within eps_u of it) would otherwise keep every later plan on that face (seen in the closed loop: the
    car circling at full steer).  The hint can then lie up to eps_u outside its region."""
    d = np.asarray(delta, dtype=np.float64)
    lo = np.maximum(control_box.lower, hint - d)
    hi = np.minimum(control_box.upper, hint + d)
    for t in (control_box.lower + eps_u, control_box.upper - eps_u):
        cut = (lo < t) & (t < hi)
        upper_part = t - lo < hi - t
        lo = np.where(cut & upper_part, t, lo)
        hi = np.where(cut & ~upper_part, t, hi)
    in_lo = np.maximum(control_box.lower, np.nextafter(lo - eps_u, -np.inf))
    in_hi = np.minimum(control_box.upper, np.nextafter(hi + eps_u, np.inf))
    return lo, hi, in_lo, in_hi


def restrict_controls(d: MilpData, lo: np.ndarray, hi: np.ndarray, u_lo, u_hi, eps_u) -> MilpData:
    """``d`` with the decision controls' column bounds cut to [lo_i, hi_i] (new arrays: ``d``'s may be a
    layout template's), and the control clip's binaries fixed where the region decides them.

    The clip of eq. (mip_input_u) (``formulation._clip_block``): ``clip_lo`` = 1 gives a0u = U_lo (feasible
    iff u - eps_u <= U_lo), 0 gives a0u = u - eps_u (feasible iff u - eps_u >= U_lo); ``clip_hi`` likewise
    for b0u at U_hi.  With lo_i - eps_u >= U_lo every u of the region has a0u = u - eps_u, so fixing
    ``clip_lo`` = 0 keeps every feasible (u, a0u); with hi_i - eps_u <= U_lo every u has a0u = U_lo and
    ``clip_lo`` = 1 does (at equality both give the same a0u); likewise above.  These fixings are implied
    by the region (exact within it); only the region itself is a restriction.  A binary already fixed by
    its bounds (no actuator noise) is left alone."""
    u, da, db = d.cols["u"], d.cols["clip_lo"], d.cols["clip_hi"]
    col_lo, col_hi = d.col_lo.copy(), d.col_hi.copy()
    col_lo[u] = np.maximum(col_lo[u], lo)
    col_hi[u] = np.minimum(col_hi[u], hi)
    for cols, zero, one in ((da, lo - eps_u >= u_lo, hi - eps_u <= u_lo),
                            (db, hi + eps_u <= u_hi, lo + eps_u >= u_hi)):
        free = col_lo[cols] < col_hi[cols]
        col_hi[cols[zero & free]] = 0.0
        col_lo[cols[one & free & ~zero]] = 1.0
    return dataclasses.replace(d, col_lo=col_lo, col_hi=col_hi)
