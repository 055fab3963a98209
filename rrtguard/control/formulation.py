"""The MILP of the paper's eq. (mip), one block at a time, in solver-neutral sparse form (``milp.MilpData``).

Each block (control clip, hidden layer, output box, obstacles, objective) declares its columns and rows
once; a number that depends on the step is written as a function of the ``StepData`` (a ``milp.Slot``),
everything else is a constant of the layout.  ``assemble(spec, step)`` evaluates the blocks for one step;
the layout cache (``layout_cache``) replays their slots on later steps of the same layout.  The sparsity
pattern depends only on the layout (spec, number of obstacle slots, and in ``compact`` form which
neurons are stable), never on the other step data.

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

Horizon N (``spec.horizon``): one copy of the clip / layers / output / obstacle / objective blocks per
predicted box B_1..B_N (``StepData.stages``); stage 0 takes the measured box as constants, stage i > 0
the box variables of stage i - 1.  With N = 1 the model is exactly eq. (mip).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import ReluMLP
from .milp import EQ, GE, LE, Builder, MilpData, ci, cs

__all__ = ["ENCODINGS", "MilpSpec", "StageData", "StepData", "MilpData", "assemble"]

ENCODINGS = ("fast", "tight", "paper")
_ROW_PM = np.array([1.0, -1.0])
_ROW_PP = np.array([1.0, 1.0])


@dataclass
class MilpSpec:
    """Everything fixed at build time (the layout of the model, up to the obstacle slots)."""

    model: ReluMLP
    u_lo: np.ndarray
    u_hi: np.ndarray
    eps_x: np.ndarray
    eps_u: np.ndarray
    weights: np.ndarray          # per state dimension (eq. mip_objective)
    encoding: str
    compact: bool = False        # substitute stable neurons out (layout then depends on the step: highspy only)
    fixed_pre: list | None = None  # ``paper``: the pre-bounds over X x U, [(L_i, H_i)] per hidden layer
    horizon: int = 1
    u_weights: np.ndarray | None = None      # not None: the filter objective (distance of u_0 to u_nom)
    faces: tuple | None = None   # (H, g): every predicted box inside {x : H x <= g} (a safe polytope, shrunk)

    @property
    def n_x(self) -> int:
        return self.eps_x.size

    @property
    def n_u(self) -> int:
        return self.eps_u.size


@dataclass
class StageData:
    """Per-step numbers of one predicted box B_{i+1}: its reference, the neuron pre-bounds in force, the
    box it must stay in (``big``: X shrunk by the solver margin, intersected with the reachable box for the
    per-step encodings) and the obstacle slots (already grown by the margin)."""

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
class StepData:
    """The measured state box [a0x, b0x], one ``StageData`` per predicted box, and for the filter the
    nominal control."""

    a0x: np.ndarray
    b0x: np.ndarray
    stages: list
    u_nom: np.ndarray | None = None


# --- input box, eq. mip_input_u (Prop. 1): u~ clipped into U, widened by eps_u -------------------------
def _clip_block(B: Builder, spec: MilpSpec):
    """Columns u, a0u, b0u and the clip rows a0u = max(u_lo, u - eps), b0u = min(u_hi, u + eps); returns those
    columns and the clip binaries (da: a0u = u_lo, db: b0u = u_hi)."""
    paper = spec.encoding == "paper"
    u_lo, u_hi, eps_u, n_u = spec.u_lo, spec.u_hi, spec.eps_u, spec.n_u
    u = B.var(u_lo, u_hi)
    a0u = B.var(u_lo, u_hi)
    b0u = B.var(u_lo, u_hi)
    M = np.maximum(eps_u, u_hi - u_lo - eps_u)
    # with no actuator disturbance the clip is the identity: fix the binaries (per-step encodings)
    d_hi = np.ones(n_u) if paper else (eps_u > 0).astype(float)
    da = B.var(np.zeros(n_u), d_hi, integer=True)
    db = B.var(np.zeros(n_u), d_hi, integer=True)
    B.rows(ci(a0u, u), _ROW_PM, GE, -eps_u)                       # a0 >= u - eps
    B.rows(ci(a0u, da), cs(1.0, M), LE, u_lo + M)                 # a0 <= u_lo + M(1 - da)
    B.rows(ci(a0u, u, da), cs(1.0, -1.0, -M), LE, -eps_u)         # a0 <= u - eps + M da
    B.rows(ci(b0u, u), _ROW_PM, LE, eps_u)                        # b0 <= u + eps
    B.rows(ci(b0u, db), cs(1.0, -M), GE, u_hi - M)                # b0 >= u_hi - M(1 - db)
    B.rows(ci(b0u, u, db), cs(1.0, -1.0, M), GE, eps_u)           # b0 >= u + eps - M db
    if paper:
        B.rows(ci(a0u, b0u), _ROW_PM, LE, 0.0)                    # a0 <= b0
    else:
        # valid cuts (they hold at every integer point, so the optimum is unchanged) that tighten the
        # LP relaxation: max(u_lo, u - eps) is convex, so it lies below its chord over U, and
        # min(u_hi, u + eps) above its chord; both clips at once need U narrower than 2 eps
        w = u_hi - u_lo
        j = np.flatnonzero(w > 0)
        s_a = (w[j] - eps_u[j]) / w[j]
        B.rows(ci(a0u[j], u[j]), cs(1.0, -s_a), LE, u_lo[j] - s_a * u_lo[j])
        B.rows(ci(b0u[j], u[j]), cs(1.0, -s_a), GE, u_lo[j] + eps_u[j] - s_a * u_lo[j])
        j2 = np.flatnonzero(w > 2 * eps_u)
        B.rows(ci(da[j2], db[j2]), _ROW_PP, LE, 1.0)
    return u, a0u, b0u, da, db


# --- affine rows, eq. mip_struct_linear / mip_struct_out ------------------------------------------------
def _affine_rows(B: Builder, W, bias, out_cols, lo_cols, hi_cols, const: bool, upper: bool) -> None:
    """Rows out = W+ lo + W- hi + bias (``upper``: W+ hi + W- lo + bias).

    With ``const`` the input vector's first n_x entries are the measured state box (eq. mip_input_x):
    constants that move to the right-hand side, a step-dependent rhs on a fixed pattern.
    """
    n_const = W.shape[1] - lo_cols.size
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
    if not const:
        B.rows(cols, vals, EQ, bias)
        return
    Wp, Wn = np.maximum(Wc, 0), np.minimum(Wc, 0)
    if upper:
        B.rows(cols, vals, EQ, lambda s: bias + (Wp @ s.b0x + Wn @ s.a0x))
    else:
        B.rows(cols, vals, EQ, lambda s: bias + (Wp @ s.a0x + Wn @ s.b0x))


# --- hidden layers, eq. mip_struct_linear and mip_struct_relu (Prop. 2) ------------------------------
def _pre_fn(stage: int, layer: int, side: int, idx=None, neg: bool = False):
    """The step's pre-bound (side 0: L, 1: H) of a hidden layer of one stage, entries ``idx``, negated with
    ``neg``, as a function of the step."""
    if idx is None:
        return (lambda s: -s.stages[stage].pre[layer][side]) if neg else (lambda s: s.stages[stage].pre[layer][side])
    if neg:
        return lambda s: -s.stages[stage].pre[layer][side][idx]
    return lambda s: s.stages[stage].pre[layer][side][idx]


def _pre_bounds(spec: MilpSpec, stage: int, layer: int):
    """(L, H) of a hidden layer: constants for ``paper`` (over X x U), else functions of the step."""
    if spec.fixed_pre is not None:
        return spec.fixed_pre[layer]
    return _pre_fn(stage, layer, 0), _pre_fn(stage, layer, 1)


def _relu_layer(B: Builder, enc, W, bias, L, H, lo_cols, hi_cols, const):
    """One hidden layer, every neuron kept (the fixed layout: paper, and the cvxpy backend).

    L, H: arrays (paper) or functions of the step (per-step pre-bounds, whose stable neurons get binaries
    fixed by their bounds)."""
    n = W.shape[0]
    fixed = not callable(L)
    if fixed:
        relu_L, relu_H = np.maximum(L, 0), np.maximum(H, 0)
    else:
        relu_L, relu_H = (lambda s: np.maximum(L(s), 0)), (lambda s: np.maximum(H(s), 0))
    ah = B.var(L, H)
    bh = B.var(L, H)
    _affine_rows(B, W, bias, ah, lo_cols, hi_cols, const, upper=False)
    _affine_rows(B, W, bias, bh, lo_cols, hi_cols, const, upper=True)
    a = B.var(relu_L, relu_H)
    b = B.var(relu_L, relu_H)
    B.rows(ci(a, ah), _ROW_PM, GE, 0.0)                     # a >= hat a
    B.rows(ci(b, bh), _ROW_PM, GE, 0.0)                     # b >= hat b
    if enc == "paper":
        one = np.ones(n)
        dmm = B.var(np.zeros(n), one, integer=True)
        dmp = B.var(np.zeros(n), one, integer=True)
        dpp = B.var(np.zeros(n), one, integer=True)
        B.rows(ci(a, ah, dmm, dmp), cs(1.0, -1.0, L, L), LE, 0.0)   # a <= hat a - L(d-- + d-+)
        B.rows(ci(a, dpp), cs(1.0, -H), LE, 0.0)                     # a <= H d++
        B.rows(ci(b, bh, dmm), cs(1.0, -1.0, L), LE, 0.0)           # b <= hat b - L d--
        B.rows(ci(b, dmp, dpp), cs(1.0, -H, -H), LE, 0.0)           # b <= H (d-+ + d++)
        B.rows(ci(a, b), _ROW_PM, LE, 0.0)                          # a <= b
        B.rows(ci(ah, bh), _ROW_PM, LE, 0.0)                        # hat a <= hat b
        B.rows(ci(dmm, dmp, dpp), [1.0, 1.0, 1.0], EQ, 1.0)
        return a, b
    # stable neurons over the per-step input box: binaries fixed by their bounds (no branching)
    if fixed:
        raise ValueError(f"encoding {enc!r} takes per-step pre-bounds (functions of the step)")
    d_lo, d_hi = (lambda s: L(s) >= 0), (lambda s: ~(H(s) <= 0))
    nL, nH = (lambda s: -L(s)), (lambda s: -H(s))
    dA = B.var(d_lo, d_hi, integer=True)                                # [hat a >= 0]
    B.rows(ci(a, ah, dA), (1.0, -1.0, nL), LE, nL)                      # a <= hat a - L(1 - dA)
    B.rows(ci(a, dA), (1.0, nH), LE, 0.0)                               # a <= H dA
    if enc == "tight":
        dB = B.var(d_lo, d_hi, integer=True)                            # [hat b >= 0]
        B.rows(ci(b, bh, dB), (1.0, -1.0, nL), LE, nL)                  # b <= hat b - L(1 - dB)
        B.rows(ci(b, dB), (1.0, nH), LE, 0.0)                           # b <= H dB
        B.rows(ci(dA, dB), _ROW_PM, LE, 0.0)                            # hat a >= 0 implies hat b >= 0
    return a, b


def _compact_layer(B: Builder, enc, W, bias, stage, layer, lo_cols, hi_cols, const):
    """One hidden layer with stable neurons substituted out (the highspy backend's layout; it depends on
    which neurons are stable this step): an inactive neuron (H <= 0) is the constant 0 and gets no
    variable; an active one (L >= 0) is its own pre-activation interval (a = hat a, b = hat b); only
    unstable ones get ReLU rows and binaries (eq. mip_struct_relu, two binaries in ``tight``, one in
    ``fast``).  Returns the columns of a, b per neuron (dead ones point at column 0) and the dead mask."""
    L0, H0 = B.step.stages[stage].pre[layer]
    n = W.shape[0]
    on, off = L0 >= 0, H0 <= 0
    live = np.flatnonzero(~off)
    Ll, Hl = _pre_fn(stage, layer, 0, live), _pre_fn(stage, layer, 1, live)
    ah = B.var(Ll, Hl)
    bh = B.var(Ll, Hl)
    _affine_rows(B, W[live], bias[live], ah, lo_cols, hi_cols, const, upper=False)
    _affine_rows(B, W[live], bias[live], bh, lo_cols, hi_cols, const, upper=True)
    a = np.zeros(n, dtype=np.int64)
    b = np.zeros(n, dtype=np.int64)
    act = on[live]
    a[live[act]], b[live[act]] = ah[act], bh[act]
    un_l = ~act
    if un_l.any():
        un = live[un_l]
        m = un.size
        nL, nH = _pre_fn(stage, layer, 0, un, neg=True), _pre_fn(stage, layer, 1, un, neg=True)
        Hu = _pre_fn(stage, layer, 1, un)
        ahu, bhu = ah[un_l], bh[un_l]
        au = B.var(np.zeros(m), Hu)
        bu = B.var(np.zeros(m), Hu)
        B.rows(ci(au, ahu), _ROW_PM, GE, 0.0)                          # a >= hat a
        B.rows(ci(bu, bhu), _ROW_PM, GE, 0.0)                          # b >= hat b
        dA = B.var(np.zeros(m), np.ones(m), integer=True)              # [hat a >= 0]
        B.relu.append((stage, layer, un, dA))  # named for the trust region's phase fixing (``trust``)
        B.rows(ci(au, ahu, dA), (1.0, -1.0, nL), LE, nL)               # a <= hat a - L(1 - dA)
        B.rows(ci(au, dA), (1.0, nH), LE, 0.0)                         # a <= H dA
        if enc == "tight":
            dB = B.var(np.zeros(m), np.ones(m), integer=True)          # [hat b >= 0]
            B.rows(ci(bu, bhu, dB), (1.0, -1.0, nL), LE, nL)           # b <= hat b - L(1 - dB)
            B.rows(ci(bu, dB), (1.0, nH), LE, 0.0)                     # b <= H dB
            B.rows(ci(dA, dB), _ROW_PM, LE, 0.0)                       # hat a >= 0 implies hat b >= 0
        a[un], b[un] = au, bu
    return a, b, off


def _network(B: Builder, spec: MilpSpec, stage: int, lo_cols, hi_cols, const: bool):
    """The hidden layers of one stage; returns the last layer's input columns and its weights (with the
    inputs that are the constant 0 zeroed: those entries are dropped like every exact zero)."""
    enc = spec.encoding
    layers = spec.model.layers
    dead = None  # compact: inputs of the current layer that are the constant 0 (inactive neurons)
    for j, (W, bias) in enumerate(layers[:-1]):
        if dead is not None:
            W = np.where(dead[None, :], 0.0, W)
        if spec.compact and enc != "paper":
            lo_cols, hi_cols, dead = _compact_layer(B, enc, W, bias, stage, j, lo_cols, hi_cols, const)
        else:
            L, H = _pre_bounds(spec, stage, j)
            lo_cols, hi_cols = _relu_layer(B, enc, W, bias, L, H, lo_cols, hi_cols, const)
        const = False
    W, bias = layers[-1]
    if dead is not None:
        W = np.where(dead[None, :], 0.0, W)
    return W, bias, lo_cols, hi_cols, const


# --- output box grown by eps_x inside X, eq. mip_struct_out and mip_actual_reachable (Prop. 3) ---------
def _output_block(B: Builder, spec: MilpSpec, stage: int, W, bias, lo_cols, hi_cols, const):
    def big_lo(s):
        return s.stages[stage].big_lo

    def big_hi(s):
        return s.stages[stage].big_hi
    x_lo = B.var(big_lo, big_hi)
    x_hi = B.var(big_lo, big_hi)
    _affine_rows(B, W, bias - spec.eps_x, x_lo, lo_cols, hi_cols, const, upper=False)
    _affine_rows(B, W, bias + spec.eps_x, x_hi, lo_cols, hi_cols, const, upper=True)
    return x_lo, x_hi


# --- obstacles, eq. mip_out_unsafe: per slot and dimension d1 = "box below", d2 = "box above" -----------
def _obstacle_block(B: Builder, spec: MilpSpec, stage: int, x_lo, x_hi):
    """The slots' face binaries (d1, d2), each (K, n_x), or None without slots."""
    st0 = B.step.stages[stage]
    K, n_x = st0.obs_lo.shape
    if not K:
        return None
    paper = spec.encoding == "paper"

    def g(s):
        return s.stages[stage]

    if paper:
        def d1_hi(s):
            return np.repeat(g(s).active.astype(float), n_x)

        d2_hi = d1_hi
    else:
        def d1_hi(s):
            return (g(s).can_lo & g(s).active[:, None]).astype(float).reshape(-1)

        def d2_hi(s):
            return (g(s).can_hi & g(s).active[:, None]).astype(float).reshape(-1)
    d1 = B.var(np.zeros(K * n_x), d1_hi, integer=True).reshape(K, n_x)
    d2 = B.var(np.zeros(K * n_x), d2_hi, integer=True).reshape(K, n_x)
    d1f, d2f = d1.reshape(-1), d2.reshape(-1)
    xl = np.broadcast_to(x_lo, (K, n_x)).reshape(-1)
    xh = np.broadcast_to(x_hi, (K, n_x)).reshape(-1)
    def olo(s):
        return g(s).obs_lo.reshape(-1)

    def ohi(s):
        return g(s).obs_hi.reshape(-1)

    def blo(s):
        return np.broadcast_to(g(s).big_lo[None, :], (K, n_x)).reshape(-1)

    def bhi(s):
        return np.broadcast_to(g(s).big_hi[None, :], (K, n_x)).reshape(-1)
    # x_hi <= big_hi + (o_lo - big_hi) d1 ;  x_lo >= big_lo + (o_hi - big_lo) d2
    B.rows(ci(xh, d1f), (1.0, lambda s: -(olo(s) - bhi(s))), LE, bhi)
    B.rows(ci(xl, d2f), (1.0, lambda s: -(ohi(s) - blo(s))), GE, blo)
    if paper:  # the printed form also pins the box against the obstacle when d = 0 (redundant)
        B.rows(ci(xh, d1f), (1.0, lambda s: olo(s) - blo(s)), GE, olo)
        B.rows(ci(xl, d2f), (1.0, lambda s: ohi(s) - bhi(s)), LE, ohi)
    B.rows(ci(d1f, d2f), _ROW_PP, LE, 1.0)
    B.rows(np.hstack([d1, d2]), 1.0, GE, lambda s: g(s).active.astype(float))
    return d1, d2


# --- a safe polytope P = {H x <= g}: max over the box of H_i x = H_i+ x_hi + H_i- x_lo <= g_i ------------------
def _faces_block(B: Builder, spec: MilpSpec, x_lo, x_hi):
    H, g = spec.faces
    cols = np.hstack([np.broadcast_to(x_hi, H.shape), np.broadcast_to(x_lo, H.shape)])
    B.rows(cols, np.hstack([np.maximum(H, 0.0), np.minimum(H, 0.0)]), LE, g)


# --- objective, eq. mip_objective: lambda >= |x_lo - x_ref|, |x_hi - x_ref| ------------------------------
def _objective_block(B: Builder, stage: int, x_lo, x_hi):
    def g(s):
        return s.stages[stage]

    def lam_hi(s):
        return np.maximum(np.abs(g(s).big_hi - g(s).x_ref), np.abs(g(s).big_lo - g(s).x_ref)) + 1.0
    lam = B.var(np.zeros(x_lo.size), lam_hi)
    for xc in (x_lo, x_hi):
        B.rows(ci(lam, xc), _ROW_PM, GE, lambda s: -g(s).x_ref)
        B.rows(ci(lam, xc), _ROW_PP, GE, lambda s: g(s).x_ref)
    return lam


def _filter_block(B: Builder, spec: MilpSpec, u):
    """The filter's objective: t >= |u_0 - u_nom| (weighted by ``spec.u_weights`` in c)."""
    def t_hi(s):
        return np.maximum(np.abs(spec.u_hi - s.u_nom), np.abs(spec.u_lo - s.u_nom)) + 1.0
    t = B.var(np.zeros(u.size), t_hi)
    B.rows(ci(t, u), _ROW_PM, GE, lambda s: -s.u_nom)
    B.rows(ci(t, u), _ROW_PP, GE, lambda s: s.u_nom)
    return t


def assemble(spec: MilpSpec, step: StepData, check=None) -> MilpData:
    """The MILP of eq. (mip) (horizon ``spec.horizon``) for one step in the chosen encoding (module docstring).
    ``check``: called before each stage (the deadline's ``Clock.check``)."""
    if len(step.stages) != spec.horizon:
        raise ValueError(f"assemble: step has {len(step.stages)} stages, the spec's horizon is {spec.horizon}")
    B = Builder(step)
    B.relu = []  # compact layout: (stage, layer, unstable neurons, their binaries [hat a >= 0])
    us, xls, xhs, lams, das, dbs, faces = [], [], [], [], [], [], []
    lo_x = hi_x = np.zeros(0, dtype=np.int64)  # stage 0: the state part of the input is constant
    for i in range(spec.horizon):
        if check is not None:
            check()
        u, a0u, b0u, da, db = _clip_block(B, spec)
        das.append(da)
        dbs.append(db)
        W, bias, lo, hi, const = _network(B, spec, i, np.r_[lo_x, a0u], np.r_[hi_x, b0u], const=i == 0)
        x_lo, x_hi = _output_block(B, spec, i, W, bias, lo, hi, const)
        faces.append(_obstacle_block(B, spec, i, x_lo, x_hi))
        if spec.faces is not None:
            _faces_block(B, spec, x_lo, x_hi)
        if spec.u_weights is None:
            lams.append(_objective_block(B, i, x_lo, x_hi))
        us.append(u)
        xls.append(x_lo)
        xhs.append(x_hi)
        lo_x, hi_x = x_lo, x_hi
    t = _filter_block(B, spec, us[0]) if spec.u_weights is not None else None
    c = np.zeros(B.n)
    if t is None:
        for lam in lams:
            c[lam] = spec.weights
    else:
        c[t] = spec.u_weights
    return B.finish(c, {"u": np.stack(us), "x_lo": np.stack(xls), "x_hi": np.stack(xhs), "clip_lo": np.stack(das),
                        "clip_hi": np.stack(dbs), "faces": faces, "relu": B.relu})
