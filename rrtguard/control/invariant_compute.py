"""The recursion that computes a k-step recurrent safe set C on (adaptive) cells; plain numpy.

Cells c (leaves of ``invariant_cells.Cells``) carry the measured-box hull Y^(c) = (c grown by 2 eps_y) cap X
(not cut by X in periodic dims).  A witness of c is a control sequence w = (u~_1, ..., u~_j), 1 <= j <= k, from a
small family, whose certified chain B_1 = B(Y^(c), u~_1), B_{i+1} = B(B_i, u~_{i+1}) (``invariant_image``: the
certificate's boxes) keeps every B_i in X shrunk by s and more than s away from every obstacle, and whose last
box B_j keeps more than s away from every cell not in C (so B_j lies in C).  The set is the greatest fixed point

    C_0 = free cells,   C_{i+1} = { c in C_i : c has a witness w.r.t. C_i },

reached by a worklist: a cell keeps its witness until a removal comes within s of the witness's last box (a
prefix-sum count over the fine grid), and only then searches again, from where it stopped -- a witness that
failed once fails for ever, since C only shrinks.  (Brown, Khajenejad, Martinez call a set from which the state
returns within k steps, safe in between, k-recurrent; k = 1 is the control-invariant set of the README.)

The family: for each grid control a, a alone for j steps; then a for t steps and another grid control b for the
rest (the issue's prototype: "one grid control for j steps, another for k - j"), t from ``switch_times(k)``.  A
chain of a is computed once and branched at every t.

Adaptive cells (Dellnitz and Junge's subdivision, used for an inner set): after the fixed point on the base grid,
the removed cells that touch C are split into 2^n children, which join as new candidates (the cells of C keep
their witnesses: a child's hull lies in its parent's, and C only grows by the split), and the fixed point runs
again; then the removed cells next to what joined C are split (or, at the deepest level ``levels``, searched
again), round after round while C grows.  The cost grows with C's boundary, not with its volume.

Budgets: ``estimate`` says how much memory and how many leaves a computation needs before any array is made.
"""
from __future__ import annotations

import itertools
import resource
import time
from dataclasses import dataclass

import numpy as np

from ..boxes import Box
from .invariant_cells import Cells, Counter
from .invariant_image import Images

__all__ = ["HULLS", "Recursion", "Witnesses", "control_grid", "cut_hulls", "estimate", "free_leaves",
           "measured_hulls"]

#: what a cell's witness chain starts from: "measured" -- Y^(c), every measured box meeting c; "in C" -- the hull
#: of Y^(c) cap C, the part of it where the true state can be once it is known to be in C (``cut_hulls``)
HULLS = ("measured", "in C")

_BATCH = 4096          # cells searched at once (bounds the chain arrays: batch x (m - 1) rows x n x 8 bytes x k)


def control_grid(control_box: Box, per_dim) -> np.ndarray:
    """(m, n_u) grid controls: ``per_dim[j]`` values per control dim, U's corners included (1: the centre)."""
    axes = []
    for j in range(control_box.dim):
        k = int(per_dim[j])
        axes.append(np.array([control_box.center[j]]) if k == 1 else
                    np.linspace(control_box.lower[j], control_box.upper[j], k))
    return np.array(list(itertools.product(*axes)), np.float64).reshape(-1, control_box.dim)


@dataclass
class Witnesses:
    """Per leaf: the family member (a, t, b) and its return step j (-1 where none): grid control a for the first
    min(j, t) steps, then b.  ``lo``, ``hi``: (n, N) the last box B_j of the chain (for re-checks); ``slo``,
    ``shi``: the box the chain started from (with hulls "in C" it changes with C: a witness holds while the
    current hull lies inside it)."""

    a: np.ndarray
    t: np.ndarray
    b: np.ndarray
    j: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    slo: np.ndarray
    shi: np.ndarray

    @classmethod
    def empty(cls, n_leaves: int, n_x: int) -> Witnesses:
        z = np.full(n_leaves, -1, np.int16)
        nan = lambda: np.full((n_x, n_leaves), np.nan)
        return cls(z.copy(), z.copy(), z.copy(), z.copy(), nan(), nan(), nan(), nan())

    def take(self, idx) -> Witnesses:
        return Witnesses(self.a[idx], self.t[idx], self.b[idx], self.j[idx], self.lo[:, idx], self.hi[:, idx],
                         self.slo[:, idx], self.shi[:, idx])

    def sequences(self, u_grid: np.ndarray, ids) -> list[np.ndarray]:
        """The witness control sequences ((j, n_u) each) of the leaves ``ids``."""
        out = []
        for i in np.atleast_1d(ids):
            j, t = int(self.j[i]), int(self.t[i])
            if j < 1:
                out.append(np.zeros((0, u_grid.shape[1])))
                continue
            seq = [int(self.a[i])] * min(j, t) + [int(self.b[i])] * max(0, j - t)
            out.append(u_grid[seq].copy())
        return out


def switch_times(k: int) -> list[int]:
    """The steps t after which a witness may switch from a to b: every t < k up to k = 12, then a spacing that grows
    by about a third (1, 2, 3, 4, 6, 8, 11, 15, 20, ...) -- the family's cost grows as k^2 with every t."""
    if k <= 12:
        return list(range(1, k))
    out, t = [], 1.0
    while round(t) < k:
        if not out or round(t) > out[-1]:
            out.append(int(round(t)))
        t *= 1.35
    return out


def measured_hulls(cells: Cells, eps_y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Y^(c) = (c grown by 2 eps_y) cap X per leaf, (n, N) each, with a little room for the rounding of y and of
    the guard's box; periodic dims are not cut (the box wraps)."""
    X = cells.X
    lo, hi = cells.bounds()
    slack = 1e-9 * max(1.0, float(np.max(np.abs(np.r_[X.lower, X.upper]))))
    ylo, yhi = lo - 2 * eps_y - slack, hi + 2 * eps_y + slack
    for d in range(cells.n):
        if d not in cells.periodic:
            ylo[:, d], yhi[:, d] = np.maximum(X.lower[d], ylo[:, d]), np.minimum(X.upper[d], yhi[:, d])
    return ylo.T.copy(), yhi.T.copy()


def cut_hulls(cells: Cells, removed: Counter, ylo: np.ndarray, yhi: np.ndarray, ids: np.ndarray):
    """H(c) = the box hull of Y^(c) cap C for the leaves ``ids`` of C ((n, len(ids)) each; ``ylo``, ``yhi``:
    Y^(c) of those leaves, ``removed``: the fine cells not in C).

    The guard's input box is [y -+ eps_y] cap its prior; at a step whose prior lies in C (every step after a
    one-step return, the end of a k-step tail, and -- the extra assumption -- the first step, whose measured box
    must lie in C) it lies in Y^(c) cap C for the cell c of the state.  Beyond c's lower
    face in dimension d, Y^(c) holds a point of C only if a fine cell of C there meets it: where none does, H's
    lower end in d is c's own face, else Y^'s end (an over-approximation of the exact hull, so sound).  Periodic
    dims keep Y^.  At C's boundary this removes the 2 eps_y by which Y^ sticks out of C -- what erodes a set
    whose noise exceeds what one step of control corrects (README, lever 6)."""
    lo, hi = ylo.copy(), yhi.copy()
    if ids.size == 0:
        return lo, hi
    first, stop = cells.fine_blocks(ids)
    c_lo, c_hi = cells.bounds(ids)
    a, b = cells.ranges(ylo, yhi)
    for d in range(cells.n):
        if d in cells.periodic:
            continue
        for side in (0, 1):
            sa, sb = a.copy(), b.copy()
            if side == 0:   # the fine cells of Y^ below c's lower face
                sb[d] = first[:, d] - 1
            else:
                sa[d] = stop[:, d]
            size = np.prod(np.maximum(sb - sa + 1, 0), axis=0)
            reach = size > 0
            if reach.any():
                r = np.flatnonzero(reach)
                reach[r] = removed.count(sa[:, r], sb[:, r]) < size[r]   # some fine cell there is in C
            if side == 0:
                lo[d] = np.where(reach, lo[d], np.maximum(lo[d], c_lo[:, d]))
            else:
                hi[d] = np.where(reach, hi[d], np.minimum(hi[d], c_hi[:, d]))
    return lo, hi


def free_leaves(cells: Cells, obs_lo: np.ndarray, obs_hi: np.ndarray) -> np.ndarray:
    """(N,) True for the leaves whose closed cell meets no closed obstacle."""
    lo, hi = cells.bounds()
    free = np.ones(len(cells), bool)
    for o_lo, o_hi in zip(obs_lo, obs_hi, strict=True):
        free &= ~np.all((lo <= o_hi) & (hi >= o_lo), axis=1)
    return free


def estimate(n_x: int, base, levels: int, m: int, max_leaves: int) -> dict:
    """What a computation will need at most, before anything is allocated: fine-grid cells, leaves and bytes."""
    fine = int(np.prod(np.asarray(base, np.int64) << levels, dtype=object))
    leaves0 = int(np.prod(np.asarray(base, np.int64), dtype=object))
    leaves = min(max_leaves, leaves0 * (1 + ((2 ** n_x - 1) if levels else 0) * levels))
    # the fine grid: the painted flags, their prefix sums (int64) and a repeat buffer; the leaves: hulls,
    # witnesses and their ranges; a search batch: the chain of a and its branches
    grid = fine * (1 + 8 + 8 + 1)
    per_leaf = 8 * n_x * 6 + 64
    batch = _BATCH * max(1, m - 1) * n_x * 8 * 12
    return {"fine_cells": fine, "leaves": leaves, "bytes": grid + leaves * per_leaf + batch}


class Recursion:
    """The fixed point on one tree of cells, resumable after a split or after cells were dropped.

    ``alive`` (N,): the cells of C (a cell once out stays out); ``wit``: their witnesses; ``group`` the grid
    control a each cell's search is at.  ``run()`` iterates to the fixed point."""

    def __init__(self, images: Images, cells: Cells, eps_y, obs_lo, obs_hi, u_grid, steps: int, s: float,
                 bar=None, max_iter: int | None = None, deadline: float | None = None, hull: str = "measured"):
        if hull not in HULLS:
            raise ValueError(f"hull must be one of {HULLS}, got {hull!r}")
        self.hull = hull
        self.img, self.eps_y, self.obs_lo, self.obs_hi = images, np.asarray(eps_y, float), obs_lo, obs_hi
        self.u_grid, self.k, self.s, self.bar = u_grid, int(steps), float(s), bar
        self.iterations, self.max_iter, self.stopped = 0, max_iter, False
        #: time.perf_counter() after which no cell searches any more: a cell whose witness fails then leaves C at
        #: once (sound -- C only shrinks -- and the fixed point follows quickly; ``cut`` counts such cells)
        self.deadline, self.cut = deadline, 0
        images.use_grid(u_grid)
        self.tiny = 1e-12 * max(1.0, float(np.max(np.abs(np.r_[images.X.lower, images.X.upper]))))
        self.reset(cells, free_leaves(cells, obs_lo, obs_hi), Witnesses.empty(len(cells), images.n_x))

    def reset(self, cells: Cells, alive: np.ndarray, wit: Witnesses) -> None:
        self.cells, self.alive, self.wit = cells, alive.copy(), wit
        self.group = np.zeros(len(cells), np.int64)   # the next grid control a to try
        self.seen = np.zeros(len(cells), bool)        # in C at the last refinement round (``grow``)
        self.y0lo, self.y0hi = measured_hulls(cells, self.eps_y)   # Y^(c)
        self.ylo, self.yhi = self.y0lo.copy(), self.y0hi.copy()      # what a search starts from (``_cut``)
        self._obs_counter = None

    # -- the fixed point ------------------------------------------------------------------------------
    def run(self) -> None:
        """Iterate to the fixed point (or until ``max_iter`` iterations: then ``stopped``)."""
        while True:
            if self.max_iter is not None and self.iterations >= self.max_iter:
                self.stopped = True
                return
            self.iterations += 1
            counter = Counter(self.cells.paint(~self.alive), self.cells.periodic)
            if self.hull == "in C":
                self._cut(counter)
            has = self.alive & (self.wit.j >= 1)
            if has.any():   # witnesses whose last box now comes near a removed cell: search again
                ids = np.flatnonzero(has)
                bad = self._meets_removed(counter, self.wit.lo[:, ids], self.wit.hi[:, ids])
                self.wit.j[ids[bad]] = -1
            need = np.flatnonzero(self.alive & (self.wit.j < 1))
            if need.size == 0:
                return
            for start in range(0, need.size, _BATCH):
                self._search(need[start:start + _BATCH], counter)
            self._tick()

    def _cut(self, counter: Counter) -> None:
        """Hulls "in C": every leaf of C starts from H(c) = hull(Y^(c) cap C) for the current C (``cut_hulls``).
        C shrinks within a fixed point, so H only shrinks there and a witness stays valid; after a refinement C
        has grown, and a witness whose start box no longer holds H is searched again from the first group."""
        ids = np.flatnonzero(self.alive)
        lo, hi = cut_hulls(self.cells, counter, self.y0lo[:, ids], self.y0hi[:, ids], ids)
        self.ylo[:, ids], self.yhi[:, ids] = lo, hi
        w = self.wit
        has = w.j[ids] >= 1
        out = has & (np.any(lo < w.slo[:, ids], axis=0) | np.any(hi > w.shi[:, ids], axis=0))
        w.j[ids[out]] = -1
        self.group[ids[out]] = 0

    def drop(self, leaves: np.ndarray) -> None:
        """Take ``leaves`` out of C for good (the re-check rejected their witnesses)."""
        self.alive[leaves] = False
        self.wit.j[leaves] = -1

    def _tick(self) -> None:
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(cells=f"{int(self.alive.sum())}/{len(self.cells)}",
                                 mem=f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.1f}G")

    def _safe(self, lo, hi) -> np.ndarray:
        """``Images.safe``, the exact obstacle test only for boxes whose cells meet an obstacle's cells (with many
        obstacles -- a car's 252 heading-binned body boxes -- most boxes are nowhere near one)."""
        if self.obs_lo.shape[0] <= 4:
            return self.img.safe(lo, hi, self.obs_lo, self.obs_hi, self.s)
        if self._obs_counter is None or self._obs_counter.shape != self.cells.shape:
            self._obs_counter = Counter(_obstacle_grid(self.cells, self.obs_lo, self.obs_hi), self.cells.periodic)
        g = self.s + self.tiny
        a, b = self.cells.ranges(lo - g, hi + g)
        return self.img.safe(lo, hi, self.obs_lo, self.obs_hi, self.s, near=self._obs_counter.count(a, b) > 0)

    def _meets_removed(self, counter: Counter, lo, hi) -> np.ndarray:
        """(N,) True where the closed box grown by s (plus rounding room) meets a cell not in C."""
        g = self.s + self.tiny
        a, b = self.cells.ranges(lo - g, hi + g)
        return counter.count(a, b) > 0

    def _search(self, ids: np.ndarray, counter: Counter) -> None:
        """A witness for each leaf of ``ids`` w.r.t. the current C, from its current group on; leaves whose every
        group fails leave C."""
        m = self.u_grid.shape[0]
        todo = ids[~self._one_step(ids, counter)]
        while todo.size:
            if self.deadline is not None and time.perf_counter() > self.deadline:
                self.alive[todo] = False
                self.wit.j[todo] = -1
                self.cut += todo.size
                return
            found = self._group(todo, self.group[todo], counter)
            rest = todo[~found]
            self.group[rest] += 1
            out = rest[self.group[rest] >= m]
            self.alive[out] = False
            self.wit.j[out] = -1
            todo = rest[self.group[rest] < m]

    def _one_step(self, ids: np.ndarray, counter: Counter) -> np.ndarray:
        """First a witness of one step (any grid control whose B_1 lies in C), so that a set whose cells can all
        return at once is control invariant (``steps`` 1) and most witnesses are short.  Returns found."""
        img, m, k = self.img, self.u_grid.shape[0], self.k
        found = np.zeros(ids.size, bool)
        for a in range(m):
            rows = np.flatnonzero(~found)
            if rows.size == 0:
                break
            ua = np.full(rows.size, a)
            lo, hi = img.image(self.ylo[:, ids[rows]], self.yhi[:, ids[rows]], ua)
            ok = self._safe(lo, hi)
            ok[ok] = ~self._meets_removed(counter, lo[:, ok], hi[:, ok])
            hit = rows[ok]
            self._store(ids[hit], ua[ok], k, ua[ok], 1, lo[:, ok], hi[:, ok])
            found[hit] = True
        return found

    def _group(self, ids: np.ndarray, a: np.ndarray, counter: Counter) -> np.ndarray:
        """Try every member of group a (per leaf) for the leaves ``ids``; store the first witness found (the
        constant a first, earliest return first; then t = 1, 2, ... steps of a and every other b).  Rows whose
        chain turned unsafe are dropped as they go.  Returns (len(ids),) found."""
        img, k, m = self.img, self.k, self.u_grid.shape[0]
        R = ids.size
        found = np.zeros(R, bool)
        chain_lo = np.full((k, self.img.n_x, R), np.nan)
        chain_hi = np.full((k, self.img.n_x, R), np.nan)
        safe_len = np.zeros(R, np.int64)   # how many boxes of a's chain are safe
        rows = np.arange(R)
        lo, hi, ua = self.ylo[:, ids], self.yhi[:, ids], a.copy()
        for i in range(k):   # the chain of a alone (kept whole: the branches start from it)
            lo, hi = img.image(lo, hi, ua)
            ok = self._safe(lo, hi)
            rows, lo, hi, ua = rows[ok], lo[:, ok], hi[:, ok], ua[ok]
            if rows.size == 0:
                break
            safe_len[rows] += 1
            chain_lo[i][:, rows], chain_hi[i][:, rows] = lo, hi
            cand = np.flatnonzero(~found[rows])
            back = cand[~self._meets_removed(counter, lo[:, cand], hi[:, cand])]
            if back.size:
                r = rows[back]
                self._store(ids[r], a[r], k, a[r], i + 1, lo[:, back], hi[:, back])
                found[r] = True
        for t in switch_times(k):   # a for t steps, then b != a
            lead = np.flatnonzero(~found & (safe_len >= t))
            if lead.size == 0:
                continue
            rr = np.repeat(lead, m)
            bs = np.tile(np.arange(m), lead.size)
            keep = bs != a[rr]
            rr, bs = rr[keep], bs[keep]           # grouped by leaf, b ascending within a leaf
            lo, hi = chain_lo[t - 1][:, rr], chain_hi[t - 1][:, rr]
            for i in range(t, k):
                lo, hi = img.image(lo, hi, bs)
                ok = self._safe(lo, hi) & ~found[rr]
                rr, bs, lo, hi = rr[ok], bs[ok], lo[:, ok], hi[:, ok]
                if rr.size == 0:
                    break
                back = np.flatnonzero(~self._meets_removed(counter, lo, hi))
                if back.size:
                    leaf_rows, first = np.unique(rr[back], return_index=True)   # the first b per leaf
                    h = back[first]
                    self._store(ids[leaf_rows], a[leaf_rows], t, bs[h], i + 1, lo[:, h], hi[:, h])
                    found[leaf_rows] = True
        return found

    def _store(self, leaf, a, t, b, j, lo, hi) -> None:
        w = self.wit
        w.a[leaf], w.t[leaf], w.b[leaf], w.j[leaf] = a, t, b, j
        w.lo[:, leaf], w.hi[:, leaf] = lo, hi
        w.slo[:, leaf], w.shi[:, leaf] = self.ylo[:, leaf], self.yhi[:, leaf]

    # -- refinement -------------------------------------------------------------------------------------
    def grow(self, max_leaves: int, max_level: int) -> int:
        """One round of refinement at C's boundary: every removed cell next to a cell that joined C since the last
        round (every cell next to C in the first round; every cell while C is empty, in at most 3 dimensions),
        unless it lies inside an
        obstacle, is split into 2^n children if its level is below ``max_level``, else searched again (C grew
        beside it).  The children are new candidates; C's cells keep their witnesses; other removed cells stay out.
        At most ``max_leaves`` leaves.  Returns how many cells were split or revived (0: nothing to do)."""
        cells = self.cells
        lo, hi = cells.bounds()
        free = free_leaves(cells, self.obs_lo, self.obs_hi)
        fresh = self.alive & ~self.seen
        if not self.alive.any() and cells.n > 3:
            return 0   # an empty C is refined everywhere only in at most 3 dims (2^n children a cell)
        near = cells.neighbours_of(fresh) if self.alive.any() else np.ones(len(cells), bool)
        cand = ~self.alive & near & (free | _partly_free(lo, hi, self.obs_lo, self.obs_hi))
        self.seen = self.alive.copy()
        split = np.flatnonzero(cand & (cells.level < max_level))
        revive = np.flatnonzero(cand & (cells.level >= max_level) & free)
        room = (max_leaves - len(cells)) // (2 ** cells.n - 1)
        split = split[:max(room, 0)]
        if split.size == 0 and revive.size == 0:
            return 0
        self.alive[revive] = True   # searched again from their first group: C grew beside them
        self.wit.j[revive] = -1
        self.group[revive] = 0
        self.seen[revive] = False
        if split.size == 0:
            return int(revive.size)
        which = np.zeros(len(cells), bool)
        which[split] = True
        new, parent = cells.split(which)
        n_keep = len(cells) - split.size
        is_child = np.r_[np.zeros(n_keep, bool), np.ones(len(new) - n_keep, bool)]
        alive = np.where(is_child, True, self.alive[parent]) & free_leaves(new, self.obs_lo, self.obs_hi)
        wit = self.wit.take(parent)
        wit.j[is_child] = -1
        seen = np.where(is_child, False, self.seen[parent])
        group = np.where(is_child, 0, self.group[parent])
        self.reset(new, alive, wit)
        self.seen, self.group = seen, group
        return int(split.size + revive.size)


def _obstacle_grid(cells: Cells, obs_lo, obs_hi) -> np.ndarray:
    """The fine cells that meet an obstacle (closed boxes), as a boolean grid (ranges wrap in periodic dims)."""
    grid = np.zeros(cells.shape, bool)
    a, b = cells.ranges(obs_lo.T, obs_hi.T)
    for i in range(obs_lo.shape[0]):
        axes = []
        for d in range(cells.n):
            f, lo_, hi_ = int(cells.fine[d]), int(a[d, i]), int(b[d, i])
            axes.append([slice(lo_, min(hi_, f - 1) + 1)] + ([slice(0, hi_ - f + 1)] if hi_ >= f else []))
        for sl in itertools.product(*axes):
            grid[sl] = True
    return grid


def _partly_free(lo, hi, obs_lo, obs_hi) -> np.ndarray:
    """(N,) True for cells not wholly inside one obstacle (a split may free some of their children)."""
    inside = np.zeros(lo.shape[0], bool)
    for o_lo, o_hi in zip(obs_lo, obs_hi, strict=True):
        inside |= np.all((lo >= o_lo) & (hi <= o_hi), axis=1)
    return ~inside

