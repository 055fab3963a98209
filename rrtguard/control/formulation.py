"""The horizon-one MILP of the paper's eq. (mip) in solver-neutral sparse form (rows l <= A z <= h, bounds, integrality).

One function, ``assemble(spec, step)``, writes the whole model for one guard step.  Its sparsity pattern
depends only on the ``MilpSpec`` (network, encoding, number of obstacle slots), never on the step data,
so a backend can build its problem once and change only numbers per step (cvxpy Parameters, or a
fresh highspy model with the same layout).  Entries whose value depends on the step are flagged
(``param``) so the cvxpy backend knows which coefficients must be Parameters.

Encodings (all give the same optimal value; only their size differs):

* ``paper``: the paper as printed: pre-bounds over all of X x U (Sec. 3.2), three binaries per neuron
  with delta-- + delta-+ + delta++ = 1 (eq. mip_struct_relu), the four big-M rows per obstacle dimension
  (eq. mip_out_unsafe), a0 <= b0 and hat a <= hat b rows.
* ``tight``: per-step pre-bounds over [measured box] x U (sound: interval propagation is monotone in its
  input box and every admissible input box lies inside it); a neuron stable there needs no binary;
  an unstable one needs two (delta++ = [hat a >= 0], delta-+ + delta++ = [hat b >= 0]; the paper's third
  is their complement, errata); obstacle dimensions in which no reachable box can be separated keep no
  binaries; big-M values from the per-step reachable box; two valid cuts on the control clip (its chords,
  and "not clipped at both ends" when U is wider than 2 eps_u) tighten the LP relaxation.  The MILP box
  is exact.  (The guard also tightens the per-step pre-bounds of deeper nets by cells of U.)
* ``fast``: ``tight`` with b_i >= max(0, hat b_i) relaxed to b_i >= 0, b_i >= hat b_i (no binary):
  widening an upper bound only widens the output box (interval propagation is monotone), which can
  only worsen the objective (eq. mip_objective) and the constraints, so the optimum is unchanged; the
  MILP box may then be slack, which is why the guard reports the certificate's box.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model import ReluMLP

__all__ = ["ENCODINGS", "MilpSpec", "StepData", "MilpData", "assemble"]

ENCODINGS = ("fast", "tight", "paper")
CLIP_CUTS = True  # the chord / exclusivity cuts on the control clip (per-step encodings); see assemble


@dataclass
class MilpSpec:
    """Everything fixed at build time (the layout of the model)."""

    model: ReluMLP
    u_lo: np.ndarray
    u_hi: np.ndarray
    eps_x: np.ndarray
    eps_u: np.ndarray
    weights: np.ndarray
    encoding: str
    n_slots: int
    compact: bool = False  # substitute stable neurons out (layout then depends on the step: highspy only)

    @property
    def n_x(self) -> int:
        return self.eps_x.size

    @property
    def n_u(self) -> int:
        return self.eps_u.size


@dataclass
class StepData:
    """Per-step numbers: the measured state box, the reference, the neuron pre-bounds in force, the
    box every next-state box must stay in (``big``: X shrunk by the solver margin, intersected with the
    reachable box for the per-step encodings) and the obstacle slots (already grown by the margin)."""

    a0x: np.ndarray
    b0x: np.ndarray
    x_ref: np.ndarray
    pre: list            # [(L_i, H_i)] for each hidden layer
    big_lo: np.ndarray
    big_hi: np.ndarray
    obs_lo: np.ndarray   # (n_slots, n_x)
    obs_hi: np.ndarray
    active: np.ndarray   # (n_slots,) bool; inactive slots are switched off by bounds/rhs only
    can_lo: np.ndarray   # (n_slots, n_x) bool: the box may lie below the obstacle in this dim
    can_hi: np.ndarray   # (n_slots, n_x) bool: the box may lie above


@dataclass
class MilpData:
    """min c.z  s.t.  row_lo <= A z <= row_hi, col_lo <= z <= col_hi, z_j integer for j in ``integer``."""

    n_col: int
    c: np.ndarray
    col_lo: np.ndarray
    col_hi: np.ndarray
    integer: np.ndarray      # bool per column
    indptr: np.ndarray       # CSR
    indices: np.ndarray
    values: np.ndarray
    param: np.ndarray        # bool per nonzero: value depends on the step
    row_lo: np.ndarray
    row_hi: np.ndarray
    sense: np.ndarray        # per row: 0 '=', 1 '<=', 2 '>='
    cols: dict = field(default_factory=dict)   # named column index arrays (u, x_lo, x_hi, ...)
    blocks: dict = field(default_factory=dict)  # tagged blocks of the builder (``CompactTemplate``)

    @property
    def n_row(self) -> int:
        return self.row_lo.size

    def n_free_binaries(self) -> int:
        """Binaries the solver must branch on (integer columns not fixed by their bounds)."""
        return int(np.count_nonzero(self.integer & (self.col_lo < self.col_hi)))


_EQ, _LE, _GE = 0, 1, 2
_ROW_PM = np.array([1.0, -1.0])
_ROW_PP = np.array([1.0, 1.0])


def _cs(*cols):
    """Column stack of 1-D arrays / scalars (np.c_ is ~10x slower for the many tiny blocks here)."""
    n = next(np.size(c) for c in cols if np.ndim(c))
    out = np.empty((n, len(cols)))
    for k, c in enumerate(cols):
        out[:, k] = c
    return out


def _ci(*cols):
    """Column stack of index arrays (np.stack costs more than the copies for these tiny blocks)."""
    out = np.empty((cols[0].size, len(cols)), dtype=np.result_type(*cols))
    for k, c in enumerate(cols):
        out[:, k] = c
    return out


class _Builder:
    def __init__(self):
        self.n = 0
        self.lo, self.hi, self.int_, self.sizes = [], [], [], []
        self.r_cols, self.r_vals, self.r_par, self.r_m, self.r_k = [], [], [], [], []
        self.rhs, self.sense = [], []  # per block: rhs (m,), sense (expanded per row in ``finish``)
        self.n_rows = self.n_nz = 0
        self.tags = {}  # tag -> column indices (var) or (first row, rows, entries per row, first entry) (rows)

    def var(self, lo, hi, integer=False, tag=None) -> np.ndarray:
        lo = np.asarray(lo, dtype=np.float64).reshape(-1)
        hi = np.asarray(hi, dtype=np.float64).reshape(-1)
        idx = np.arange(self.n, self.n + lo.size)
        self.n += lo.size
        self.lo.append(lo)
        self.hi.append(hi)
        self.int_.append(integer)
        self.sizes.append(lo.size)
        if tag is not None:
            self.tags[tag] = idx
        return idx

    def rows(self, cols, vals, sense, rhs, param=None, tag=None):
        """m rows of k entries each: sum_k vals[r, k] z[cols[r, k]] (sense) rhs[r]."""
        m, k = cols.shape
        if tag is not None:
            self.tags[tag] = (self.n_rows, m, k, self.n_nz)
        if m == 0:
            return
        self.n_rows += m
        self.n_nz += m * k
        vals = np.asarray(vals, dtype=np.float64)
        if vals.shape != cols.shape:
            v = np.empty(cols.shape)
            v[...] = vals
            vals = v
        self.r_cols.append(cols.reshape(-1))
        self.r_vals.append(vals.reshape(-1))
        self.r_par.append(None if param is None else
                          np.broadcast_to(np.asarray(param, bool), cols.shape).reshape(-1))
        self.r_m.append(m)
        self.r_k.append(k)
        rhs = np.asarray(rhs, dtype=np.float64)
        self.rhs.append(rhs if rhs.shape == (m,) else np.full(m, rhs))
        self.sense.append(sense)

    def finish(self, c, cols) -> MilpData:
        cnt = np.repeat(np.array(self.r_k, dtype=np.int64), self.r_m)
        sense = np.repeat(np.array(self.sense, dtype=np.int64), self.r_m)
        rhs = np.concatenate(self.rhs)
        param = np.zeros(self.n_nz, bool)
        z = 0
        for p, m, k in zip(self.r_par, self.r_m, self.r_k):
            if p is not None:
                param[z:z + m * k] = p
            z += m * k
        row_lo = np.where(sense == _LE, -np.inf, rhs)
        row_hi = np.where(sense == _GE, np.inf, rhs)
        indptr = np.zeros(cnt.size + 1, dtype=np.int64)
        np.cumsum(cnt, out=indptr[1:])
        return MilpData(n_col=self.n, c=c, col_lo=np.concatenate(self.lo), col_hi=np.concatenate(self.hi),
                        integer=np.repeat(np.array(self.int_, dtype=bool), self.sizes), indptr=indptr,
                        indices=np.concatenate(self.r_cols), values=np.concatenate(self.r_vals), param=param,
                        row_lo=row_lo, row_hi=row_hi, sense=sense, cols=cols, blocks=self.tags)


def _affine_rows(B: _Builder, W, bias, out_cols, lo_cols, hi_cols, const_lo, const_hi, upper: bool, tag=None):
    """Rows out = W+ lo + W- hi + bias (``upper``: W+ hi + W- lo + bias), eq. mip_struct_linear / mip_struct_out.

    The input vector's first entries may be constants (the measured state box, eq. mip_input_x): they
    move to the right-hand side, which is why those rows have step-dependent rhs but a fixed pattern.
    """
    n_const = const_lo.size
    Wc, Wv = W[:, :n_const], W[:, n_const:]
    pos = Wv >= 0
    m, nv = Wv.shape
    cols = np.empty((m, nv + 1), dtype=np.result_type(out_cols, lo_cols, hi_cols))  # [out | inputs]
    cols[:, 0] = out_cols
    if upper:
        np.copyto(cols[:, 1:], np.where(pos, hi_cols[None, :], lo_cols[None, :]))
    else:
        np.copyto(cols[:, 1:], np.where(pos, lo_cols[None, :], hi_cols[None, :]))
    vals = np.empty((m, nv + 1))
    vals[:, 0] = 1.0
    np.negative(Wv, out=vals[:, 1:])
    if not n_const:
        const = np.zeros(m)
    elif upper:
        const = np.maximum(Wc, 0) @ const_hi + np.minimum(Wc, 0) @ const_lo
    else:
        const = np.maximum(Wc, 0) @ const_lo + np.minimum(Wc, 0) @ const_hi
    B.rows(cols, vals, _EQ, bias + const, tag=tag)


def _compact_relu(B: _Builder, enc, W, bias, L, H, lo_cols, hi_cols, const_lo, const_hi, i=0):
    """One hidden layer with stable neurons substituted out (the highspy backend's layout; it may change
    per step): an inactive neuron (H <= 0) is the constant 0 and gets no variable; an active one (L >= 0)
    is its own pre-activation interval (a = hat a, b = hat b); only unstable ones get ReLU rows and binaries
    (eq. mip_struct_relu, two binaries in ``tight``, one in ``fast``)."""
    n = W.shape[0]
    on, off = L >= 0, H <= 0
    live = np.flatnonzero(~off)
    ah = B.var(L[live], H[live], tag=("ah", i))
    bh = B.var(L[live], H[live], tag=("bh", i))
    _affine_rows(B, W[live], bias[live], ah, lo_cols, hi_cols, const_lo, const_hi, upper=False, tag=("aff_lo", i))
    _affine_rows(B, W[live], bias[live], bh, lo_cols, hi_cols, const_lo, const_hi, upper=True, tag=("aff_hi", i))
    a = np.zeros(n, dtype=np.int64)  # dead entries point at column 0 with weight 0 in the next layer
    b = np.zeros(n, dtype=np.int64)
    act = on[live]
    a[live[act]], b[live[act]] = ah[act], bh[act]
    un = ~act
    if un.any():
        Lu, Hu, ahu, bhu = L[live][un], H[live][un], ah[un], bh[un]
        m = Lu.size
        au = B.var(np.zeros(m), Hu, tag=("au", i))
        bu = B.var(np.zeros(m), Hu, tag=("bu", i))
        B.rows(_ci(au, ahu), _ROW_PM, _GE, 0.0)                          # a >= hat a
        B.rows(_ci(bu, bhu), _ROW_PM, _GE, 0.0)                          # b >= hat b
        dA = B.var(np.zeros(m), np.ones(m), integer=True)                # [hat a >= 0]
        B.rows(_ci(au, ahu, dA), _cs(1.0, -1.0, -Lu), _LE, -Lu, tag=("hA", i))  # a <= hat a - L(1 - dA)
        B.rows(_ci(au, dA), _cs(1.0, -Hu), _LE, 0.0, tag=("HdA", i))            # a <= H dA
        if enc == "tight":
            dB = B.var(np.zeros(m), np.ones(m), integer=True)            # [hat b >= 0]
            B.rows(_ci(bu, bhu, dB), _cs(1.0, -1.0, -Lu), _LE, -Lu, tag=("hB", i))
            B.rows(_ci(bu, dB), _cs(1.0, -Hu), _LE, 0.0, tag=("HdB", i))
            B.rows(_ci(dA, dB), _ROW_PM, _LE, 0.0)
        a[live[un]], b[live[un]] = au, bu
    return a, b, off


def assemble(spec: MilpSpec, step: StepData) -> MilpData:
    """The MILP of eq. (mip) for one step in the chosen encoding (see the module docstring)."""
    enc = spec.encoding
    paper = enc == "paper"
    n_x, n_u = spec.n_x, spec.n_u
    u_lo, u_hi, eps_u = spec.u_lo, spec.u_hi, spec.eps_u
    B = _Builder()

    # --- input box, eq. mip_input_x (constants) and mip_input_u (Prop. 1) -----------------------------
    u = B.var(u_lo, u_hi)
    a0u = B.var(u_lo, u_hi)
    b0u = B.var(u_lo, u_hi)
    M = np.maximum(eps_u, u_hi - u_lo - eps_u)
    if paper:
        da_lo = db_lo = np.zeros(n_u)
        da_hi = db_hi = np.ones(n_u)
    else:  # with no actuator disturbance the clip is the identity: fix the binaries
        free = (eps_u > 0).astype(float)
        da_lo = db_lo = np.zeros(n_u)
        da_hi = db_hi = free
    da = B.var(da_lo, da_hi, integer=True)
    db = B.var(db_lo, db_hi, integer=True)
    B.rows(_ci(a0u, u), _ROW_PM, _GE, -eps_u)                     # a0 >= u - eps
    B.rows(_ci(a0u, da), _cs(1.0, M), _LE, u_lo + M)       # a0 <= u_lo + M(1 - da)
    B.rows(_ci(a0u, u, da), _cs(1.0, -1.0, -M), _LE, -eps_u)  # a0 <= u - eps + M da
    B.rows(_ci(b0u, u), _ROW_PM, _LE, eps_u)                      # b0 <= u + eps
    B.rows(_ci(b0u, db), _cs(1.0, -M), _GE, u_hi - M)      # b0 >= u_hi - M(1 - db)
    B.rows(_ci(b0u, u, db), _cs(1.0, -1.0, M), _GE, eps_u)    # b0 >= u + eps - M db
    if paper:
        B.rows(_ci(a0u, b0u), _ROW_PM, _LE, 0.0)                  # a0 <= b0
    elif CLIP_CUTS:
        # valid cuts (they hold at every integer point, so the optimum is unchanged) that tighten the
        # LP relaxation: max(u_lo, u - eps) is convex, so it lies below its chord over U, and
        # min(u_hi, u + eps) above its chord; both clips at once need U narrower than 2 eps
        w = u_hi - u_lo
        j = np.flatnonzero(w > 0)
        s_a = (w[j] - eps_u[j]) / w[j]
        B.rows(_ci(a0u[j], u[j]), _cs(1.0, -s_a), _LE, u_lo[j] - s_a * u_lo[j])
        B.rows(_ci(b0u[j], u[j]), _cs(1.0, -s_a), _GE, u_lo[j] + eps_u[j] - s_a * u_lo[j])
        j2 = np.flatnonzero(w > 2 * eps_u)
        B.rows(_ci(da[j2], db[j2]), _ROW_PP, _LE, 1.0)

    # --- hidden layers, eq. mip_struct_linear and mip_struct_relu (Prop. 2) ---------------------------
    lo_cols, hi_cols = a0u, b0u
    const_lo, const_hi = step.a0x, step.b0x
    layers = spec.model.layers
    dead = None  # compact: inputs of the current layer that are the constant 0 (inactive neurons)
    for i, (W, bias) in enumerate(layers[:-1]):
        L, H = step.pre[i]
        n = W.shape[0]
        if dead is not None:
            W = np.where(dead[None, :], 0.0, W)  # zero entries are dropped by the backend
        if spec.compact and not paper:
            lo_cols, hi_cols, dead = _compact_relu(B, enc, W, bias, L, H, lo_cols, hi_cols, const_lo, const_hi, i)
            const_lo = const_hi = np.zeros(0)
            continue
        ah = B.var(L, H)
        bh = B.var(L, H)
        _affine_rows(B, W, bias, ah, lo_cols, hi_cols, const_lo, const_hi, upper=False)
        _affine_rows(B, W, bias, bh, lo_cols, hi_cols, const_lo, const_hi, upper=True)
        a = B.var(np.maximum(L, 0), np.maximum(H, 0))
        b = B.var(np.maximum(L, 0), np.maximum(H, 0))
        one = np.ones(n)
        B.rows(_ci(a, ah), _ROW_PM, _GE, 0.0)                     # a >= hat a
        B.rows(_ci(b, bh), _ROW_PM, _GE, 0.0)                     # b >= hat b
        if paper:
            dmm = B.var(np.zeros(n), one, integer=True)
            dmp = B.var(np.zeros(n), one, integer=True)
            dpp = B.var(np.zeros(n), one, integer=True)
            B.rows(_ci(a, ah, dmm, dmp), _cs(1.0, -1.0, L, L), _LE, 0.0)   # a <= hat a - L(d-- + d-+)
            B.rows(_ci(a, dpp), _cs(1.0, -H), _LE, 0.0)                     # a <= H d++
            B.rows(_ci(b, bh, dmm), _cs(1.0, -1.0, L), _LE, 0.0)           # b <= hat b - L d--
            B.rows(_ci(b, dmp, dpp), _cs(1.0, -H, -H), _LE, 0.0)           # b <= H (d-+ + d++)
            B.rows(_ci(a, b), _ROW_PM, _LE, 0.0)                          # a <= b
            B.rows(_ci(ah, bh), _ROW_PM, _LE, 0.0)                        # hat a <= hat b
            B.rows(_ci(dmm, dmp, dpp), [1.0, 1.0, 1.0], _EQ, 1.0)
        else:
            # stable neurons over the per-step input box: binaries fixed by their bounds (no branching)
            on = L >= 0
            off = H <= 0
            d_lo = on.astype(float)
            d_hi = (~off).astype(float)
            dA = B.var(d_lo, d_hi, integer=True)                                # [hat a >= 0]
            par = np.array([[False, False, True]])
            B.rows(_ci(a, ah, dA), _cs(1.0, -1.0, -L), _LE, -L, par)        # a <= hat a - L(1 - dA)
            B.rows(_ci(a, dA), _cs(1.0, -H), _LE, 0.0, par[:, 1:])          # a <= H dA
            if enc == "tight":
                dB = B.var(d_lo, d_hi, integer=True)                            # [hat b >= 0]
                B.rows(_ci(b, bh, dB), _cs(1.0, -1.0, -L), _LE, -L, par)    # b <= hat b - L(1 - dB)
                B.rows(_ci(b, dB), _cs(1.0, -H), _LE, 0.0, par[:, 1:])      # b <= H dB
                B.rows(_ci(dA, dB), _ROW_PM, _LE, 0.0)                    # hat a >= 0 implies hat b >= 0
        lo_cols, hi_cols = a, b
        const_lo = const_hi = np.zeros(0)

    # --- output box grown by eps_x inside X, eq. mip_struct_out and mip_actual_reachable (Prop. 3) -----
    W, bias = layers[-1]
    if dead is not None:
        W = np.where(dead[None, :], 0.0, W)
    x_lo = B.var(step.big_lo, step.big_hi, tag="x_lo")
    x_hi = B.var(step.big_lo, step.big_hi, tag="x_hi")
    _affine_rows(B, W, bias - spec.eps_x, x_lo, lo_cols, hi_cols, const_lo, const_hi, upper=False, tag="out_lo")
    _affine_rows(B, W, bias + spec.eps_x, x_hi, lo_cols, hi_cols, const_lo, const_hi, upper=True, tag="out_hi")

    # --- obstacles, eq. mip_out_unsafe: per slot and dimension d1 = "box below", d2 = "box above" -----
    K = spec.n_slots
    if K:
        big_lo, big_hi = step.big_lo[None, :], step.big_hi[None, :]
        act = step.active[:, None]
        if paper:
            d1_hi = d2_hi = np.broadcast_to(act, (K, n_x)).astype(float)
        else:
            d1_hi = (step.can_lo & act).astype(float)
            d2_hi = (step.can_hi & act).astype(float)
        d1 = B.var(np.zeros(K * n_x), d1_hi.reshape(-1), integer=True, tag="d1").reshape(K, n_x)
        d2 = B.var(np.zeros(K * n_x), d2_hi.reshape(-1), integer=True, tag="d2").reshape(K, n_x)
        d1f, d2f = d1.reshape(-1), d2.reshape(-1)
        xl = np.broadcast_to(x_lo, (K, n_x)).reshape(-1)
        xh = np.broadcast_to(x_hi, (K, n_x)).reshape(-1)
        olo = step.obs_lo.reshape(-1)
        ohi = step.obs_hi.reshape(-1)
        blo = np.broadcast_to(big_lo, (K, n_x)).reshape(-1)
        bhi = np.broadcast_to(big_hi, (K, n_x)).reshape(-1)
        p = np.array([[False, True]])
        # x_hi <= big_hi + (o_lo - big_hi) d1 ;  x_lo >= big_lo + (o_hi - big_lo) d2
        B.rows(_ci(xh, d1f), _cs(1.0, -(olo - bhi)), _LE, bhi, p, tag="obs_hi")
        B.rows(_ci(xl, d2f), _cs(1.0, -(ohi - blo)), _GE, blo, p, tag="obs_lo")
        if paper:  # the printed form also pins the box against the obstacle when d = 0 (redundant)
            B.rows(_ci(xh, d1f), _cs(1.0, olo - blo), _GE, olo, p)
            B.rows(_ci(xl, d2f), _cs(1.0, ohi - bhi), _LE, ohi, p)
        B.rows(_ci(d1f, d2f), _ROW_PP, _LE, 1.0)
        B.rows(np.hstack([d1, d2]), 1.0, _GE, step.active.astype(float), tag="cover")

    # --- objective, eq. mip_objective: lambda >= |x_lo - x_ref|, |x_hi - x_ref| ------------------------
    lam_hi = np.maximum(np.abs(step.big_hi - step.x_ref), np.abs(step.big_lo - step.x_ref)) + 1.0
    lam = B.var(np.zeros(n_x), lam_hi, tag="lam")
    xr = step.x_ref
    for q, xc in enumerate((x_lo, x_hi)):
        B.rows(_ci(lam, xc), _ROW_PM, _GE, -xr, tag=("obj_m", q))
        B.rows(_ci(lam, xc), _ROW_PP, _GE, xr, tag=("obj_p", q))
    c = np.zeros(B.n)
    c[lam] = spec.weights
    return B.finish(c, {"u": u, "x_lo": x_lo, "x_hi": x_hi, "lam": lam})


# --- per-layout cache of the compact (highspy) model ----------------------------------------------------
# The compact layout depends on the step only through which neurons are stable (inactive / active) and the
# number of obstacle slots.  For a layout seen before, ``CompactTemplate.fill`` writes the step's numbers
# into the stored structure instead of rebuilding it; the arrays it gives are bit for bit those of
# ``assemble`` with exact zeros dropped (what the highspy backend passes), which the template checks on
# the step it is built from.  A step-dependent coefficient that is exactly zero (an obstacle face on the
# edge of the shrunk X) is dropped per step.


def layout_key(spec: MilpSpec, step: StepData):
    """The key of the compact layout of this step, or None when the layout is not cached (paper, fixed)."""
    if not spec.compact or spec.encoding == "paper":
        return None
    key = [spec.encoding, CLIP_CUTS, spec.n_slots, spec.n_x]
    for L, H in step.pre:
        key.append((L >= 0).tobytes())
        key.append((H <= 0).tobytes())
    return tuple(key)


def _fill_affine_rhs(rl, rh, Wp, Wn, b_lo, b_hi, s_lo, s_hi, step) -> None:
    """Equality right-hand sides of an affine layer fed by the measured box's constant state part:
    lower rows get b_lo + W+ a0x + W- b0x, upper rows b_hi + W+ b0x + W- a0x (eq. mip_struct_linear)."""
    r = b_lo + (Wp @ step.a0x + Wn @ step.b0x)
    rl[s_lo] = r
    rh[s_lo] = r
    r = b_hi + (Wp @ step.b0x + Wn @ step.a0x)
    rl[s_hi] = r
    rh[s_hi] = r


class CompactTemplate:
    """The structure of one compact layout and the positions of its step-dependent numbers."""

    def __init__(self, spec: MilpSpec, step: StepData, d: MilpData):
        blk = d.blocks
        self.n_col, self.c, self.integer, self.sense, self.cols = d.n_col, d.c, d.integer, d.sense, d.cols
        self.col_lo, self.col_hi, self.row_lo, self.row_hi = d.col_lo, d.col_hi, d.row_lo, d.row_hi
        self.tight = spec.encoding == "tight"
        self.ok = True

        def rsl(tag):
            r0, m, _, _ = blk[tag]
            return slice(r0, r0 + m)

        def vpos(tag, entry):  # step-dependent entries (positions in d.values)
            r0, m, k, z0 = blk[tag]
            return z0 + k * np.arange(m) + entry

        def csl(tag):
            idx = blk[tag]
            return slice(int(idx[0]), int(idx[0]) + idx.size) if idx.size else slice(0, 0)

        vp = []
        self.layers = []
        layers = spec.model.layers
        for i, (L, H) in enumerate(step.pre):
            live = np.flatnonzero(~(H <= 0))
            on = (L >= 0)[live]
            lay = {"live": live, "ah": csl(("ah", i)), "bh": csl(("bh", i)), "aff": None, "un": None}
            if i == 0:  # the only layer whose inputs include the measured state (constants)
                W, bias = layers[0]
                Wc = W[live][:, :spec.n_x]
                lay["aff"] = (np.maximum(Wc, 0), np.minimum(Wc, 0), bias[live], rsl(("aff_lo", i)),
                              rsl(("aff_hi", i)))
            if not on.all():
                un = live[~on]
                lay["un"] = (un, csl(("au", i)), csl(("bu", i)), rsl(("hA", i)),
                             rsl(("hB", i)) if self.tight else None)
                vp += [vpos(("hA", i), 2), vpos(("HdA", i), 1)]
                if self.tight:
                    vp += [vpos(("hB", i), 2), vpos(("HdB", i), 1)]
            self.layers.append(lay)
        self.out = None
        if not step.pre:  # no hidden layer: the output rows carry the constants
            W, bias = layers[-1]
            Wc = W[:, :spec.n_x]
            self.out = (np.maximum(Wc, 0), np.minimum(Wc, 0), bias - spec.eps_x, bias + spec.eps_x,
                        rsl("out_lo"), rsl("out_hi"))
        self.x_lo, self.x_hi, self.lam = csl("x_lo"), csl("x_hi"), csl("lam")
        self.K = spec.n_slots
        if self.K:
            self.d1, self.d2 = csl("d1"), csl("d2")
            self.obs_hi, self.obs_lo, self.cover = rsl("obs_hi"), rsl("obs_lo"), rsl("cover")
            vp += [vpos("obs_hi", 1), vpos("obs_lo", 1)]
        self.obj = [rsl(("obj_m", 0)), rsl(("obj_p", 0)), rsl(("obj_m", 1)), rsl(("obj_p", 1))]
        vp = np.concatenate(vp) if vp else np.zeros(0, dtype=np.int64)
        # exact zeros are dropped, except in step-dependent entries (``fill`` drops those per step)
        keep = d.values != 0.0
        keep[vp] = True
        rows = np.repeat(np.arange(d.n_row), np.diff(d.indptr))[keep]
        self.row_of, self.n_row = rows, d.n_row
        self.indptr = np.zeros(d.n_row + 1, dtype=np.int64)
        np.cumsum(np.bincount(rows, minlength=d.n_row), out=self.indptr[1:])
        self.indices, self.param, self.values = d.indices[keep], d.param[keep], d.values[keep]
        self.vpos = (np.cumsum(keep) - 1)[vp]  # their positions among the kept entries
        # the template must reproduce the step it was built from exactly (zeros dropped, as in highspy)
        f = self.fill(step)
        keep = d.values != 0.0
        counts = np.bincount(np.repeat(np.arange(d.n_row), np.diff(d.indptr))[keep], minlength=d.n_row)
        indptr = np.zeros(d.n_row + 1, dtype=np.int64)
        np.cumsum(counts, out=indptr[1:])
        self.ok = all(a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes() for a, b in (
            (f.col_lo, d.col_lo), (f.col_hi, d.col_hi), (f.row_lo, d.row_lo), (f.row_hi, d.row_hi),
            (f.values, d.values[keep]), (f.indices, d.indices[keep]), (f.indptr, indptr)))

    def fill(self, step: StepData) -> MilpData:
        """This step's model in the stored layout, exact zeros dropped (as the highspy backend would)."""
        cl, ch = self.col_lo.copy(), self.col_hi.copy()
        rl, rh = self.row_lo.copy(), self.row_hi.copy()
        dv = []
        for lay, (L, H) in zip(self.layers, step.pre):
            live = lay["live"]
            Ll, Hl = L[live], H[live]
            cl[lay["ah"]] = Ll
            ch[lay["ah"]] = Hl
            cl[lay["bh"]] = Ll
            ch[lay["bh"]] = Hl
            if lay["aff"] is not None:
                Wp, Wn, b, s_lo, s_hi = lay["aff"]
                _fill_affine_rhs(rl, rh, Wp, Wn, b, b, s_lo, s_hi, step)
            if lay["un"] is not None:
                un, s_au, s_bu, s_hA, s_hB = lay["un"]
                nL, Hu = -L[un], H[un]
                ch[s_au] = Hu
                ch[s_bu] = Hu
                rh[s_hA] = nL
                dv += [nL, -Hu]
                if s_hB is not None:
                    rh[s_hB] = nL
                    dv += [nL, -Hu]
        if self.out is not None:
            _fill_affine_rhs(rl, rh, *self.out, step)
        big_lo, big_hi = step.big_lo, step.big_hi
        for s in (self.x_lo, self.x_hi):
            cl[s] = big_lo
            ch[s] = big_hi
        if self.K:
            act = step.active[:, None]
            ch[self.d1] = (step.can_lo & act).reshape(-1)
            ch[self.d2] = (step.can_hi & act).reshape(-1)
            bhi = np.broadcast_to(big_hi[None, :], step.obs_lo.shape).reshape(-1)
            blo = np.broadcast_to(big_lo[None, :], step.obs_hi.shape).reshape(-1)
            dv += [-(step.obs_lo.reshape(-1) - bhi), -(step.obs_hi.reshape(-1) - blo)]
            rh[self.obs_hi] = bhi
            rl[self.obs_lo] = blo
            rl[self.cover] = step.active
        xr = step.x_ref
        ch[self.lam] = np.maximum(np.abs(big_hi - xr), np.abs(big_lo - xr)) + 1.0
        m0, p0, m1, p1 = self.obj
        nxr = -xr
        rl[m0] = nxr
        rl[p0] = xr
        rl[m1] = nxr
        rl[p1] = xr
        vals, indptr, indices, param = self.values, self.indptr, self.indices, self.param
        if dv:
            dv = np.concatenate(dv)
            vals = vals.copy()
            vals[self.vpos] = dv
            if not dv.all():  # a big-M coefficient that is exactly 0 this step: drop it
                keep = np.ones(vals.size, bool)
                keep[self.vpos[dv == 0.0]] = False
                indptr = np.zeros(self.n_row + 1, dtype=np.int64)
                np.cumsum(np.bincount(self.row_of[keep], minlength=self.n_row), out=indptr[1:])
                vals, indices, param = vals[keep], indices[keep], param[keep]
        return MilpData(n_col=self.n_col, c=self.c, col_lo=cl, col_hi=ch, integer=self.integer,
                        indptr=indptr, indices=indices, values=vals, param=param,
                        row_lo=rl, row_hi=rh, sense=self.sense, cols=self.cols)
