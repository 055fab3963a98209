"""The symbolic LP of the horizon: the trust region's step on boxes that do not blow up (``rrtguard.symbolic``).

With the controls kept as symbols over the trust region, the symbolic chain gives every predicted box's
endpoints as affine functions of the decision controls v = (u_0, ..., u_{N-1}) with constant widths:
B_i(v) = [M_lo,i v + c_lo,i, M_hi,i v + c_hi,i], valid (each contains the reachable set at v) for every v
in the region.  The step is then an LP in v and the objective's epigraph variables (eq. mip_objective,
lambda_i >= |B_lo - r_i|, |B_hi - r_i| per dimension, weighted), with the rows

* B_i(v) inside X shrunk by the solver margin (not intersected with the interval reach boxes R_i: those
  are what blows up);
* each obstacle (grown by the margin) that meets the hull of these boxes over the region, passed on the face that
  separates the hint's symbolic box from it the most (as ``phase_lp``); where the hint's box meets the
  obstacle, the face it overlaps least (``decide``; unlike ``phase_lp``, which leaves that obstacle to a
  MILP, there is no symbolic MILP behind this tier).

It is a *restriction* of the guard's problem twice over: the faces are fixed, and the boxes are relaxations
over the whole region (a control whose fixed-control box is safe can be cut off when the region's
relaxation is wider).  Its controls are certified like any other (``SafetyGuard._certified``; the
certificate's symbolic boxes at the fixed controls are usually tighter still).  Its objective is measured on
boxes tighter than the MILP's interval boxes, so it is not comparable with the full MILP's optimum: it can
be *below* it (a plan the MILP prices by its blown-up boxes) as well as above (the restriction).
"""
from __future__ import annotations

import numpy as np

from ..symbolic import SymbolicChain, symbolic_chain
from .phase_lp import PhaseLp

__all__ = ["symbolic_lp", "region_chain", "at"]


def region_chain(model, a0x, b0x, ctrl_lo, ctrl_hi, u_lo, u_hi, eps_u, eps_x, depth: int = 1) -> SymbolicChain:
    """The symbolic chain with the controls as symbols over the region (``symbolic_chain``, ``depth`` stages
    of back-substitution): the input of ``symbolic_lp``."""
    return symbolic_chain(model, a0x, b0x, u_lo, u_hi, eps_u, eps_x, ctrl_lo, ctrl_hi, variable=True, depth=depth)


def at(ch: SymbolicChain, i: int, v):
    """Stage i's box of the chain at the controls v (flattened): (lo, hi)."""
    (Ml, cl), (Mh, chh) = ch.lo[i], ch.hi[i]
    return Ml @ v + cl, Mh @ v + chh


def symbolic_lp(ch: SymbolicChain, ctrl_lo, ctrl_hi, xs_lo, xs_hi, og_lo, og_hi, x_refs, weights, hint,
                decide: bool = True) -> PhaseLp | None:
    """The LP of the module docstring, or None when the hint does not decide an obstacle's face and
    ``decide`` is False.  With ``decide`` (the guard's use) an obstacle the hint's box meets is passed on the
    face it overlaps least: still a restriction (every feasible box passes it there), but one that no longer
    holds the hint -- the way a cold step whose hint runs into an obstacle can still get a plan.

    ``ctrl_lo``, ``ctrl_hi``: the trust region per stage; ``xs_lo``, ``xs_hi``: X shrunk by the solver margin;
    ``og_lo``, ``og_hi``: every obstacle grown by it; ``x_refs``: the references clipped into X; ``hint``:
    the hint clipped into the region; ``ch``: ``region_chain`` over that region."""
    N, n_u = ctrl_lo.shape
    n_x = xs_lo.size
    nv = N * n_u
    vh = hint.reshape(-1)
    r_lo, r_hi = ctrl_lo.reshape(-1), ctrl_hi.reshape(-1)
    rows_A, rows_b = [], []
    for i in range(N):
        (Ml, cl), (Mh, ch_) = ch.lo[i], ch.hi[i]
        rows_A += [-Ml, Mh]
        rows_b += [cl - xs_lo, xs_hi - ch_]                     # B_i inside X shrunk
        # the hull of the LP's boxes over the region (not the chain's box, which is also cut by the interval
        # image and can miss an obstacle that an affine box at some v meets)
        b_lo = np.maximum(Ml, 0) @ r_lo + np.minimum(Ml, 0) @ r_hi + cl
        b_hi = np.maximum(Mh, 0) @ r_hi + np.minimum(Mh, 0) @ r_lo + ch_
        near = np.flatnonzero(np.all((og_lo <= b_hi) & (og_hi >= b_lo), axis=1))
        if near.size:
            p_lo, p_hi = Ml @ vh + cl, Mh @ vh + ch_             # the hint's symbolic box
            o_l, o_h = og_lo[near], og_hi[near]
            sep = np.hstack([o_l - p_hi, p_lo - o_h])            # (K, 2 n_x): > 0 where that face separates
            best = np.argmax(sep, axis=1)
            if not decide and not np.all(sep[np.arange(best.size), best] > 0):
                return None
            for k, f in enumerate(best):
                d = f % n_x
                if f < n_x:
                    rows_A.append(Mh[d:d + 1])                   # B_hi <= o_lo
                    rows_b.append(o_l[k, d:d + 1] - ch_[d:d + 1])
                else:
                    rows_A.append(-Ml[d:d + 1])                  # B_lo >= o_hi
                    rows_b.append(cl[d:d + 1] - o_h[k, d:d + 1])
    n_lam = N * n_x
    A_v = np.vstack(rows_A)
    A = [np.hstack([A_v, np.zeros((A_v.shape[0], n_lam))])]
    b = [np.concatenate(rows_b)]
    for i in range(N):
        Lm = np.zeros((n_x, n_lam))
        Lm[:, i * n_x:(i + 1) * n_x] = -np.eye(n_x)
        r = x_refs[i]
        for M, c in (ch.lo[i], ch.hi[i]):                         # |B - r| <= lambda (eq. mip_objective)
            A += [np.hstack([M, Lm]), np.hstack([-M, Lm])]
            b += [r - c, c - r]
    cost = np.concatenate([np.zeros(nv), np.tile(weights, N)])
    return PhaseLp(c=cost, A=np.vstack(A), b=np.concatenate(b),
                   lo=np.concatenate([ctrl_lo.reshape(-1), np.zeros(n_lam)]),
                   hi=np.concatenate([ctrl_hi.reshape(-1), np.full(n_lam, np.inf)]), n_v=nv,
                   box0=(ch.lo[0], ch.hi[0]))
