"""A recurrent safe set C for the guard: from every state of C a certified control sequence keeps every box safe
and brings the state back into C within k steps (k = 1: C is control invariant).

``InvariantSet.compute(model, X, U, eps_x, eps_u, eps_y, obstacles)`` runs the recursion of
``invariant_compute`` on cells of X (a uniform grid, refined where C's boundary is with ``levels``), with the
guard's own interval semantics: for every cell c of C and Y^(c) = (c grown by 2 eps_y) cap X -- which holds every
measured box the guard can see while the true state is in c (|y - x| <= eps_y) -- the witness w_c = (u~_1 ..
u~_j), j <= k, has a certified chain B_1 = B(Y^(c), u~_1), ..., B_j (``certificate.certify_box``'s boxes) whose
boxes lie in X and more than s from every obstacle, and whose last box lies more than s from every cell not in C.

The theorem (README, "Safe for good").  Assume (A1) |f(x, u) - f~(x, u)| <= eps_x on X x U; (A2) every
measurement |y - x| <= eps_y with C's eps_y; (A3) the applied control is u~ + w_u, |w_u| <= eps_u, in U; (A4) x_0
in C; (A6) the guard intersects each measured box with the last certified box (its prior).  A guard that keeps the
state "in C, or holding a certified tail that ends in C" -- in C it certifies the witness of any cell of C meeting
the measured box (``witnesses_for``) from the measured box; off C it applies the next control of its tail,
re-certified from the measured box cut by the prior -- finds a certified control at every step, every true state
is safe, and the state is back in C within k steps, for ever.  Proof: a measured box Y of width <= 2 eps_y that
meets a cell c lies in Y^(c) (each of its points is within 2 eps_y of the common point), and since the true state
is in C some cell of C meets Y; interval propagation is inclusion-monotone, so w_c's chain from Y lies inside its
chain from Y^(c), which is safe and ends in C (the margin s absorbs the rounding differences).  The true next
state lies in B_1 (A1, A3); the next measured box cut by B_1 lies in B_1, so the tail's chain from it lies in the
old chain, and so on until the state is in B_j, inside C.  Induction.  A plan of the guard's own may replace the
tail whenever its boxes are safe and its last box lies in C (``complement_boxes``).
With hulls "in C" (``compute(hull="in C")``, lever 6) a chain starts from H(c), the hull of Y^(c) cap C: at a
step whose prior lies in C (after a one-step return, at a tail's end) the measured box cut by the prior lies in
it; the theorem then also assumes (A4') that the run's first measured box lies in C.

Plain numpy; the guard's default solver margin comes from ``invariant_certify``.
"""
from __future__ import annotations

import itertools
import time

import numpy as np

from ..boxes import Box, as_vector
from ..model import ReluMLP
from .invariant_cells import Cells, Counter, check_tiling, merge_boxes
from .invariant_certify import solver_margin, stack_obstacles
from .invariant_compute import HULLS, Recursion, control_grid, cut_hulls, estimate, free_leaves, measured_hulls
from .invariant_image import Images
from .problem import check_model_inputs

__all__ = ["InvariantSet", "fingerprints"]

_FIELDS = ("model", "state_box", "control_box", "eps_x", "eps_u", "eps_y", "obstacles")
#: the default cap on leaves (``compute(max_cells=)``, ``rrtguard invariant --max-cells``)
MAX_CELLS = 2_000_000
#: refinement rounds at most (``compute(levels=)``: each splits or re-searches the cells next to what joined C)
MAX_ROUNDS = 24
#: memory a computation may plan to use before it is refused (bytes; ``compute(max_bytes=)``)
MAX_BYTES = 8 * 2**30
#: a measurement bound counts as wider than C's eps_y only past this relative cushion (``breaks_a2``): the same
#: bound, recomputed or read back from a file, must not count
A2_RTOL = 1e-9
_VERIFIED: set = set()   # digests of (set, inputs) that passed ``verify`` in this process


def _digest(*arrays) -> str:
    import hashlib

    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def fingerprints(model: ReluMLP, state_box: Box, control_box: Box, eps_x, eps_u, eps_y, obstacles) -> dict:
    """A short hash per input the set depends on (so a mismatch can name its field); the obstacles' order does
    not matter."""
    n_x, n_u = state_box.dim, control_box.dim
    eps_x, eps_y = as_vector(eps_x, "eps_x", n_x, nonneg=True), as_vector(eps_y, "eps_y", n_x, nonneg=True)
    eps_u = as_vector(eps_u, "eps_u", n_u, nonneg=True)
    lo, hi = stack_obstacles(obstacles, n_x)
    obs = np.unique(np.hstack([lo, hi]), axis=0) if lo.shape[0] else np.zeros((0, 2 * n_x))
    return {"model": _digest(*[a for W, b in model.layers for a in (W, b)]),
            "state_box": _digest(state_box.lower, state_box.upper),
            "control_box": _digest(control_box.lower, control_box.upper),
            "eps_x": _digest(eps_x), "eps_u": _digest(eps_u), "eps_y": _digest(eps_y),
            "obstacles": _digest(obs)}


def _per_dim(value, n: int, name: str) -> np.ndarray:
    v = np.broadcast_to(np.asarray(value), (n,)) if np.ndim(value) == 0 else np.asarray(value)
    if v.shape != (n,) or not all(isinstance(k, (int, np.integer)) and k >= 1 for k in v.tolist()):
        raise ValueError(f"InvariantSet.compute: {name} must be a positive integer or {n} of them, got {value!r}")
    return v.astype(np.int64)


class InvariantSet:
    """A union of cells of X from which the state returns into C within ``steps`` steps, safe in between.

    ``cells``: the leaves (``invariant_cells.Cells``); ``alive[i]``: leaf i is in C; ``controls`` (M, n_u): the
    witness controls; ``seq[i, :wlen[i]]``: leaf i's witness as indices into ``controls`` (``wlen`` 0 outside C);
    ``separation``: the margin s every witness box keeps; ``fp``: the inputs' fingerprints (``fingerprints``).

    The old constructor ``InvariantSet(state_box, edges, mask, witness, separation, fp, eps_y, free_volume)`` (a
    uniform grid, one witness control per cell) is still accepted: ``InvariantSet.from_grid``."""

    def __init__(self, state_box: Box, edges, mask, witness, separation: float, fp: dict, eps_y, free_volume: float,
                 seconds: float = 0.0, iterations: int = 0):
        mask = np.asarray(mask, bool)
        cells = Cells(state_box, mask.shape)
        if not all(np.array_equal(np.asarray(e, float), c) for e, c in zip(edges, cells.edges, strict=True)):
            raise ValueError("InvariantSet: edges must be the uniform grid of the state box (use from_cells)")
        w = np.asarray(witness, np.float64).reshape(mask.size, -1)
        ok = mask.reshape(-1) & np.all(np.isfinite(w), axis=1)
        table, inv = np.unique(np.where(ok[:, None], w, 0.0), axis=0, return_inverse=True)
        self._set(cells, mask.reshape(-1), table, inv.reshape(-1, 1).astype(np.int32),
                  np.where(ok, 1, 0).astype(np.int8), separation, fp, eps_y, free_volume, seconds, iterations)

    @classmethod
    def from_cells(cls, cells: Cells, alive, controls, seq, wlen, separation, fp, eps_y, free_volume,
                   seconds=0.0, iterations=0) -> InvariantSet:
        out = cls.__new__(cls)
        out._set(cells, alive, controls, seq, wlen, separation, fp, eps_y, free_volume, seconds, iterations)
        return out

    def _set(self, cells, alive, controls, seq, wlen, separation, fp, eps_y, free_volume, seconds, iterations):
        self.cells, self.state_box = cells, cells.X
        self.alive = np.asarray(alive, bool).reshape(-1)
        self.controls = np.asarray(controls, np.float64).reshape(-1, np.asarray(controls).shape[-1])
        self.seq = np.asarray(seq, np.int32).reshape(len(cells), -1)
        self.wlen = np.asarray(wlen, np.int8).reshape(-1)
        self.separation, self.fp, self.eps_y = float(separation), dict(fp), np.asarray(eps_y, dtype=np.float64)
        self.free_volume, self.seconds, self.iterations = float(free_volume), float(seconds), int(iterations)
        self.cut = 0        # cells that left C unsearched when compute's time limit was reached
        #: ``invariant_defaults.compute``'s second try with finer cells, when it made one (a dict), else None
        self.second_try = None
        #: what each witness chain starts from (``invariant_compute.HULLS``): "measured" Y^(c), or "in C" the hull
        #: of Y^(c) cap C (then the theorem also needs the first measured box inside C)
        self.hull = "measured"
        self.options = ""   # how it was computed ("cells=..;controls=..;steps=..;levels=.."): reuse compares it
        self._complement = self._mask = None

    # -- the recursion ----------------------------------------------------------------------------
    @classmethod
    def compute(cls, model: ReluMLP, state_box: Box, control_box: Box, eps_x, eps_u, eps_y, obstacles=(), *,
                cells=64, controls=21, steps: int = 1, levels: int = 0, separation: float | None = None,
                periodic=(), max_cells: int = MAX_CELLS, max_bytes: int = MAX_BYTES, progress: bool = True,
                max_iter: int | None = None, time_limit: float | None = None, hull: str = "measured") -> InvariantSet:
        """The greatest set of the recursion (``invariant_compute``) on ``cells`` base cells per state dim,
        refined ``levels`` times at C's boundary, with witnesses from the family over a grid of ``controls``
        values per control dim (U's corners included) returning within ``steps`` steps (1: control invariant).
        ``separation``: the margin s of every witness box, default twice the guard's default solver margin (a
        guard whose margin is >= s refuses the set).  ``periodic``: state dims that wrap (a heading).
        ``max_cells`` / ``max_bytes``: refuse at once, with the estimate, rather than allocate past them.
        ``max_iter``: stop the recursion early (the set then has no guarantee and fails ``verify``; for tests).
        ``time_limit``: seconds after which cells stop searching for witnesses: a cell that needs a new one leaves C
        (the set stays sound and is computed to its fixed point, only smaller; ``cut`` counts those cells).
        ``hull``: "measured" (default) -- a chain starts from Y^(c), every measured box meeting c; "in C" -- from
        the hull of Y^(c) cap C, the measured boxes cut by a prior inside C (``invariant_compute.cut_hulls``): a
        larger set whose theorem also needs the first measured box to lie in C (README, lever 6).
        Every returned set passes ``verify``.  ValueError on bad input."""
        t0 = time.perf_counter()
        ex, eu = check_model_inputs(model, state_box, control_box, eps_x, eps_u, "InvariantSet.compute")
        n_x, n_u = state_box.dim, control_box.dim
        ey = as_vector(eps_y, "InvariantSet.compute: eps_y", n_x, nonneg=True)
        obstacles = list(obstacles)
        obs_lo, obs_hi = stack_obstacles(obstacles, n_x)
        base, n_ctl = _per_dim(cells, n_x, "cells"), _per_dim(controls, n_u, "controls")
        for nm, v, lo in (("steps", steps, 1), ("levels", levels, 0), ("max_cells", max_cells, 1)):
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= lo):
                raise ValueError(f"InvariantSet.compute: {nm} must be an integer >= {lo}, got {v!r}")
        periodic = _check_periodic(periodic, n_x)
        if hull not in HULLS:
            raise ValueError(f"InvariantSet.compute: hull must be one of {', '.join(map(repr, HULLS))}, got {hull!r}")
        if separation is None:
            separation = 2 * solver_margin(model, state_box, control_box, ex, eu)
        if time_limit is not None and not (np.isfinite(time_limit) and time_limit > 0):
            raise ValueError(f"InvariantSet.compute: time_limit must be a number of seconds > 0, got {time_limit!r}")
        if max_iter is not None and not (isinstance(max_iter, (int, np.integer)) and max_iter >= 1):
            raise ValueError(f"InvariantSet.compute: max_iter must be a positive integer, got {max_iter!r}")
        if not (np.isfinite(separation) and separation >= 0):
            raise ValueError(f"InvariantSet.compute: separation must be finite and >= 0, got {separation}")
        u_grid = control_grid(control_box, n_ctl)
        need = estimate(n_x, base, int(levels), u_grid.shape[0], int(max_cells))
        if int(np.prod(base, dtype=object)) > max_cells:
            raise ValueError(f"InvariantSet.compute: cells: {' x '.join(map(str, base))} = "
                             f"{int(np.prod(base, dtype=object)):,} cells is more than max_cells = {max_cells:,}; "
                             f"use fewer cells per dimension")
        if need["bytes"] > max_bytes:
            raise ValueError(f"InvariantSet.compute: cells / levels: would need about {need['bytes'] / 2**30:.1f} "
                             f"GiB ({need['fine_cells']:,} fine cells of {' x '.join(map(str, base))} cells refined "
                             f"{levels} times), more than the {max_bytes / 2**30:.1f} GiB allowed; use fewer cells or "
                             f"levels")
        fp = fingerprints(model, state_box, control_box, ex, eu, ey, obstacles)
        from tqdm import tqdm

        bar = tqdm(desc="invariant", unit="it", leave=False, disable=not progress)
        rec = Recursion(Images(model, state_box, control_box, ex, eu, periodic), Cells(state_box, base,
                        periodic=periodic), ey, obs_lo, obs_hi, u_grid, int(steps), float(separation), bar=bar,
                        max_iter=max_iter, deadline=None if time_limit is None else t0 + float(time_limit),
                        hull=hull)
        free_vol = _free_volume(state_box, obs_lo, obs_hi)
        for rnd in range(MAX_ROUNDS + 1 if levels else 1):
            if rnd:   # refine at the boundary while C grows (``Recursion.grow``)
                if rec.deadline is not None and time.perf_counter() > rec.deadline:
                    break   # no time left to search new cells
                bar.set_description(f"invariant, refinement {rnd}")
                if rec.grow(int(max_cells), int(levels)) == 0:
                    break
            while True:
                rec.run()
                out = cls._from_recursion(rec, fp, ey, free_vol)
                if rec.stopped:
                    break
                failing = out._failing(model, control_box, ex, eu, obs_lo, obs_hi)
                if failing.size == 0:
                    break
                rec.drop(failing)   # the re-check has the last word: resume the recursion without them
            if rec.stopped:
                break
        bar.close()
        out.seconds, out.iterations, out.cut = time.perf_counter() - t0, rec.iterations, rec.cut
        out.options = options_key(base, n_ctl, steps, levels, periodic, separation, hull)
        if not rec.stopped:
            _VERIFIED.add(out._verify_key(fp["obstacles"]))
        return out

    @classmethod
    def _from_recursion(cls, rec: Recursion, fp, eps_y, free_vol) -> InvariantSet:
        """The set of ``rec``'s current state: the witness sequences as indices into the control grid."""
        w, k = rec.wit, rec.k
        j = np.where(rec.alive, np.maximum(w.j, 0), 0).astype(np.int64)
        t = np.maximum(w.t.astype(np.int64), 1)
        steps = np.arange(k)[None, :]
        seq = np.where(steps < np.minimum(j, t)[:, None], w.a[:, None], w.b[:, None]).astype(np.int32)
        seq = np.where(steps < j[:, None], seq, -1)
        out = cls.from_cells(rec.cells, rec.alive & (j >= 1), rec.u_grid, seq, j.astype(np.int8),
                             rec.s, fp, eps_y, free_vol)
        out.hull = rec.hull
        return out

    # -- queries ----------------------------------------------------------------------------------
    @property
    def steps(self) -> int:
        """k: the most steps any witness takes to return into C (1: C is control invariant)."""
        return int(self.wlen[self.alive].max(initial=1))

    @property
    def n_cells(self) -> int:
        """Cells (leaves) of C."""
        return int(self.alive.sum())

    @property
    def n_leaves(self) -> int:
        return len(self.cells)

    @property
    def dim(self) -> int:
        return self.state_box.dim

    @property
    def periodic(self) -> tuple[int, ...]:
        return self.cells.periodic

    @property
    def edges(self) -> list[np.ndarray]:
        """The fine grid's edges per state dim (the grid ``mask`` lives on)."""
        return self.cells.edges

    @property
    def mask(self) -> np.ndarray:
        """C on the fine grid (the deepest level's cells): True for the fine cells of C."""
        if self._mask is None:
            self._mask = self.cells.paint(self.alive)
        return self._mask

    @property
    def witness(self) -> np.ndarray:
        """(leaves, n_u): the first control of every leaf's witness (NaN outside C)."""
        out = np.full((len(self.cells), self.controls.shape[1]), np.nan)
        has = self.alive & (self.wlen >= 1)
        out[has] = self.controls[self.seq[has, 0]]
        return out

    def witness_sequence(self, leaf: int) -> np.ndarray:
        """(j, n_u): leaf's witness control sequence (empty outside C)."""
        j = int(self.wlen[leaf]) if self.alive[leaf] else 0
        return self.controls[self.seq[leaf, :j]].copy()

    @property
    def volume(self) -> float:
        return float(self.cells.volumes()[self.alive].sum())

    @property
    def volume_fraction(self) -> float:
        """vol(C) / vol(X minus the obstacles)."""
        return self.volume / self.free_volume if self.free_volume > 0 else 0.0

    def contains(self, x) -> bool | np.ndarray:
        """x (a point, or (N, n) points) in the closed union of the cells of C (a periodic dim taken modulo its
        period)."""
        p = np.asarray(x, dtype=np.float64)
        pts = np.atleast_2d(p).copy()
        if pts.shape[1] != self.dim:
            raise ValueError(f"InvariantSet.contains: expected points of {self.dim} numbers, got shape {p.shape}")
        X = self.state_box
        for d in self.periodic:
            pts[:, d] = X.lower[d] + np.mod(pts[:, d] - X.lower[d], X.width[d])
        res = np.zeros(pts.shape[0], bool)
        inx = np.all((pts >= X.lower) & (pts <= X.upper), axis=1)
        cand = []   # a point on a face belongs to every cell that shares the face
        for d, e in enumerate(self.edges):
            i = np.clip(np.searchsorted(e, pts[:, d], side="right") - 1, 0, e.size - 2)
            j = np.clip(np.searchsorted(e, pts[:, d], side="left") - 1, 0, e.size - 2)
            if d in self.periodic:
                j = np.where(j < 0, e.size - 2, j)
            cand.append((i, j))
        mask = self.mask
        for pick in itertools.product((0, 1), repeat=self.dim):
            idx = tuple(cand[d][pick[d]] for d in range(self.dim))
            res |= mask[idx]
        res &= inx
        return bool(res[0]) if p.ndim == 1 else res

    def meets(self, box: Box) -> bool:
        """Some point of the closed ``box`` lies in C (a leaf of C meets it; periodic dims wrap)."""
        X = self.state_box
        lo, hi = np.array(box.lower, np.float64), np.array(box.upper, np.float64)
        for d in range(self.dim):
            if d not in self.periodic:
                lo[d], hi[d] = max(lo[d], X.lower[d]), min(hi[d], X.upper[d])
        if np.any(lo > hi):
            return False
        return bool(self.alive[self.cells.leaves_meeting(lo, hi)].any())

    def extent(self) -> Box:
        """C's bounding box (X when C is empty)."""
        ids = np.flatnonzero(self.alive)
        if ids.size == 0:
            return self.state_box
        lo, hi = self.cells.bounds(ids)
        return Box(lo.min(axis=0), hi.max(axis=0))

    def witnesses_for(self, lo, hi) -> list[np.ndarray]:
        """The witness sequences ((j, n_u) each, 1 <= j <= ``steps``) of the cells of C that meet the box
        [lo, hi], best first: the cell with the largest overlap with the box first, then shorter returns.  A
        look-up (fine-grid indices and a search per level), not a search for controls.  By the theorem each of
        them certifies from any measured box [lo, hi] of width <= 2 eps_y that holds a state of C; the guard
        certifies it (``certificate.certify_chain`` with the obstacles, and its last box against
        ``complement_boxes()``) before applying it.  Identical sequences are listed once."""
        lo, hi = as_vector(lo, "witnesses_for: lo", self.dim), as_vector(hi, "witnesses_for: hi", self.dim)
        ids = self.cells.leaves_meeting(lo, hi)
        ids = ids[self.alive[ids] & (self.wlen[ids] >= 1)]
        if ids.size == 0:
            return []
        c_lo, c_hi = self.cells.bounds(ids)
        overlap = np.prod(np.clip(np.minimum(c_hi, hi) - np.maximum(c_lo, lo), 0, None), axis=1)
        order = np.lexsort((self.wlen[ids], -overlap))
        out, seen = [], set()
        for i in ids[order]:
            key = (int(self.wlen[i]), self.seq[i, :self.wlen[i]].tobytes())
            if key not in seen:
                seen.add(key)
                out.append(self.witness_sequence(int(i)))
        return out

    def complement_boxes(self) -> list[Box]:
        """X \\ C as few boxes as a greedy merge of the cells not in C gives (each a union of such cells)."""
        if self._complement is None:
            self._complement = [Box(lo, hi) for lo, hi in merge_boxes(self.cells, ~self.alive)]
        return list(self._complement)

    def start_hulls(self, removed: Counter | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(n, leaves) each: the box every leaf's witness chain starts from -- Y^(c), cut by C for hulls "in C"
        (``invariant_compute.cut_hulls``) in the leaves of C.  ``removed``: the count of the fine cells not in C,
        when the caller has it."""
        ylo, yhi = measured_hulls(self.cells, self.eps_y)
        if self.hull == "in C":
            ids = np.flatnonzero(self.alive)
            if removed is None:
                removed = Counter(self.mask == 0, self.cells.periodic)
            ylo[:, ids], yhi[:, ids] = cut_hulls(self.cells, removed, ylo[:, ids], yhi[:, ids], ids)
        return ylo, yhi

    def cell_boxes(self) -> list[Box]:
        c_lo, c_hi = self.cells.bounds()
        return [Box(lo, hi) for lo, hi in zip(c_lo[self.alive], c_hi[self.alive], strict=True)]

    def breaks_a2(self, eps_y) -> bool:
        """True when the measurement bound ``eps_y`` (one number per state dimension) is wider than C's eps_y in
        some dimension (beyond ``A2_RTOL``): the theorem's assumption A2 is not given for that step, so C's
        promise (a certified control at every step, back in C within k steps) does not cover it.  A fact to
        report, not an error: the guard still certifies whatever it applies."""
        ey = as_vector(eps_y, "InvariantSet.breaks_a2: eps_y", self.dim, nonneg=True)
        return bool(np.any(ey > self.eps_y * (1.0 + A2_RTOL)))

    # -- checks -----------------------------------------------------------------------------------
    def check_matches(self, where: str, model: ReluMLP, state_box: Box, control_box: Box, eps_x, eps_u,
                      eps_y=None, obstacles=None) -> None:
        """ValueError naming the first input that differs from the one the set was computed for (``obstacles``:
        the guard's obstacles, boxes of the full state space; None skips that check), then the set's re-check on
        its first use in this process (``ensure_verified``): a set that fails it is never used as invariant."""
        self._check_inputs(where, model, state_box, control_box, eps_x, eps_u, eps_y, obstacles)
        self.ensure_verified(where, model, control_box, eps_x, eps_u, obstacles)

    def _check_inputs(self, where, model, state_box, control_box, eps_x, eps_u, eps_y=None, obstacles=None):
        if not isinstance(model, ReluMLP) or not isinstance(state_box, Box) or not isinstance(control_box, Box):
            raise ValueError(f"{where}: needs a ReluMLP model and Box state and control boxes")
        if state_box.dim != self.dim:
            raise ValueError(f"{where}: the invariant set has {self.dim} state dimensions, the state box "
                             f"{state_box.dim}")
        ey = self.eps_y if eps_y is None else eps_y
        got = fingerprints(model, state_box, control_box, eps_x, eps_u, ey, [] if obstacles is None else obstacles)
        for k in _FIELDS:
            if k == "obstacles" and obstacles is None:
                continue
            if got[k] != self.fp[k]:
                raise ValueError(f"{where}: the invariant set was computed for another {k.replace('_', ' ')} "
                                 f"(fingerprint {self.fp[k]}, this one {got[k]})")

    def guard_obstacles(self, where: str, model, state_box, control_box, eps_x, eps_u, obstacles=None) -> list[Box]:
        """The boxes of X \\ C for a horizon-1 guard on these inputs, which must keep every box in C (ValueError
        when the set was made for other inputs -- ``obstacles`` too, when given -- or returns only within k > 1
        steps: such a set is a terminal constraint, ``complement_boxes``, with the tail and witnesses of the
        theorem)."""
        self.check_matches(where, model, state_box, control_box, eps_x, eps_u, obstacles=obstacles)
        if self.steps > 1:
            raise ValueError(f"{where}: this set returns into C within {self.steps} steps, not in one: a guard must "
                             f"use it as a terminal set (a plan whose last box lies in C, its certified tail, and "
                             f"in C the witnesses), not as an obstacle at every step")
        return self.complement_boxes()

    def _verify_key(self, obstacles_fp: str | None) -> str:
        return f"{self.digest()}:{obstacles_fp}"

    def digest(self) -> str:
        """A digest of everything the set claims (cells, membership, witnesses, separation, eps_y, inputs)."""
        from .invariant_file import content_digest

        return content_digest(self)

    def _failing(self, model, control_box, eps_x, eps_u, obs_lo, obs_hi) -> np.ndarray:
        """Leaves of C whose witness fails the re-check: the chain recomputed from the leaf's measured-box hull
        (``invariant_image``, the certificate's interval semantics) must keep every box in X and more than s
        from every obstacle, and its last box more than s from every cell not in C; a leaf of C must itself
        meet no obstacle."""
        X, cells, s = self.state_box, self.cells, self.separation
        img = Images(model, X, control_box, eps_x, eps_u, cells.periodic)
        img.use_grid(self.controls)
        ids = np.flatnonzero(self.alive)
        bad = np.zeros(len(cells), bool)
        bad[ids] = ~free_leaves(cells, obs_lo, obs_hi)[ids] | (self.wlen[ids] < 1)
        ids = ids[~bad[ids]]
        if ids.size == 0:
            return np.flatnonzero(bad)
        counter = Counter(self.mask == 0, cells.periodic)
        ylo, yhi = self.start_hulls(counter)
        tiny = 1e-12 * max(1.0, float(np.max(np.abs(np.r_[X.lower, X.upper]))))
        lo, hi = ylo[:, ids], yhi[:, ids]
        rows, ok = np.arange(ids.size), np.ones(ids.size, bool)
        for i in range(int(self.wlen[ids].max())):
            act = np.flatnonzero(ok & (self.wlen[ids] > i))
            if act.size == 0:
                break
            nlo, nhi = img.image(lo[:, act], hi[:, act], self.seq[ids[act], i])
            ok[act] &= img.safe(nlo, nhi, obs_lo, obs_hi, s)
            lo[:, act], hi[:, act] = nlo, nhi
            last = act[self.wlen[ids[act]] == i + 1]
            if last.size:
                sel = np.searchsorted(act, last)
                a, b = cells.ranges(nlo[:, sel] - s - tiny, nhi[:, sel] + s + tiny)
                ok[last] &= counter.count(a, b) == 0
        bad[ids[~ok[rows]]] = True
        return np.flatnonzero(bad)

    def verify(self, model: ReluMLP, control_box: Box, eps_x, eps_u, obstacles=()) -> list[int]:
        """Re-check every cell of C (``_failing``) after checking that the set was made for these inputs
        (``obstacles`` too; None: no obstacles are checked, which suffices for a one-step set, whose boxes lie in C)
        and that its leaves tile X.  Returns the failing leaves (empty: the theorem holds for C)."""
        self._check_inputs("InvariantSet.verify", model, self.state_box, control_box, eps_x, eps_u,
                           obstacles=None if obstacles is None else list(obstacles))
        check_tiling(self.cells, "InvariantSet.verify")
        obs_lo, obs_hi = stack_obstacles([] if obstacles is None else list(obstacles), self.dim)
        return self._failing(model, control_box, np.asarray(eps_x, float), np.asarray(eps_u, float), obs_lo,
                             obs_hi).tolist()

    def ensure_verified(self, where: str, model: ReluMLP, control_box: Box, eps_x, eps_u, obstacles=None) -> None:
        """``verify`` once per process for this content (cached by its digest and the obstacles); a set that fails
        is a ValueError naming ``where``: an edited or broken file is never used as invariant."""
        key = self._verify_key(None if obstacles is None else self.fp["obstacles"])
        if key in _VERIFIED or (obstacles is None and self._verify_key(self.fp["obstacles"]) in _VERIFIED):
            return
        try:
            bad = self.verify(model, control_box, eps_x, eps_u, obstacles)
        except ValueError as exc:
            raise ValueError(f"{where}: {str(exc).removeprefix('InvariantSet.verify: ')}") from None
        if bad:
            raise ValueError(f"{where}: the invariant set fails its re-check in {len(bad)} of {self.n_cells} cells "
                             f"(first: leaf {bad[0]}); it is not used as invariant (recompute it with rrtguard "
                             f"invariant)")
        _VERIFIED.add(key)

    # -- files ------------------------------------------------------------------------------------
    def save(self, path) -> None:
        """Write the set (``invariant_file.save``): atomic, with a digest of its contents."""
        from .invariant_file import save

        save(self, path)

    @classmethod
    def load(cls, path) -> InvariantSet:
        """The set saved by ``save``; ValueError naming the file (and the field) when it is missing, malformed or
        edited (its digest no longer matches).  Loading does not verify: ``ensure_verified`` does, on first use."""
        from .invariant_file import load

        return load(path, cls)


def options_key(cells, controls, steps, levels, periodic, separation, hull: str = "measured") -> str:
    """The options a set was computed with, as one string (``rrtguard invariant`` reuses a file only when they
    match)."""
    join = lambda v: ",".join(str(int(x)) for x in np.atleast_1d(v))
    return (f"cells={join(cells)};controls={join(controls)};steps={steps};levels={int(levels)};"
            f"periodic={join(periodic) if len(periodic) else '-'};separation={float(separation)!r}"
            + ("" if hull == "measured" else f";hull={hull}"))


def _check_periodic(periodic, n_x: int) -> tuple[int, ...]:
    out = []
    for d in periodic:
        if not (isinstance(d, (int, np.integer)) and not isinstance(d, bool) and 0 <= d < n_x):
            raise ValueError(f"periodic: state dimensions 0..{n_x - 1}, got {d!r}")
        out.append(int(d))
    if len(set(out)) != len(out):
        raise ValueError(f"periodic: a dimension listed twice in {list(periodic)}")
    return tuple(sorted(out))


# -- numpy helpers kept for callers of the uniform grid ---------------------------------------------------
def _cell_bounds(edges, shape):
    """(lower, upper) of every cell of a uniform grid, (prod(shape), n) each, in C order of the mask."""
    idx = np.indices(shape).reshape(len(shape), -1).T
    lo = np.stack([edges[d][idx[:, d]] for d in range(len(shape))], axis=1)
    hi = np.stack([edges[d][idx[:, d] + 1] for d in range(len(shape))], axis=1)
    return lo, hi


def _free_volume(X: Box, obs_lo, obs_hi) -> float:
    """vol(X minus the union of the obstacles), exactly, by coordinate compression."""
    total = float(np.prod(X.width))
    if obs_lo.shape[0] == 0:
        return total
    lo, hi = np.maximum(obs_lo, X.lower), np.minimum(obs_hi, X.upper)
    keep = np.all(lo < hi, axis=1)
    lo, hi = lo[keep], hi[keep]
    if lo.shape[0] == 0:
        return total
    grids = [np.unique(np.r_[lo[:, d], hi[:, d]]) for d in range(X.dim)]
    mids = np.meshgrid(*[(g[:-1] + g[1:]) / 2 for g in grids], indexing="ij")
    vols = np.ones_like(mids[0])
    for d in range(X.dim):
        w = np.diff(grids[d]).reshape([-1 if e == d else 1 for e in range(X.dim)])
        vols = vols * w
    pts = np.stack([m.ravel() for m in mids], axis=1)
    covered = np.zeros(pts.shape[0], bool)
    for a, b in zip(lo, hi, strict=True):
        covered |= np.all((pts > a) & (pts < b), axis=1)
    return total - float(vols.ravel()[covered].sum())
