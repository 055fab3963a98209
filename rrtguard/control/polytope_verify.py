"""The proof of a polytope set's claim (``polytope``): one MILP per face, exact on the certificate's interval image.

For y in D = {H y <= h + |H| eps_y} and u(y) = u0 + K (y - x0), the certificate's box is the interval propagation
of [y -+ eps_y] x [u(y) -+ eps_u] (eq. mip_input_x / mip_input_u, then mip_struct_linear / relu, grown by eps_x).
Its ends are themselves a ReLU network of y:

    layer 1:   lo_1 = z - r,  hi_1 = z + r,   z = W_1 [y; u(y)] + b_1,   r = |W_1| [eps_y; eps_u]  (affine in y)
    layer i+1: lo = W+ relu(lo_i) + W- relu(hi_i) + b,   hi = W+ relu(hi_i) + W- relu(lo_i) + b

and the box lies in the half-space H_j x <= h_j iff H_j+ hi_L + H_j- lo_L + |H_j| eps_x <= h_j.  So each face is the
maximum of a ReLU network over a polytope: a MILP (big-M with bounds from LPs over D in the first layer and
intervals after it; a binary only for a neuron whose pre-activation changes sign over D).  In the last hidden
layer the objective's coefficient on relu(hi) is >= 0 and on relu(lo) <= 0 (products of like signs), so only the
side that could raise the maximum is constrained: relu(lo) by its convex hull (no binary), relu(hi) exactly --
a relaxation, so its optimum bounds the true maximum from above.  The face is proven when h_j minus HiGHS's dual
bound exceeds the separation (twice the guard's solver margin, which covers the tolerances as in
``certificate``).  Also proven: u(y) -+ eps_u in U over D (LPs).  HiGHS (highspy; LPs through scipy).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

__all__ = ["Proof", "verify", "lp_range", "obstacle_hits"]

_TOL = 1e-9


@dataclass(frozen=True)
class Proof:
    ok: bool
    slacks: np.ndarray        # per face: h_j - (upper bound of the face's maximum)
    control_slack: float      # least distance of u(y) -+ eps_u from U's faces over D
    seconds: float
    binaries: int             # per face MILP (the unstable neurons)
    reason: str               # "" when ok

    @property
    def slack(self) -> float:
        return float(min(self.slacks.min(initial=np.inf), self.control_slack))


def lp_range(c, H, g) -> tuple[float, float]:
    """min and max of c . y over {H y <= g} (HiGHS)."""
    free = [(None, None)] * H.shape[1]
    lo = linprog(c, A_ub=H, b_ub=g, bounds=free, method="highs")
    hi = linprog(-c, A_ub=H, b_ub=g, bounds=free, method="highs")
    if lo.status != 0 or hi.status != 0:
        raise ValueError(f"the polytope is empty or unbounded ({lo.message})")
    return float(lo.fun), float(-hi.fun)


def obstacle_hits(P, obstacles) -> list[int]:
    """Indices of the boxes that meet P (closed sets; one feasibility LP each).  A box counts as meeting P unless the
    LP proves P cap box empty (status 2): a numerical failure is a hit, so a caller that refuses P, or a goal, on a
    hit errs only towards refusing."""
    hits = []
    for i, o in enumerate(obstacles):
        r = linprog(np.zeros(P.H.shape[1]), A_ub=P.H, b_ub=P.h, bounds=list(zip(o.lower, o.upper, strict=True)),
                    method="highs")
        if r.status != 2:
            hits.append(i)
    return hits


def verify(model, P, separation: float | None = None) -> Proof:
    """Prove ``P``'s claim for ``model`` (module docstring); ``separation`` defaults to the set's own."""
    t0 = time.perf_counter()
    sep = P.separation if separation is None else float(separation)
    H, g = P.H, P.domain()
    n, m = P.state_box.dim, P.control_box.dim
    layers = model.layers
    W1, b1 = layers[0]
    # u(y) = u0 + K (y - x0): z = W1x y + W1u (u0 - K x0 + K y) + b1
    Z = W1[:, :n] + W1[:, n:] @ P.K
    zc = b1 + W1[:, n:] @ (P.u0 - P.K @ P.x0)
    r = np.abs(W1[:, :n]) @ P.eps_y + np.abs(W1[:, n:]) @ P.eps_u
    # the witness in U, over D
    cslack = np.inf
    for k in range(m):
        lo, hi = lp_range(P.K[k], H, g)
        off = P.u0[k] - P.K[k] @ P.x0
        cslack = min(cslack, off + lo - P.eps_u[k] - P.control_box.lower[k],
                     P.control_box.upper[k] - (off + hi + P.eps_u[k]))
    # first-layer pre-activation ranges over D (exact, LPs), then intervals
    zl, zu = np.empty(len(zc)), np.empty(len(zc))
    for j in range(len(zc)):
        zl[j], zu[j] = lp_range(Z[j], H, g)
    pad = 1e-7 * (1.0 + np.maximum(np.abs(zl), np.abs(zu)))   # the LPs' tolerance: big-M never too tight
    zl, zu = zl - pad, zu + pad
    ranges = [(zl + zc - r, zu + zc + r)]   # (lowest lo, highest hi) of each hidden layer's pre-activations
    for W, b in layers[1:-1]:
        a_lo, a_hi = np.maximum(ranges[-1][0], 0.0), np.maximum(ranges[-1][1], 0.0)
        Wp, Wn = np.maximum(W, 0), np.minimum(W, 0)
        ranges.append((Wp @ a_lo + Wn @ a_hi + b, Wp @ a_hi + Wn @ a_lo + b))
    builder = _Builder(n, H, g, Z, zc, r, layers, ranges)
    slacks = np.empty(len(H))
    for j in range(len(H)):
        slacks[j] = P.h[j] - builder.face_max(H[j], P.eps_x)
    bad = np.flatnonzero(~(slacks > sep))
    reason = ""
    if bad.size:
        reason = (f"{bad.size} of {len(H)} faces not proven (worst slack {slacks.min():.3g} <= separation {sep:.3g}, "
                  f"face {int(np.argmin(slacks))})")
    elif not cslack > sep:
        reason = f"the witness leaves U (slack {cslack:.3g} <= separation {sep:.3g})"
    return Proof(not reason, slacks, float(cslack), time.perf_counter() - t0, builder.binaries, reason)


def _max_bound(cost, A, rlo, rhi, lb, ub, integ) -> float:
    """An upper bound of max -cost.z over the rows: HiGHS (the guard's tolerances, zero gap), its dual bound, solved
    with presolve on and off and the larger kept (HiGHS at tight tolerances has pruned feasible regions before:
    ``backends.highs``; a second search path guards the proof against that)."""
    import highspy
    from scipy.sparse import csc_matrix

    from .backends.highs import SolverOptions, highs_options, new_highs

    M = csc_matrix(A)
    best = -np.inf
    for presolve in ("on", "off"):
        h = new_highs(highspy)
        h.setOptionValue("output_flag", False)
        for k, v in highs_options(SolverOptions(), int(integ.sum())).items():
            if k != "presolve":
                h.setOptionValue(k, v)
        h.setOptionValue("presolve", presolve)
        h.passModel(int(A.shape[1]), int(A.shape[0]), int(M.nnz), 1, 1, 0.0, cost, lb, ub, rlo, rhi,
                    M.indptr[:-1].astype(np.int32), M.indices.astype(np.int32), M.data, integ.astype(np.int32))
        h.run()
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            raise ValueError(f"a face MILP did not solve: {h.modelStatusToString(h.getModelStatus())}")
        info = h.getInfo()
        low = float(info.mip_dual_bound) if integ.any() else float(info.objective_function_value)
        best = max(best, -min(low, float(info.objective_function_value)))
    return float(best)


class _Builder:
    """The face MILPs share everything but the objective (and the last hidden layer's one-sided rows)."""

    def __init__(self, n, H, g, Z, zc, r, layers, ranges):
        self.n, self.layers, self.ranges = n, layers, ranges
        self.H, self.g, self.Z, self.zc, self.r = H, g, Z, zc, r
        sizes = [len(zc)] + [len(b) for _, b in layers[1:-1]]
        # variables: y (n), then per hidden layer: a = relu(lo) (h), c = relu(hi) (h), da (h), dc (h)
        self.offsets, k = [], n
        for s in sizes:
            self.offsets.append(k)
            k += 4 * s
        self.nvar, self.sizes = k, sizes
        self.binaries = 0

    def face_max(self, Hj, eps_x) -> float:
        n, nv, L = self.n, self.nvar, len(self.sizes)
        rows, rlo, rhi = [], [], []
        lb, ub, integ = np.full(nv, -np.inf), np.full(nv, np.inf), np.zeros(nv)

        def add(terms, lo, hi):   # terms: (index or slice, coefficient) pairs, summed
            v = np.zeros(nv)
            for i, c in terms:
                v[i] += c
            rows.append(v)
            rlo.append(lo)
            rhi.append(hi)

        for k in range(len(self.H)):
            add([(slice(0, n), self.H[k])], -np.inf, self.g[k])
        W_out, b_out = self.layers[-1]
        Hp, Hn = np.maximum(Hj, 0), np.minimum(Hj, 0)
        Wp, Wn = np.maximum(W_out, 0), np.minimum(W_out, 0)
        alpha, beta = Hp @ Wp + Hn @ Wn, Hp @ Wn + Hn @ Wp       # on c = relu(hi) (>= 0), a = relu(lo) (<= 0)
        const = Hp @ b_out + Hn @ b_out + np.abs(Hj) @ eps_x
        cost = np.zeros(nv)
        nbin = 0
        for li in range(L):
            s, o = self.sizes[li], self.offsets[li]
            ia, ic, ida, idc = (slice(o + q * s, o + (q + 1) * s) for q in range(4))
            lo_min, hi_max = self.ranges[li]
            last = li == L - 1
            for q in range(s):
                for side, iv, idv in (("lo", ia.start + q, ida.start + q), ("hi", ic.start + q, idc.start + q)):
                    # pre-activation of this side as (var, coef) terms + constant, and its range
                    coef, c0 = self._pre(li, q, side)
                    pl = lo_min[q] if side == "lo" else self._lowest_hi(li, q)
                    pu = hi_max[q] if side == "hi" else self._highest_lo(li, q)
                    lb[idv], ub[idv] = 0, 0
                    lb[iv], ub[iv] = 0.0, max(pu, 0.0)
                    if pu <= 0:
                        continue                            # relu = 0
                    need_upper = not last or side == "hi"   # the side that could raise the maximum
                    need_lower = not last or side == "lo"
                    if pl >= 0:                              # relu = the pre-activation (affine)
                        if need_lower:
                            add(coef + [(iv, -1.0)], -np.inf, -c0)      # v >= pre
                        if need_upper:
                            add(coef + [(iv, -1.0)], -c0, np.inf)       # v <= pre
                        continue
                    if need_lower:
                        add(coef + [(iv, -1.0)], -np.inf, -c0)          # v >= pre (and v >= 0)
                    if need_upper:                          # v <= pre - pl (1 - d),  v <= pu d
                        integ[idv], ub[idv] = 1, 1
                        nbin += 1
                        add(coef + [(iv, -1.0), (idv, pl)], pl - c0, np.inf)
                        add([(iv, 1.0), (idv, -pu)], -np.inf, 0.0)
            if last:
                cost[ic] = -alpha
                cost[ia] = -beta
        self.binaries = max(self.binaries, nbin)
        return _max_bound(cost, np.array(rows), np.array(rlo), np.array(rhi), lb, ub, integ) + const

    # pre-activations: layer 0 from y (affine), later layers from the previous layer's a and c
    def _pre(self, li, q, side):
        n = self.n
        if li == 0:
            sign = -1.0 if side == "lo" else 1.0
            return [(slice(0, n), self.Z[q])], self.zc[q] + sign * self.r[q]
        W, b = self.layers[li]
        s, o = self.sizes[li - 1], self.offsets[li - 1]
        ia, ic = slice(o, o + s), slice(o + s, o + 2 * s)
        Wp, Wn = np.maximum(W[q], 0), np.minimum(W[q], 0)
        if side == "lo":
            return [(ia, Wp), (ic, Wn)], b[q]
        return [(ic, Wp), (ia, Wn)], b[q]

    def _lowest_hi(self, li, q):   # the lowest value the 'hi' side can take (for its big-M)
        if li == 0:
            return self.ranges[0][0][q] + 2 * self.r[q]
        return self.ranges[li][0][q]

    def _highest_lo(self, li, q):   # the highest value the 'lo' side can take
        if li == 0:
            return self.ranges[0][1][q] - 2 * self.r[q]
        return self.ranges[li][1][q]
