"""The car's rectangular body and the heading-binned obstacle growth that lets the guard check the whole body.

The guard (paper eq. mip) keeps the certified next-state box disjoint from obstacle boxes in state space.
For a point robot those are the planar obstacles times the full heading range.  The car's body is a
rectangle around its rear-axle centre (the state's (px, py)), so each planar obstacle O is grown, per
heading bin [ta, tb], into the set of rear-axle positions where some body pose with a heading in the bin
could touch O; the guard then sees the 3-D boxes [grown O] x [ta, tb].

Dimensions (section 5: 2 m wide, wheelbase l = 5 m; overhangs are our choice): rear overhang 1 m behind the
rear axle, front overhang 1 m beyond the front axle, so the body spans x in [-1, 6], y in [-1, 1] in the car
frame (7 m long).  Plain numpy + shapely; no solver here.
"""
from __future__ import annotations

import numpy as np

from .boxes import Box

__all__ = ["CarBody", "guard_obstacles", "rotated_extent", "edge_walls"]

_PAD = 1e-9   # outward cushion (m) on every computed extent: covers the float error of cos/sin and products


def rotated_extent(points: np.ndarray, ta: float, tb: float) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned extent (lo, hi) of {R(theta) q : q in points, theta in [ta, tb]}, rounded outward.

    Each point q = rho (cos phi, sin phi) sweeps the arc rho (cos(phi + theta), sin(phi + theta)); its x and y
    extremes over the interval are at the ends or where phi + theta is a multiple of pi/2 (the arc crosses an
    axis), so evaluating those candidate angles gives the exact extent of every arc.  The extent of the
    convex hull of the points under rotation equals that of its vertices (a linear functional is extreme at
    a vertex), so passing the rectangle's corners gives the body's extent.
    """
    if not (np.isfinite(ta) and np.isfinite(tb) and ta <= tb):
        raise ValueError(f"rotated_extent: need a finite interval ta <= tb, got [{ta}, {tb}]")
    q = np.atleast_2d(np.asarray(points, dtype=np.float64))
    rho = np.hypot(q[:, 0], q[:, 1])
    phi = np.arctan2(q[:, 1], q[:, 0])
    lo = np.full(2, np.inf)
    hi = np.full(2, -np.inf)
    for r, p in zip(rho, phi):
        ang = [ta, tb]
        # phi + theta = k pi / 2 with theta strictly inside (ta, tb)
        k0 = int(np.ceil((ta + p) / (np.pi / 2)))
        k1 = int(np.floor((tb + p) / (np.pi / 2)))
        ang += [k * np.pi / 2 - p for k in range(k0, k1 + 1)]
        a = np.clip(np.asarray(ang), ta, tb) + p
        xy = r * np.stack([np.cos(a), np.sin(a)], axis=-1)
        lo = np.minimum(lo, xy.min(axis=0))
        hi = np.maximum(hi, xy.max(axis=0))
    pad = _PAD * (1.0 + np.max(rho))
    return lo - pad, hi + pad


class CarBody:
    """Rectangle ``width`` wide from ``-rear_overhang`` to ``wheelbase + front_overhang`` along the heading,
    in the car frame (rear-axle centre at the origin, heading along +x)."""

    def __init__(self, width: float = 2.0, wheelbase: float = 5.0, rear_overhang: float = 1.0,
                 front_overhang: float = 1.0):
        vals = {"width": width, "wheelbase": wheelbase, "rear_overhang": rear_overhang,
                "front_overhang": front_overhang}
        for k, v in vals.items():
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"CarBody.{k}: must be a finite number >= 0, got {v!r}")
        if width <= 0:
            raise ValueError(f"CarBody.width: must be > 0, got {width!r}")
        self.width = float(width)
        self.wheelbase = float(wheelbase)
        self.rear_overhang = float(rear_overhang)
        self.front_overhang = float(front_overhang)

    def outline(self) -> np.ndarray:
        """(4, 2) corners, counter-clockwise, in the car frame."""
        x0, x1 = -self.rear_overhang, self.wheelbase + self.front_overhang
        h = self.width / 2
        return np.array([[x0, -h], [x1, -h], [x1, h], [x0, h]])

    def world_outline(self, state) -> np.ndarray:
        s = np.asarray(state, dtype=np.float64)
        c, sn = np.cos(s[2]), np.sin(s[2])
        R = np.array([[c, -sn], [sn, c]])
        return self.outline() @ R.T + s[:2]

    def polygon(self, state):
        """The body at state (px, py, theta) as a shapely Polygon in the world frame."""
        from shapely.geometry import Polygon

        return Polygon(self.world_outline(state))

    def extent(self, ta: float, tb: float) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned extent of the body (relative to the rear-axle centre) over all headings in [ta, tb]."""
        return rotated_extent(self.outline(), ta, tb)

    def __repr__(self) -> str:
        return (f"CarBody(width={self.width}, wheelbase={self.wheelbase}, rear_overhang={self.rear_overhang}, "
                f"front_overhang={self.front_overhang})")


def guard_obstacles(obstacles_2d: list[Box], state_box: Box, body: CarBody, n_bins: int = 36) -> list[Box]:
    """3-D obstacle boxes for the guard: the certified box must miss them for the body to miss every obstacle.

    The heading range [t0, t1] of ``state_box`` (X) is split into ``n_bins`` equal closed bins.  For an
    obstacle O = [o_lo, o_hi] and a bin [ta, tb] with body extent [e_lo, e_hi] (``CarBody.extent``):
    emit [o_lo - e_hi, o_hi - e_lo] x [ta, tb], clipped to X (skipped when outside it).

    Soundness: suppose a state s = (p, theta) in X has its body meeting O.  Then some body point
    p + R(theta) q (q in the rectangle) lies in O, and theta lies in some bin [ta, tb] (the bins cover the
    heading range of X), so R(theta) q is in [e_lo, e_hi] and p = (p + R(theta) q) - R(theta) q lies in
    [o_lo - e_hi, o_hi - e_lo]: s is in that bin's emitted box (and in X, so the clipping keeps it).
    Contrapositive: a certified box inside X that is disjoint from every emitted box contains only states
    whose body misses O.  Extents are rounded outward (``rotated_extent``), and the subtraction is rounded
    outward too.  More bins make the growth tighter (the body sweeps less per bin) at the cost of more boxes.
    """
    if state_box.dim != 3:
        raise ValueError(f"guard_obstacles: state_box must be (px, py, theta), got dimension {state_box.dim}")
    if int(n_bins) != n_bins or n_bins < 1:
        raise ValueError(f"guard_obstacles: n_bins must be an integer >= 1, got {n_bins!r}")
    n_bins = int(n_bins)
    t0, t1 = float(state_box.lower[2]), float(state_box.upper[2])
    edges = np.linspace(t0, t1, n_bins + 1)
    edges[0], edges[-1] = t0, t1
    out: list[Box] = []
    for i, o in enumerate(obstacles_2d):
        if o.dim != 2:
            raise ValueError(f"guard_obstacles: obstacle {i} must be a planar (x, y) box, got dimension {o.dim}")
    for k in range(n_bins):
        ta, tb = edges[k], edges[k + 1]
        e_lo, e_hi = body.extent(ta, tb)
        for o in obstacles_2d:
            lo = np.nextafter(o.lower - e_hi, -np.inf)
            hi = np.nextafter(o.upper - e_lo, np.inf)
            g = Box(np.r_[lo, ta], np.r_[hi, tb]).intersect(state_box)
            if g is not None:
                out.append(g)
    return out


def edge_walls(plane_box: Box) -> list[Box]:
    """X's plane edges as four walls of zero thickness (degenerate boxes on the edges): grown by the body
    (``guard_obstacles``) they keep the whole body, not only the rear axle, inside X's plane."""
    (x0, y0), (x1, y1) = plane_box.lower, plane_box.upper
    return [Box([x0, y0], [x0, y1]), Box([x1, y0], [x1, y1]), Box([x0, y0], [x1, y0]), Box([x0, y1], [x1, y1])]
