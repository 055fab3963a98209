"""The trust region's LP with every phase fixed, in closed form: the chained boxes are affine in the controls.

Inside the trust region (``trust``) the guard first fixes every binary as at the hint point
(``trust.fix_to_hint``): the control clips (decided by the region), each unstable neuron's phase and one
separating face per nearby obstacle.  With the phases fixed, interval propagation (Props. 1-3) is affine in
the decision controls v = (u_0, ..., u_{N-1}): per neuron and stage, with [hat a, hat b] =
W+ [a, b] + W- [b, a] + bias (eq. mip_struct_linear),

* active (hat a >= 0 at the hint): a = hat a, b = hat b, and the row hat a >= 0;
* mixed (hat a < 0 <= hat b): a = 0, b = hat b, and the rows hat a <= 0, hat b >= 0;
* dead (hat b < 0): a = b = 0, and the row hat b <= 0;

so the MILP shrinks to an LP in v and the objective's epigraph variables only (eq. mip_objective): a few
dozen columns instead of the MILP's hundreds, built by matrix products, no model assembly.  A row implied by
the region's pre-bounds (a neuron stable over the region) is left out.

What it is: a restriction of the MILP of eq. (mip) (its points are exactly the MILP's points whose
interval endpoints have these phases and pass the obstacles on these faces; the MILP's relaxed upper
endpoint b >= max(0, hat b) of the fast encoding is here its exact value), so every optimum is feasible
for the full MILP and never better than its optimum; it holds the hint point whenever that point's boxes
lie in X and off the obstacles, so it is never worse than the hint.  It cuts off the optimum when the
optimum's endpoints change a phase or pass an obstacle on another face (``trust.fix_to_hint``).  Its
controls are certified by the float64 certificate like any other (``SafetyGuard._certified``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .solver import SolveOutcome

__all__ = ["PhaseLp", "PhaseLpSolver", "phase_lp"]


@dataclass
class PhaseLp:
    """min c.z s.t. A z <= b, lo <= z <= hi (dense; z = (v, lambda)); ``box0`` the affine map of B_1's
    endpoints ((A_lo, c_lo), (A_hi, c_hi)) in v, for the guard's MILP box."""

    c: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    n_v: int
    box0: tuple


def _affine(W, bias, lo, hi):
    """[W+ lo + W- hi + bias, W+ hi + W- lo + bias] of affine maps (M, c) in v."""
    Wp, Wn = np.maximum(W, 0.0), np.minimum(W, 0.0)
    (Ml, cl), (Mh, ch) = lo, hi
    return (Wp @ Ml + Wn @ Mh, Wp @ cl + Wn @ ch + bias), (Wp @ Mh + Wn @ Ml, Wp @ ch + Wn @ cl + bias)


def phase_lp(model, a0x, b0x, ctrl_lo, ctrl_hi, u_lo, u_hi, eps_u, eps_x, stages, point, weights) -> PhaseLp | None:
    """The LP of the module docstring, or None when the hint point does not decide it (an obstacle slot with
    no separating face at the point, or a region with an undecided control clip).

    ``ctrl_lo``, ``ctrl_hi``: the trust region per stage (``trust.control_regions``); ``stages``: the step's
    ``StageData`` (pre-bounds over the region, the box B_i must stay in, the margin-grown obstacles, the
    references); ``point``: ``trust.hint_point`` at the hint clipped into the region."""
    N, n_u = ctrl_lo.shape
    n_x = a0x.size
    nv = N * n_u
    rows_A, rows_b = [], []

    def le(M, c, rhs):  # rows M v + c <= rhs
        rows_A.append(M)
        rows_b.append(rhs - c)

    lo = (np.zeros((n_x, nv)), np.asarray(a0x, float))
    hi = (np.zeros((n_x, nv)), np.asarray(b0x, float))
    box0 = None
    lam_rows = []
    for i in range(N):
        st, (pre_pt, p_lo, p_hi) = stages[i], point[i]
        E = np.zeros((n_u, nv))
        E[:, i * n_u:(i + 1) * n_u] = np.eye(n_u)
        # eq. mip_input_u with the clip decided by the region (``trust.restrict_controls``)
        lo_clip = ctrl_hi[i] - eps_u <= u_lo
        hi_clip = ctrl_lo[i] + eps_u >= u_hi
        if np.any(~lo_clip & (ctrl_lo[i] - eps_u < u_lo)) or np.any(~hi_clip & (ctrl_hi[i] + eps_u > u_hi)):
            return None
        a0u = (np.where(lo_clip[:, None], 0.0, E), np.where(lo_clip, u_lo, -eps_u))
        b0u = (np.where(hi_clip[:, None], 0.0, E), np.where(hi_clip, u_hi, eps_u))
        z_lo = (np.vstack([lo[0], a0u[0]]), np.concatenate([lo[1], a0u[1]]))
        z_hi = (np.vstack([hi[0], b0u[0]]), np.concatenate([hi[1], b0u[1]]))
        for j, (W, bias) in enumerate(model.layers[:-1]):
            ha, hb = _affine(W, bias, z_lo, z_hi)
            L, H = st.pre[j]
            pa, pb = pre_pt[j]
            act, dead = pa >= 0, pb < 0
            mixed = ~act & ~dead
            # rows only where the region's pre-bounds do not already imply them
            k = act & (L < 0)
            le(-ha[0][k], -ha[1][k], 0.0)                       # hat a >= 0
            k = mixed & (H > 0)
            le(ha[0][k], ha[1][k], 0.0)                         # hat a <= 0
            k = mixed & (L < 0)
            le(-hb[0][k], -hb[1][k], 0.0)                       # hat b >= 0
            k = dead & (H > 0)
            le(hb[0][k], hb[1][k], 0.0)                         # hat b <= 0
            on_a, on_b = act[:, None], (act | mixed)[:, None]
            z_lo = (np.where(on_a, ha[0], 0.0), np.where(act, ha[1], 0.0))
            z_hi = (np.where(on_b, hb[0], 0.0), np.where(act | mixed, hb[1], 0.0))
        W, bias = model.layers[-1]
        o_lo, o_hi = _affine(W, bias, z_lo, z_hi)
        lo = (o_lo[0], o_lo[1] - eps_x)                          # eq. mip_actual_reachable
        hi = (o_hi[0], o_hi[1] + eps_x)
        if i == 0:
            box0 = (lo, hi)
        le(-lo[0], -lo[1], -st.big_lo)                           # B_i inside X (and R_i)
        le(hi[0], hi[1], st.big_hi)
        # eq. mip_out_unsafe with the face fixed: the one separating the hint point's box the most
        act_slots = np.flatnonzero(st.active)
        if act_slots.size:
            o_l, o_h = st.obs_lo[act_slots], st.obs_hi[act_slots]
            sep = np.hstack([np.where(st.can_lo[act_slots], o_l - p_hi, -np.inf),
                             np.where(st.can_hi[act_slots], p_lo - o_h, -np.inf)])
            best = np.argmax(sep, axis=1)
            if not np.all(sep[np.arange(best.size), best] > 0):
                return None  # the plan does not decide a face: the MILP keeps that obstacle's binaries
            below, dim = best < n_x, best % n_x
            for k in range(best.size):
                d = dim[k]
                if below[k]:
                    le(hi[0][d:d + 1], hi[1][d:d + 1], o_l[k, d:d + 1])        # B_hi <= o_lo
                else:
                    le(-lo[0][d:d + 1], -lo[1][d:d + 1], -o_h[k, d:d + 1])     # B_lo >= o_hi
        lam_rows.append((lo, hi, st.x_ref))
    # objective: lambda_i >= |B_lo - r|, |B_hi - r| per dimension (eq. mip_objective)
    n_lam = N * n_x
    A_v = np.vstack(rows_A) if rows_A else np.zeros((0, nv))
    A = [np.hstack([A_v, np.zeros((A_v.shape[0], n_lam))])]
    b = [np.concatenate(rows_b) if rows_b else np.zeros(0)]
    for i, (blo, bhi, r) in enumerate(lam_rows):
        Lm = np.zeros((n_x, n_lam))
        Lm[:, i * n_x:(i + 1) * n_x] = -np.eye(n_x)
        for (M, c) in (blo, bhi):
            A.append(np.hstack([M, Lm]))
            b.append(r - c)                                      # M v + c - r <= lambda
            A.append(np.hstack([-M, Lm]))
            b.append(c - r)                                      # r - M v - c <= lambda
    c = np.concatenate([np.zeros(nv), np.tile(weights, N)])
    return PhaseLp(c=c, A=np.vstack(A), b=np.concatenate(b), lo=np.concatenate([ctrl_lo.reshape(-1), np.zeros(n_lam)]),
                   hi=np.concatenate([ctrl_hi.reshape(-1), np.full(n_lam, np.inf)]), n_v=nv, box0=box0)


class PhaseLpSolver:
    """HiGHS's dual simplex on ``PhaseLp`` (one Highs object, a fresh model per step)."""

    def __init__(self, tol: float, time_limit: float | None):
        import highspy

        from .highs_backend import _new_highs

        self._hp = highspy
        self.h = _new_highs(highspy)
        for k, v in (("output_flag", False), ("primal_feasibility_tolerance", tol),
                     ("dual_feasibility_tolerance", tol), ("threads", 1)):
            self.h.setOptionValue(k, v)
        if time_limit is not None:
            self.h.setOptionValue("time_limit", float(time_limit))

    def solve(self, lp: PhaseLp) -> SolveOutcome:
        import time

        t0 = time.perf_counter()
        h = self.h
        A = lp.A
        nz = A != 0.0
        m, n = A.shape
        indptr = np.zeros(m + 1, np.int32)
        np.cumsum(nz.sum(axis=1), out=indptr[1:])
        idx = np.nonzero(nz)
        h.clearModel()
        h.passModel(int(n), int(m), int(idx[0].size), 2, 1, 0.0, lp.c, lp.lo, lp.hi, np.full(m, -np.inf), lp.b,
                    indptr[:-1], idx[1].astype(np.int32), A[idx], np.zeros(n, np.int32))
        h.run()
        ms = (time.perf_counter() - t0) * 1e3
        status = h.getModelStatus()
        S = self._hp.HighsModelStatus
        if status == S.kOptimal:
            return SolveOutcome("optimal", np.array(h.getSolution().col_value), h.getObjectiveValue(), ms)
        if status in (S.kInfeasible, S.kUnboundedOrInfeasible):
            return SolveOutcome("infeasible", solver_ms=ms, message="the LP of the hint's phases is infeasible")
        if status == S.kTimeLimit:
            return SolveOutcome("timeout", solver_ms=ms, message="the LP of the hint's phases hit the time limit")
        return SolveOutcome("error", solver_ms=ms, message=f"HiGHS: {h.modelStatusToString(status)}")
