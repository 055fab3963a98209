"""A solver-neutral sparse MILP (rows l <= A z <= h, column bounds, integrality) and the builder that writes it.

Every number a block of the formulation writes is either a constant of the layout or a function of the
step (``Slot``).  The builder evaluates the functions for the step it is given and records, for each
one, where its values go (column bounds, right-hand sides, matrix entries).  The full assembly and the
layout cache's per-step fill (``layout_cache``) are both derived from that one record: the cache stores
the slots and replays them on a new step.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["MilpData", "Slot", "Builder", "drop_entries", "EQ", "LE", "GE"]

EQ, LE, GE = 0, 1, 2


@dataclass(frozen=True)
class Slot:
    """Step-dependent numbers: ``fn(step)`` is written at ``where`` of ``kind``.

    kind ``col_lo`` / ``col_hi``: ``where`` is a column slice; ``rhs``: a row slice, and ``sense`` says
    which side(s) of the rows take the value; ``coef``: ``where`` = (first entry, rows, entries per row,
    entry), i.e. entry ``entry`` of each of the ``rows`` rows starting at matrix entry ``first entry``.
    """

    kind: str
    where: object
    fn: Callable
    sense: int = EQ

    def positions(self) -> np.ndarray:
        """Matrix-entry positions of a ``coef`` slot (in the builder's arrays, zeros not dropped)."""
        z0, m, k, e = self.where
        return z0 + e + k * np.arange(m)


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
    param: np.ndarray        # bool per nonzero: value depends on the step (a ``coef`` slot)
    row_lo: np.ndarray
    row_hi: np.ndarray
    sense: np.ndarray        # per row: 0 '=', 1 '<=', 2 '>='
    cols: dict = field(default_factory=dict)   # named column index arrays (u, x_lo, x_hi, ...)
    slots: list = field(default_factory=list)  # the ``Slot`` record of the builder (``layout_cache``)

    @property
    def n_row(self) -> int:
        return self.row_lo.size

    def n_free_binaries(self) -> int:
        """Binaries the solver must branch on (integer columns not fixed by their bounds)."""
        return int(np.count_nonzero(self.integer & (self.col_lo < self.col_hi)))


def drop_entries(d: MilpData, keep: np.ndarray | None = None, row_of: np.ndarray | None = None) -> MilpData:
    """``d`` without the matrix entries where ``keep`` is False (default: the exact zeros, which HiGHS
    rejects).  ``row_of``: the row of each entry, if the caller has it."""
    if keep is None:
        keep = d.values != 0.0
    if keep.all():
        return d
    if row_of is None:
        row_of = np.repeat(np.arange(d.n_row), np.diff(d.indptr))
    indptr = np.zeros(d.n_row + 1, dtype=np.int64)
    np.cumsum(np.bincount(row_of[keep], minlength=d.n_row), out=indptr[1:])
    return dataclasses.replace(d, indptr=indptr, indices=d.indices[keep], values=d.values[keep],
                               param=d.param[keep])


def cs(*cols):
    """Column stack of 1-D arrays / scalars (np.c_ is ~10x slower for the many tiny blocks here)."""
    n = next(np.size(c) for c in cols if np.ndim(c))
    out = np.empty((n, len(cols)))
    for k, c in enumerate(cols):
        out[:, k] = c
    return out


def ci(*cols):
    """Column stack of index arrays (np.stack costs more than the copies for these tiny blocks)."""
    out = np.empty((cols[0].size, len(cols)), dtype=np.result_type(*cols))
    for k, c in enumerate(cols):
        out[:, k] = c
    return out


def _cat(parts, dtype) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros(0, dtype=dtype)


class Builder:
    """Collects columns and row blocks for one step; callables among the numbers become ``Slot`` s."""

    def __init__(self, step):
        self.step = step
        self.n = 0
        self.lo, self.hi, self.int_, self.sizes = [], [], [], []
        self.r_cols, self.r_vals, self.r_m, self.r_k = [], [], [], []
        self.rhs, self.sense = [], []  # per block: rhs (m,), sense (expanded per row in ``finish``)
        self.n_rows = self.n_nz = 0
        self.slots: list[Slot] = []

    def _eval(self, v):
        return v(self.step) if callable(v) else v

    def var(self, lo, hi, integer=False) -> np.ndarray:
        """Columns with bounds lo <= z <= hi; a callable bound is a function of the step."""
        lo_v = np.asarray(self._eval(lo), dtype=np.float64).reshape(-1)
        hi_v = np.asarray(self._eval(hi), dtype=np.float64).reshape(-1)
        n = max(lo_v.size, hi_v.size)
        if lo_v.size != n:
            lo_v = np.full(n, lo_v[0])
        if hi_v.size != n:
            hi_v = np.full(n, hi_v[0])
        sl = slice(self.n, self.n + n)
        for kind, v in (("col_lo", lo), ("col_hi", hi)):
            if callable(v) and n:
                self.slots.append(Slot(kind, sl, v))
        self.n += n
        self.lo.append(lo_v)
        self.hi.append(hi_v)
        self.int_.append(integer)
        self.sizes.append(n)
        return np.arange(sl.start, sl.stop)

    def rows(self, cols, vals, sense, rhs) -> None:
        """m rows of k entries each: sum_k vals[r, k] z[cols[r, k]] (sense) rhs[r].

        ``vals``: an array broadcastable to (m, k) (constant), or a tuple of k per-entry columns, each a
        scalar, an (m,) array or a callable of the step; ``rhs``: a scalar, an (m,) array or a callable.
        """
        m, k = cols.shape
        if m == 0:
            return
        if isinstance(vals, tuple):
            for e, v in enumerate(vals):
                if callable(v):
                    self.slots.append(Slot("coef", (self.n_nz, m, k, e), v))
            vals = cs(*[self._eval(v) for v in vals]) if any(np.ndim(v) or callable(v) for v in vals) \
                else np.broadcast_to(np.asarray(vals, dtype=np.float64), (m, k))
        vals = np.asarray(vals, dtype=np.float64)
        if vals.shape != cols.shape:
            v = np.empty(cols.shape)
            v[...] = vals
            vals = v
        if callable(rhs):
            self.slots.append(Slot("rhs", slice(self.n_rows, self.n_rows + m), rhs, sense))
        rhs = np.asarray(self._eval(rhs), dtype=np.float64)
        self.n_rows += m
        self.n_nz += m * k
        self.r_cols.append(cols.reshape(-1))
        self.r_vals.append(vals.reshape(-1))
        self.r_m.append(m)
        self.r_k.append(k)
        self.rhs.append(rhs if rhs.shape == (m,) else np.full(m, rhs))
        self.sense.append(sense)

    def finish(self, c, cols) -> MilpData:
        cnt = np.repeat(np.array(self.r_k, dtype=np.int64), self.r_m)
        sense = np.repeat(np.array(self.sense, dtype=np.int64), self.r_m)
        rhs = np.concatenate(self.rhs) if self.rhs else np.zeros(0)
        param = np.zeros(self.n_nz, bool)
        for s in self.slots:
            if s.kind == "coef":
                param[s.positions()] = True
        row_lo = np.where(sense == LE, -np.inf, rhs)
        row_hi = np.where(sense == GE, np.inf, rhs)
        indptr = np.zeros(cnt.size + 1, dtype=np.int64)
        np.cumsum(cnt, out=indptr[1:])
        return MilpData(n_col=self.n, c=c, col_lo=_cat(self.lo, float), col_hi=_cat(self.hi, float),
                        integer=np.repeat(np.array(self.int_, dtype=bool), self.sizes), indptr=indptr,
                        indices=_cat(self.r_cols, np.int64), values=_cat(self.r_vals, float), param=param,
                        row_lo=row_lo, row_hi=row_hi, sense=sense, cols=cols, slots=self.slots)
