"""Axis-aligned boxes (hyper-rectangles): the one geometric type every part of rrtguard shares.

A ``Box`` is the closed set ``[lower, upper]`` in R^n.  The paper's sets X, U, the uncertainty
hypercubes W_x, W_y, W_u (eq. bound_cube), the obstacles X_u^(i) (eq. x_unsafe_set) and the
certified next-state box [x_lo, x_hi] are all boxes.  Plain numpy; no solver is imported here.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["Box", "as_vector", "outward", "check_eps_x", "polytope_slack"]


def as_vector(value, name: str, n: int | None = None, *, nonneg: bool = False) -> np.ndarray:
    """A finite float64 vector of ``n`` real numbers, or a ValueError that names ``name``.

    The one rule for every vector argument (eps_x, eps_u, eps_y, y, x_ref, u_nominal, box corners): it has
    exactly ``n`` entries.  A scalar is not broadcast (it is a vector only where n = 1): a scalar where a
    vector is expected is more often a mistake (a state given for a single coordinate) than a shorthand.
    Complex, text and object values are rejected, never cast."""
    try:
        arr = np.asarray(value)
        if arr.dtype.kind == "c":
            raise ValueError(f"{name}: holds complex numbers; expected real numbers")
        v = np.array(arr, dtype=np.float64).reshape(-1) if arr.ndim <= 1 else None
    except (TypeError, ValueError) as exc:
        if str(exc).startswith(name):
            raise
        raise ValueError(f"{name}: expected a list of numbers, got {value!r}") from None
    if v is None:
        raise ValueError(f"{name}: expected a flat list of numbers, got shape {np.shape(value)}")
    if n is not None and v.shape[0] != n:
        got = "a scalar" if arr.ndim == 0 else f"{v.shape[0]}"
        raise ValueError(f"{name}: expected {n} numbers, got {got}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: every number must be finite, got {v.tolist()}")
    if nonneg and np.any(v < 0):
        raise ValueError(f"{name}: must be >= 0 element-wise, got {v.tolist()}")
    return v


def check_eps_x(eps_x: np.ndarray, state_box: Box, name: str = "eps_x") -> None:
    """A ValueError naming ``name`` unless eps_x[j] < width(X)[j] / 2 in every dimension: every certified box is
    at least 2 eps_x wide (eq. mip_actual_reachable) and must lie inside X, so a larger eps_x could never
    certify a control (a wrong input, not a guard failure)."""
    bad = np.flatnonzero(2 * np.asarray(eps_x) >= state_box.width)
    if bad.size:
        j = int(bad[0])
        raise ValueError(f"{name}[{j}] = {eps_x[j]:g} is at least half the width of X in dimension {j} "
                         f"({state_box.width[j]:g}): no certified box (2 eps_x wide) could fit in X")


def outward(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Widen [lo, hi] by one unit in the last place on each side (cheap guard for one rounding)."""
    return np.nextafter(lo, -np.inf), np.nextafter(hi, np.inf)


def polytope_slack(H, h, lo, hi) -> float:
    """min_i h_i - max_{x in [lo, hi]} H_i x, rounded down (> 0: the box lies in {H x <= h}).  The maximum is
    H+ hi + H- lo; Higham's bound gamma_n sum |terms| on each dot product, then one ulp for the subtraction."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    Hp, Hn = np.maximum(H, 0.0), np.minimum(H, 0.0)
    n, u = H.shape[1], np.finfo(np.float64).eps / 2
    err = n * u / (1 - n * u) * (Hp @ np.abs(hi) - Hn @ np.abs(lo)) * (1 + 4 * u)
    return float(np.min(np.nextafter(h - (Hp @ hi + Hn @ lo) - err, -np.inf)))


class Box:
    """The closed box ``[lower, upper]``; validated on construction and immutable afterwards."""

    __slots__ = ("lower", "upper")

    def __init__(self, lower, upper, name: str = "box"):
        lo = as_vector(lower, f"{name}.lower")
        hi = as_vector(upper, f"{name}.upper")
        if lo.shape != hi.shape:
            raise ValueError(f"{name}: lower has {lo.size} numbers but upper has {hi.size}")
        if lo.size == 0:
            raise ValueError(f"{name}: a box needs at least one dimension")
        if np.any(lo > hi):
            j = int(np.argmax(lo > hi))
            raise ValueError(f"{name}: lower[{j}] = {lo[j]} > upper[{j}] = {hi[j]}")
        lo.setflags(write=False)
        hi.setflags(write=False)
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    def __setattr__(self, key, value):
        raise AttributeError("Box is immutable")

    # -- constructors ---------------------------------------------------------------------
    @classmethod
    def from_center(cls, center, half_width, name: str = "box") -> Box:
        c = as_vector(center, f"{name}.center")
        r = as_vector(half_width, f"{name}.half_width", c.size, nonneg=True)
        lo, hi = outward(c - r, c + r)
        return cls(lo, hi, name)

    # -- basic properties -----------------------------------------------------------------
    @property
    def dim(self) -> int:
        return int(self.lower.size)

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (self.lower + self.upper)

    @property
    def half_width(self) -> np.ndarray:
        return 0.5 * (self.upper - self.lower)

    @property
    def width(self) -> np.ndarray:
        return self.upper - self.lower

    def project(self, dims: Sequence[int]) -> Box:
        d = list(dims)
        return Box(self.lower[d], self.upper[d])

    def corners(self) -> np.ndarray:
        """All 2^n vertices, shape (2^n, n)."""
        n = self.dim
        bits = (np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1
        return np.where(bits == 1, self.upper, self.lower)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(self.lower, self.upper, size=(n, self.dim))

    # -- set relations --------------------------------------------------------------------
    def _check_dim(self, other: Box) -> None:
        if other.dim != self.dim:
            raise ValueError(f"box dimensions differ: {self.dim} vs {other.dim}")

    def contains(self, point, tol: float = 0.0) -> bool | np.ndarray:
        """Point(s) in the closed box grown by ``tol``; a (N, n) array gives N booleans."""
        p = np.asarray(point, dtype=np.float64)
        inside = (p >= self.lower - tol) & (p <= self.upper + tol)
        return bool(np.all(inside)) if p.ndim == 1 else np.all(inside, axis=-1)

    def contains_box(self, other: Box, margin: float = 0.0) -> bool:
        """``other`` lies inside this box shrunk by ``margin`` on every side."""
        self._check_dim(other)
        return bool(np.all(other.lower >= self.lower + margin) and np.all(other.upper <= self.upper - margin))

    def separation(self, other: Box) -> float:
        """Largest per-axis gap between the two boxes; > 0 iff the closed boxes are disjoint."""
        self._check_dim(other)
        gaps = np.maximum(other.lower - self.upper, self.lower - other.upper)
        return float(np.max(gaps))

    def is_disjoint(self, other: Box, margin: float = 0.0) -> bool:
        """Closed boxes with a gap strictly larger than ``margin`` along some axis."""
        return self.separation(other) > margin

    def intersect(self, other: Box) -> Box | None:
        """The intersection box, or None when the closed boxes do not meet."""
        self._check_dim(other)
        lo = np.maximum(self.lower, other.lower)
        hi = np.minimum(self.upper, other.upper)
        return None if np.any(lo > hi) else Box(lo, hi)

    def clip_point(self, point) -> np.ndarray:
        return np.clip(np.asarray(point, dtype=np.float64), self.lower, self.upper)

    def grow(self, eps) -> Box:
        """Minkowski sum with the hypercube [-eps, eps], rounded outward."""
        e = as_vector(eps, "eps", self.dim, nonneg=True)
        lo, hi = outward(self.lower - e, self.upper + e)
        return Box(lo, hi)

    def distance_l1(self, point) -> np.ndarray | float:
        """l1 distance from point(s) to the box (0 inside)."""
        p = np.asarray(point, dtype=np.float64)
        d = np.maximum(np.maximum(self.lower - p, p - self.upper), 0.0).sum(axis=-1)
        return float(d) if p.ndim == 1 else d

    def max_distance_l1(self, point) -> float:
        """Largest l1 distance from ``point`` to a point of the box (the paper's objective, eq. mip_objective)."""
        p = np.asarray(point, dtype=np.float64)
        return float(np.maximum(np.abs(self.lower - p), np.abs(self.upper - p)).sum())

    # -- misc ------------------------------------------------------------------------------
    def __eq__(self, other) -> bool:
        return (isinstance(other, Box) and np.array_equal(self.lower, other.lower)
                and np.array_equal(self.upper, other.upper))

    def __hash__(self):
        return hash((self.lower.tobytes(), self.upper.tobytes()))

    def allclose(self, other: Box, atol: float = 1e-9) -> bool:
        return other.dim == self.dim and np.allclose(self.lower, other.lower, atol=atol, rtol=0) and np.allclose(
            self.upper, other.upper, atol=atol, rtol=0)

    def __repr__(self) -> str:
        return f"Box({self.lower.tolist()}, {self.upper.tolist()})"
