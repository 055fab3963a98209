"""Periodic state dimensions (a heading that wraps): boxes modulo a period, in one place (plain numpy).

A dim d is periodic when X's range [x_lo, x_hi] in d is one period P = x_hi - x_lo and the true system is
periodic in it (the car's heading).  A box in such a dim is kept *normalized*: its lower end in [x_lo, x_hi), its
upper end possibly past x_hi (it wraps); a box as wide as P is the whole circle [x_lo, x_hi].  The net is defined
(and eps_x holds) on X only, so a box across the seam is propagated as its *parts* inside [x_lo, x_hi] --
``seam_parts`` -- and the parts' images are joined with the wrapped part's outputs shifted back by its period.
Who uses it: the invariant set's batched images (``control.invariant_image``), the certificate's periodic chain
(``control.certificate``), the guard's measured set (``measurement``) and the closed loop (``tracking``).

Boxes are (n,) vectors or (n, N) columns; every shift by a period is rounded outward by one ulp.
"""
from __future__ import annotations

import numpy as np

from .boxes import Box

__all__ = ["normalize", "seam_parts", "shift_out", "copies", "stack_copies", "wrap_point", "contains_mod",
           "crosses_seam", "widened", "nearest_copy"]


def normalize(lo, hi, X: Box, periodic) -> tuple[np.ndarray, np.ndarray]:
    """The box moved by whole periods (rounded outward) so that its lower end lies in [x_lo, x_hi) in each periodic
    dim -- up to rounding, which ``seam_parts`` cuts off as one more part -- and a box as wide as the period as
    [x_lo, x_hi] (the whole circle).  Copies; non-periodic dims unchanged."""
    lo, hi = np.array(lo, np.float64), np.array(hi, np.float64)
    for d in periodic:
        P, x0 = X.width[d], X.lower[d]
        full = ~(hi[d] - lo[d] < P)
        k = np.floor((lo[d] - x0) / P)
        k = np.where(np.isfinite(k), k, 0.0)
        k = np.where(lo[d] - k * P >= x0 + P, k + 1, k)
        moved = k != 0
        lo[d] = np.where(moved, np.nextafter(lo[d] - k * P, -np.inf), lo[d])
        hi[d] = np.where(moved, np.nextafter(hi[d] - k * P, np.inf), hi[d])
        lo[d] = np.where(full, x0, lo[d])
        hi[d] = np.where(full, X.upper[d], hi[d])
    return lo, hi


def seam_parts(lo, hi, X: Box, periodic) -> list:
    """The (n, N) normalized boxes [lo, hi] cut at the seam: parts (p_lo, p_hi, rows, shift) inside [x_lo, x_hi] in
    every periodic dim, ``rows`` the columns each part belongs to, ``shift`` (n, len(rows)) the period to add to the
    part's outputs in the periodic dims (the part past x_hi, moved down a period, comes back up).  The parts of a
    column cover it modulo the period; a column that does not cross is one part with shift 0."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    n, N = lo.shape
    parts = [(lo, hi, np.arange(N), np.zeros((n, N)))]
    for d in periodic:
        x0, x1, P = X.lower[d], X.upper[d], X.width[d]
        new = []
        for plo, phi, rows, shift in parts:
            main_lo, main_hi = plo.copy(), phi.copy()
            main_lo[d], main_hi[d] = np.maximum(plo[d], x0), np.minimum(phi[d], x1)
            new.append((main_lo, main_hi, rows, shift))
            for side, sel in ((1.0, phi[d] > x1), (-1.0, plo[d] < x0)):   # past x_hi / (rounding) below x_lo
                if not sel.any():
                    continue
                w_lo, w_hi, sh = plo[:, sel].copy(), phi[:, sel].copy(), shift[:, sel].copy()
                if side > 0:
                    w_lo[d], w_hi[d] = x0, np.minimum(x1, np.nextafter(phi[d, sel] - P, np.inf))
                else:
                    w_lo[d], w_hi[d] = np.maximum(x0, np.nextafter(plo[d, sel] + P, -np.inf)), x1
                sh[d] += side * P
                new.append((w_lo, w_hi, rows[sel], sh))
        parts = new
    return parts


def shift_out(lo, hi, shift) -> tuple[np.ndarray, np.ndarray]:
    """[lo + shift, hi + shift], rounded outward where the shift is not 0 (``seam_parts``' shifts)."""
    moved = shift != 0
    return (np.where(moved, np.nextafter(lo + shift, -np.inf), lo),
            np.where(moved, np.nextafter(hi + shift, np.inf), hi))


def copies(obs_lo, obs_hi, periodic, period):
    """Every box of (lo, hi) rows, and in periodic dims its copies one period below and above (every combination)."""
    for o_lo, o_hi in zip(obs_lo, obs_hi, strict=True):
        shifts = [np.zeros_like(o_lo)]
        for d in periodic:
            more = []
            for s in shifts:
                for k in (-1.0, 1.0):
                    t = s.copy()
                    t[d] += k * period[d]
                    more.append(t)
            shifts += more
        for s in shifts:
            yield o_lo + s, o_hi + s


def stack_copies(obs_lo, obs_hi, periodic, period) -> tuple[np.ndarray, np.ndarray]:
    """``copies`` as two (K, n) arrays."""
    n = np.shape(obs_lo)[1] if np.ndim(obs_lo) == 2 else len(period)
    pairs = list(copies(obs_lo, obs_hi, periodic, period))
    return (np.array([a for a, _ in pairs], np.float64).reshape(-1, n),
            np.array([b for _, b in pairs], np.float64).reshape(-1, n))


def widened(X: Box, periodic) -> Box:
    """X with each periodic dim widened by a period either way: where the image of a part (inside X) may lie
    before it is normalized."""
    lo, hi = X.lower.copy(), X.upper.copy()
    for d in periodic:
        lo[d], hi[d] = X.lower[d] - X.width[d], X.upper[d] + X.width[d]
    return Box(lo, hi)


def wrap_point(x, X: Box, periodic) -> np.ndarray:
    """The point (or (N, n) points) with each periodic coordinate moved by whole periods into [x_lo, x_hi) (one
    rounding, x - k P; a coordinate already there is left as it is)."""
    p = np.array(x, np.float64)
    for d in periodic:
        k = np.floor((p[..., d] - X.lower[d]) / X.width[d])
        p[..., d] = np.where(k != 0, p[..., d] - k * X.width[d], p[..., d])
    return p


def contains_mod(box: Box, x, X: Box, periodic) -> bool:
    """The closed ``box`` holds the point x modulo the period in the periodic dims (the box normalized, x any real)."""
    p = wrap_point(x, X, periodic)
    for d in periodic:   # the box may run past x_hi: the point's representative a period up is in it then
        if p[d] < box.lower[d]:
            p[d] += X.width[d]
    return bool(np.all(p >= box.lower) and np.all(p <= box.upper))


def crosses_seam(lo, hi, X: Box, periodic) -> bool:
    """The normalized box [lo, hi] runs past x_hi (or a hair below x_lo) in some periodic dim: more than one part."""
    return any(hi[d] > X.upper[d] or lo[d] < X.lower[d] for d in periodic)


def near(value, centre, period):
    """The copy of ``value`` (moved by whole periods) nearest ``centre``: within half a period of it."""
    return centre + np.mod(value - centre + 0.5 * period, period) - 0.5 * period


def worst_distance(lo, hi, ref, period):
    """The largest circular distance from ``ref`` to a point of [lo, hi] (a period's circle): half a period when
    the point opposite ``ref`` lies in it, else the farther end's distance to the copy of ``ref`` nearest the box."""
    r = near(ref, 0.5 * (lo + hi), period)
    return np.minimum(np.maximum(np.abs(lo - r), np.abs(hi - r)), 0.5 * period)


def nearest_copy(lo, hi, p_lo, p_hi, X: Box, periodic) -> tuple[np.ndarray, np.ndarray]:
    """The bounds of the box [p_lo, p_hi] moved by whole periods (rounded outward) next to the normalized box
    [lo, hi], for intersecting the two: where the two together are narrower than a period only the nearest copy can
    meet [lo, hi]; where they are not, two copies could, and the dim is left unbounded (no cut: sound)."""
    p_lo, p_hi = np.array(p_lo, np.float64), np.array(p_hi, np.float64)
    for d in periodic:
        P = X.width[d]
        if (hi[d] - lo[d]) + (p_hi[d] - p_lo[d]) >= P:
            p_lo[d], p_hi[d] = -np.inf, np.inf
            continue
        k = np.round(((lo[d] + hi[d]) - (p_lo[d] + p_hi[d])) / 2 / P)
        if k:
            p_lo[d], p_hi[d] = np.nextafter(p_lo[d] + k * P, -np.inf), np.nextafter(p_hi[d] + k * P, np.inf)
    return p_lo, p_hi
