"""Batched certified images of many boxes at once, for the invariant-set recursion (plain numpy).

``Images(model, X, U, eps_x, eps_u, periodic)`` maps N state boxes and N controls to the N boxes the certificate
would compute (``certificate.certify_box``: eqs. mip_input_u, mip_struct_*, mip_actual_reachable):

    B(Y, u~) = interval image of Y x ([u~ -+ eps_u] cap U) through the net, rounded outward, grown by eps_x.

Boxes are stored by columns, (n, N): a small weight matrix times a wide array is where numpy's matmul is fast
(measured 1.7 us against 4-6 us a box for the row layout of ``ReluMLP.interval_bounds`` on a 6-4-4-4 net).
Each layer is ``model.interval_affine(outward=True)`` written for columns -- the same sums, the same a-priori
error bound gamma_{n+2} (|W| max(|lo|, |hi|) + |b|) and the same ulp steps -- so the boxes are enclosures of the
exact real image, as the certificate's are (on the nets tried, bit for bit the certificate's boxes).

A net that passes the state through (``increments``: x+ = x_P + h(x_R, u), the car's) takes its boxes from its
increment table instead, where that table is tighter than intervals on the net: the certificate intersects the same
table's boxes in at the same grid controls, so the two still agree.

Periodic state dimensions (a heading): a box is kept with its lower end in [x_lo, x_hi) and may run past x_hi
(it wraps).  A box across the seam is propagated as its two parts inside [x_lo, x_hi] -- where the net is
defined and eps_x holds -- and the images are joined with the wrapped part's periodic outputs shifted by one
period, so the hull holds every next state modulo the period (the true system is periodic in that dimension).
A box as wide as the period is the whole circle.
"""
from __future__ import annotations

import numpy as np

from ..boxes import Box
from ..model import ReluMLP, _gamma
from ..periodic import normalize, seam_parts, shift_out, stack_copies
from .increments import cached_table

__all__ = ["Images"]

_U = np.finfo(np.float64).eps / 2
_COLS = 4096   # columns per matmul (see ``Images._net``)
_GROUP = 128   # boxes tested against their nearby obstacles at once (``Images._clear``)
_FEW = 16      # obstacles (with their periodic copies) up to which every box meets every one (``Images._clear``)


class Images:
    """Certified one-step boxes of (n_x, N) state boxes under (n_u, N) controls; see the module docstring."""

    def __init__(self, model: ReluMLP, state_box: Box, control_box: Box, eps_x, eps_u, periodic=()):
        self.X, self.U = state_box, control_box
        self.n_x, self.n_u = state_box.dim, control_box.dim
        self.ex = np.asarray(eps_x, np.float64)[:, None]
        self.eu = np.asarray(eps_u, np.float64)[:, None]
        self.periodic = tuple(int(d) for d in periodic)
        self.period = state_box.width
        self._layers = []
        for i, (W, b) in enumerate(model.layers):
            Wp, Wn = np.maximum(W, 0.0), np.minimum(W, 0.0)
            if i == 0:   # the state part only: the control part is added per grid control (``use_grid``)
                Wp, Wn, Wa = Wp[:, :self.n_x], Wn[:, :self.n_x], np.abs(W[:, :self.n_x])
            else:
                Wa = np.abs(W)
            # [ol; oh] = M [lo; hi] + [b; b]: one matmul for both ends (2 n_in terms and the bias per sum)
            M = np.block([[Wp, Wn], [Wn, Wp]])
            self._layers.append((M, Wa, np.r_[b, b][:, None], np.abs(b)[:, None],
                                 _gamma(2 * W.shape[1] + 2) * (1.0 + 4 * _U)))
        self._W0u = model.layers[0][0][:, self.n_x:]
        self.u_grid = None
        self.model, self.table = model, None

    def use_grid(self, u_grid: np.ndarray) -> None:
        """Precompute the control part of the first layer for every grid control (rows of ``u_grid``)."""
        U = self.U
        u = np.clip(np.asarray(u_grid, np.float64).T, U.lower[:, None], U.upper[:, None])
        ulo = np.maximum(U.lower[:, None], np.nextafter(u - self.eu, -np.inf))
        uhi = np.minimum(U.upper[:, None], np.nextafter(u + self.eu, np.inf))
        Wp, Wn = np.maximum(self._W0u, 0.0), np.minimum(self._W0u, 0.0)
        self._ulohi = np.vstack([Wp @ ulo + Wn @ uhi, Wp @ uhi + Wn @ ulo])   # (2 h, m), rounding in the bound
        self._umag = np.abs(self._W0u) @ np.maximum(np.abs(ulo), np.abs(uhi))
        self.u_grid = np.asarray(u_grid, np.float64)
        # a net that passes the state through: boxes from its increment table (``increments``), as the certificate
        self.table = cached_table(self.model, self.X, self.U, self.eu[:, 0], self.u_grid)

    # -- one step ----------------------------------------------------------------------------------
    def _net(self, lo: np.ndarray, hi: np.ndarray, ui: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interval image of the (n_x, N) state boxes x the grid controls' boxes ``ui`` (N,), rounded outward:
        ``interval_affine`` by columns, both ends in one matmul, the a-priori bound gamma_{2 n + 2} on each sum.
        In chunks of ``_COLS`` columns: OpenBLAS threads wider products, which on a loaded machine made them 3-6
        times slower than one thread."""
        if lo.shape[1] > _COLS:
            parts = [self._net(lo[:, i:i + _COLS], hi[:, i:i + _COLS], ui[i:i + _COLS])
                     for i in range(0, lo.shape[1], _COLS)]
            return np.hstack([p[0] for p in parts]), np.hstack([p[1] for p in parts])
        last = len(self._layers) - 1
        z = np.vstack([lo, hi])
        for i, (M, Wa, b, ba, g) in enumerate(self._layers):
            h, k = M.shape[0] // 2, z.shape[0] // 2
            o = M @ z
            o += b
            mag = np.abs(z)
            mag = np.maximum(mag[:k], mag[k:])
            err = Wa @ mag
            err += ba
            if i == 0:
                o += self._ulohi[:, ui]
                err += self._umag[:, ui]
            err *= g
            err += np.finfo(np.float64).tiny
            o[:h] -= err
            o[h:] += err
            np.nextafter(o[:h], -np.inf, out=o[:h])
            np.nextafter(o[h:], np.inf, out=o[h:])
            if i < last:
                z = np.maximum(o, 0.0, out=o)
        return o[:h], o[h:]

    def _plain(self, lo, hi, ui) -> tuple[np.ndarray, np.ndarray]:
        if self.table is not None:
            ol, oh = self.table.image(lo, hi, ui)
            miss = np.flatnonzero(~np.all(np.isfinite(ol) & np.isfinite(oh), axis=0))
            if miss.size:   # outside the table's range: the interval image
                ol[:, miss], oh[:, miss] = self._net(lo[:, miss], hi[:, miss], ui[miss])
        else:
            ol, oh = self._net(lo, hi, ui)
        return np.nextafter(ol - self.ex, -np.inf), np.nextafter(oh + self.ex, np.inf)

    def image(self, lo: np.ndarray, hi: np.ndarray, ui: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """B(Y, u~) for the (n_x, N) boxes [lo, hi] and the grid controls ``u_grid[ui]`` ((N,) indices, see
        ``use_grid``); periodic dims split and wrapped."""
        if not self.periodic:
            return self._plain(lo, hi, ui)
        lo, hi = self.normalize(lo, hi)
        n = lo.shape[1]
        out_lo = np.full((self.n_x, n), np.inf)
        out_hi = np.full((self.n_x, n), -np.inf)
        for plo, phi, rows, shift in seam_parts(lo, hi, self.X, self.periodic):
            ol, oh = shift_out(*self._plain(plo, phi, ui[rows]), shift)
            out_lo[:, rows] = np.minimum(out_lo[:, rows], ol)   # rows are distinct within a part
            out_hi[:, rows] = np.maximum(out_hi[:, rows], oh)
        return self.normalize(out_lo, out_hi)

    def normalize(self, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """Periodic dims: ``periodic.normalize`` (the lower end in [x_lo, x_hi), a box as wide as the period the
        whole circle)."""
        if not self.periodic:
            return lo, hi
        return normalize(lo, hi, self.X, self.periodic)

    # -- tests of a box -----------------------------------------------------------------------------
    def safe(self, lo, hi, obs_lo, obs_hi, s: float, near=None) -> np.ndarray:
        """(N,) True where the box is finite, lies in X shrunk by s (non-periodic dims) and keeps separation > s
        (l_inf gap along some axis) from every obstacle (obstacles repeated one period either way in periodic
        dims).  The certificate's test (``certify_box``) with margin s.  ``near`` (N,) bool: only those rows can
        come near an obstacle (a prefilter's answer); the others skip the obstacle test."""
        X = self.X
        ok = np.all(np.isfinite(lo) & np.isfinite(hi), axis=0)
        for d in range(self.n_x):
            if d not in self.periodic:
                ok &= (lo[d] >= X.lower[d] + s) & (hi[d] <= X.upper[d] - s)
        rows = np.flatnonzero(ok if near is None else ok & near)
        if rows.size and obs_lo.shape[0]:
            ok[rows] = self._clear(lo[:, rows], hi[:, rows], obs_lo, obs_hi, s)
        return ok

    def _clear(self, r_lo, r_hi, obs_lo, obs_hi, s: float) -> np.ndarray:
        """(N,) True where the box keeps l_inf gap > s from every obstacle and its periodic copies.

        The boxes are sorted into nearby groups of ``_GROUP`` (Z-order of their centres); a group is tested against the
        obstacles within s of the group's bounding box only -- an obstacle farther than s from the hull along some
        axis is farther from each box of the group (the rounded difference is monotone), so the answer is the
        all-pairs test's, bit for bit, at a fraction of the pairs (a car's 252 body boxes x 3 copies)."""
        o_lo, o_hi = self._obstacle_copies(obs_lo, obs_hi)
        n = r_lo.shape[1]
        if o_lo.shape[0] <= _FEW:   # a pass per obstacle over all boxes beats sorting them (2 walls: 4.6 vs 39 ms)
            clear = np.ones(n, bool)
            for lo_, hi_ in zip(o_lo, o_hi, strict=True):
                clear &= np.max(np.maximum(lo_[:, None] - r_hi, r_lo - hi_[:, None]), axis=0) > s
            return clear
        order = np.argsort(_z_order(0.5 * (r_lo + r_hi), self.X), kind="stable")
        clear = np.empty(n, bool)
        for start in range(0, n, _GROUP):
            idx = order[start:start + _GROUP]
            b_lo, b_hi = r_lo[:, idx], r_hi[:, idx]
            h_lo, h_hi = b_lo.min(axis=1), b_hi.max(axis=1)
            near = ~np.any((o_lo - h_hi > s) | (h_lo - o_hi > s), axis=1)
            if not near.any():
                clear[idx] = True
                continue
            c_lo, c_hi = o_lo[near], o_hi[near]
            gap = np.maximum(c_lo[:, 0, None] - b_hi[0], b_lo[0] - c_hi[:, 0, None])
            for d in range(1, self.n_x):
                np.maximum(gap, np.maximum(c_lo[:, d, None] - b_hi[d], b_lo[d] - c_hi[:, d, None]), out=gap)
            clear[idx] = np.all(gap > s, axis=0)
        return clear

    def _obstacle_copies(self, obs_lo, obs_hi) -> tuple[np.ndarray, np.ndarray]:
        """(K, n) each: every obstacle and its copies one period either way (``periodic.copies``), cached per
        obstacle set."""
        key = (np.shape(obs_lo), np.asarray(obs_lo, np.float64).tobytes(), np.asarray(obs_hi, np.float64).tobytes())
        if getattr(self, "_copies_key", None) != key:
            self._copies_val = stack_copies(np.asarray(obs_lo, np.float64).reshape(-1, self.n_x),
                                            np.asarray(obs_hi, np.float64).reshape(-1, self.n_x), self.periodic,
                                            self.period)
            self._copies_key = key
        return self._copies_val


def _z_order(points: np.ndarray, X: Box, bits: int = 6) -> np.ndarray:
    """(N,) Morton keys of (n, N) points on a 2^bits grid over X: sorted by it, neighbours in the order lie close in
    every dimension (a group's hull stays small)."""
    n = points.shape[0]
    bits = min(bits, 62 // max(n, 1))
    q = np.clip((points - X.lower[:, None]) / X.width[:, None] * (1 << bits), 0, (1 << bits) - 1)
    q = np.nan_to_num(q).astype(np.int64)
    key = np.zeros(points.shape[1], np.int64)
    for b in range(bits):
        for d in range(n):
            key |= ((q[d] >> b) & 1) << (b * n + d)
    return key

