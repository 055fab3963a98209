"""Certified next-state boxes of nets that pass the state through: f(x, u) = x_P + h(x_R, u), from a table of h.

Structure (lever 7 of issue 23), detected from the weights, never assumed.  A state dim j is *passed through*
(j in P) when one first-layer neuron is ReLU(x_j + b) with x_j + b > 0 on X (so it equals x_j + b there, exactly),
each later hidden layer copies it by one row e_r with bias 0, and the output layer's weight on the last copy in
output j can have 1 subtracted exactly (in rationals; then b is added to output j's bias, also exactly).  That
*increment net* computes h_j = f_j - x_j (f_j for j not in P) as the same real function on X x U.  A dim j is a
*translation* dim (j in T) when, besides, x_j reaches nothing else: its column of the first layer is that one
neuron, each copy is read only by the next copy, and the output layer reads the last copy only in output j with
weight 1.  Then h does not depend on x_T, and only the other dims R matter.  The car's nets (``learning.car_model``,
``learning.car_pwl``) have P = {px, py, theta} and T = {px, py}: h depends on (theta, v, delta) only.

The table (one R dim): X_R cut into ``bins`` equal bins; per control box [u -+ eps_u] cap U and bin, the rigorous
symbolic box of the increment net (``symbolic.symbolic_boxes``, rounded outward; x_T at X's centre, any value would
do).  The image of a state box [lo, hi] at control u is then

    [lo_P + min G_lo, hi_P + max G_hi]  (P dims; the other dims: [min G_lo, max G_hi]),

min and max over the bins that meet [lo_R, hi_R], rounded outward: a sum of enclosures encloses the sum, so the box
holds f(x, u~) for every x in [lo, hi] and every u~ in the control box, as the interval image does.  It is far
tighter: back-substitution keeps the exact affine part of every stable neuron that interval arithmetic spreads
out (the hand-built car net's boxes come within a few per cent of the true ones; plain intervals: 2-30 times wider),
and theta's own width is added once, not through the net.  Controls are the rows given to the table (a set's
control grid); each row's bins are computed on first use, all of them at once.
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np

from ..boxes import Box
from ..model import ReluMLP
from ..symbolic import symbolic_boxes

__all__ = ["IncrementTable", "pass_through", "cached_table"]

#: bins over the R dim (a heading: 2 pi / 1024 = 0.006 rad)
DEFAULT_BINS = 1024


def _exact_sum(a: float, b: float, out: float) -> bool:
    return Fraction(a) + Fraction(b) == Fraction(out)


def pass_through(model: ReluMLP, state_box: Box):
    """(P, T, increment net) of the module docstring, or None when no state dim is passed through.
    P, T: sorted tuples of state dims."""
    layers = model.layers
    n_x = state_box.dim
    if len(layers) < 2:
        return None
    W0, b0 = layers[0]
    Wo, bo = (a.copy() for a in layers[-1])
    P, T = [], []
    for j in range(n_x):
        col = np.flatnonzero(W0[:, j])
        rows = [r for r in col if W0[r, j] == 1.0 and np.count_nonzero(W0[r]) == 1
                and state_box.lower[j] + b0[r] > 1e-9 * (1.0 + abs(b0[r]))]
        found = None
        for r in rows:   # follow the copies through the hidden layers
            chain, ok = [r], True
            for W, b in layers[1:-1]:
                nxt = [q for q in np.flatnonzero(W[:, chain[-1]])
                       if W[q, chain[-1]] == 1.0 and np.count_nonzero(W[q]) == 1 and b[q] == 0.0]
                if not nxt:
                    ok = False
                    break
                chain.append(nxt[0])
            if ok:
                found = chain
                break
        if found is None:
            continue
        last, off = found[-1], float(b0[found[0]])
        w_new, b_new = Wo[j, last] - 1.0, bo[j] + off
        if not (_exact_sum(w_new, 1.0, Wo[j, last]) and _exact_sum(bo[j], off, b_new)):
            continue
        Wo[j, last], bo[j] = w_new, b_new
        P.append(j)
        alone = col.size == 1 and w_new == 0.0 and np.count_nonzero(Wo[:, last]) == 0
        for (W, _), r in zip(layers[1:-1], found[:-1], strict=True):
            alone = alone and np.count_nonzero(W[:, r]) == 1
        if alone:
            T.append(j)
    if not P:
        return None
    inc = ReluMLP([(W.copy(), b.copy()) for W, b in layers[:-1]] + [(Wo, bo)], name=f"{model.name} increment")
    return tuple(P), tuple(T), inc


class IncrementTable:
    """The module docstring's table for ``model`` on X x U, the control rows ``controls`` and actuator bound eps_u;
    ``IncrementTable.build`` returns None when the structure is absent (no pass-through, or more than one R dim) or
    the table is not tighter than plain intervals on this net (``_tighter``)."""

    def __init__(self, inc: ReluMLP, P, T, state_box: Box, control_box: Box, eps_u, controls, bins: int):
        self.inc, self.X, self.U = inc, state_box, control_box
        self.P, self.T = tuple(P), tuple(T)
        self.R = tuple(d for d in range(state_box.dim) if d not in self.T)
        self.eu = np.asarray(eps_u, np.float64)
        self.controls = np.atleast_2d(np.asarray(controls, np.float64))
        self.bins = int(bins) if self.R else 1
        self._keys = {row.tobytes(): i for i, row in enumerate(self.controls)}
        self._add = np.zeros(state_box.dim, bool)
        self._add[list(self.P)] = True
        if self.R:
            r = self.R[0]
            self.edges = np.linspace(state_box.lower[r], state_box.upper[r], self.bins + 1)
            self.edges[0], self.edges[-1] = state_box.lower[r], state_box.upper[r]
        n, m = state_box.dim, self.controls.shape[0]
        self._lo = np.full((n, m, self.bins), np.nan)
        self._hi = np.full((n, m, self.bins), np.nan)
        self._sparse = {}      # control -> range-min/max tables over the bins

    @classmethod
    def build(cls, model: ReluMLP, state_box: Box, control_box: Box, eps_u, controls, bins: int = DEFAULT_BINS):
        found = pass_through(model, state_box)
        if found is None:
            return None
        P, T, inc = found
        if state_box.dim - len(T) > 1:
            return None
        table = cls(inc, P, T, state_box, control_box, eps_u, controls, bins)
        return table if table._tighter(model) else None

    def _tighter(self, model: ReluMLP, n: int = 32, span: int = 16) -> bool:
        """Whether the table's boxes beat plain intervals on this net: on ``n`` probe boxes ``span`` bins wide in R
        (at X's centre in T, the first control), the geometric mean over boxes and output dims of table width /
        interval width is below 1.  An exact net (a double integrator's) loses to intervals by the bins' overhang at
        both ends; a net with cancellations (the car's) wins by far.  Either box is an enclosure: this only picks
        the tighter one."""
        X, U = self.X, self.U
        rng = np.random.default_rng(0)
        lo = np.tile((0.5 * (X.lower + X.upper))[:, None], (1, n))
        hi = lo.copy()
        if self.R:
            r = self.R[0]
            k = max(1, min(span, self.bins))
            start = rng.uniform(X.lower[r], X.upper[r] - k * (X.upper[r] - X.lower[r]) / self.bins, n)
            lo[r], hi[r] = start, start + k * (X.upper[r] - X.lower[r]) / self.bins
        u = self.controls[0]
        ulo = np.maximum(U.lower, np.nextafter(u - self.eu, -np.inf))
        uhi = np.minimum(U.upper, np.nextafter(u + self.eu, np.inf))
        tl, th = self.image(lo, hi, np.zeros(n, np.int64))
        il, ih = model.interval_bounds(np.r_[lo, np.tile(ulo[:, None], (1, n))].T,
                                       np.r_[hi, np.tile(uhi[:, None], (1, n))].T, outward=True).output
        tiny = 1e-12 * (1.0 + np.abs(il.T) + np.abs(ih.T))
        ratio = (th - tl + tiny) / (ih.T - il.T + tiny)
        return bool(np.mean(np.log(ratio)) < 0.0)

    def index(self, u) -> int | None:
        """The row of ``controls`` equal to u (bit for bit), or None."""
        return self._keys.get(np.asarray(u, np.float64).tobytes())

    def _fill(self, a: int) -> None:
        X, U = self.X, self.U
        base = 0.5 * (X.lower + X.upper)
        u = self.controls[a][None, :]
        for i in range(self.bins):
            lo, hi = base.copy(), base.copy()
            if self.R:
                r = self.R[0]
                lo[r], hi[r] = self.edges[i], self.edges[i + 1]
            (gl, gh), = symbolic_boxes(self.inc, lo, hi, u, U.lower, U.upper, eps_x=np.zeros(X.dim), eps_u=self.eu)
            self._lo[:, a, i], self._hi[:, a, i] = gl, gh
        lv_lo, lv_hi = [self._lo[:, a]], [self._hi[:, a]]
        while 2 ** len(lv_lo) <= self.bins:
            s = 2 ** (len(lv_lo) - 1)
            lv_lo.append(np.minimum(lv_lo[-1][:, :-s], lv_lo[-1][:, s:]))
            lv_hi.append(np.maximum(lv_hi[-1][:, :-s], lv_hi[-1][:, s:]))
        self._sparse[a] = (lv_lo, lv_hi)

    def image(self, lo: np.ndarray, hi: np.ndarray, ui: np.ndarray):
        """f's box (no eps_x) for the (n, N) state boxes and control rows ``ui`` (N,), as (lo, hi); columns whose
        R range leaves X's get NaN (the caller uses another bound there)."""
        n, N = lo.shape
        gl, gh = np.full((n, N), np.nan), np.full((n, N), np.nan)
        if self.R:
            r = self.R[0]
            inside = (lo[r] >= self.X.lower[r]) & (hi[r] <= self.X.upper[r])
            i0 = np.clip(np.searchsorted(self.edges, lo[r], side="right") - 1, 0, self.bins - 1)
            i1 = np.clip(np.searchsorted(self.edges, hi[r], side="left") - 1, 0, self.bins - 1)
            i1 = np.maximum(i1, i0)
        else:
            inside = np.ones(N, bool)
            i0 = i1 = np.zeros(N, np.int64)
        for a in np.unique(ui[inside]):
            if a not in self._sparse:
                self._fill(int(a))
            lv_lo, lv_hi = self._sparse[a]
            sel = np.flatnonzero(inside & (ui == a))
            k = np.floor(np.log2(i1[sel] - i0[sel] + 1)).astype(np.int64)
            for kk in np.unique(k):
                s = sel[k == kk]
                a0, a1 = i0[s], i1[s] - 2 ** kk + 1
                gl[:, s] = np.minimum(lv_lo[kk][:, a0], lv_lo[kk][:, a1])
                gh[:, s] = np.maximum(lv_hi[kk][:, a0], lv_hi[kk][:, a1])
        add = self._add[:, None]
        out_lo = np.where(add, np.nextafter(lo + gl, -np.inf), gl)
        out_hi = np.where(add, np.nextafter(hi + gh, np.inf), gh)
        return out_lo, out_hi


_CACHE: dict = {}


def cached_table(model: ReluMLP, state_box: Box, control_box: Box, eps_u, controls, bins: int | None = None):
    """``IncrementTable.build``, one per content in a process (the search, its re-check and the certificate share
    the filled bins); keyed by the weights, X, U, eps_u, the controls and the bins, so an edited array is seen."""
    parts = [np.asarray(a, np.float64).tobytes() for W, b in model.layers for a in (W, b)]
    parts += [np.asarray(a, np.float64).tobytes() for a in (state_box.lower, state_box.upper, control_box.lower,
                                                             control_box.upper, eps_u, controls)]
    bins = DEFAULT_BINS if bins is None else int(bins)
    key = (hash(tuple(parts)), tuple(parts), bins)
    if key not in _CACHE:
        if len(_CACHE) > 8:
            _CACHE.clear()
        _CACHE[key] = IncrementTable.build(model, state_box, control_box, eps_u, controls, bins)
    return _CACHE[key]
