"""Localization: what the controller learns about the state each step, as a measurement y_k and a bound eps_y,k.

The paper's eq. (y_bound): y_k = x_k + w_y with |w_y| <= eps_y.  ``BoxSensor`` is the robot's sensor
(a fixed bound).  The car uses set-theoretic localization from beacons (``BeaconLocalizer``), whose bound
changes every step.  Plain numpy (+ shapely for the car); no solver here.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .boxes import Box, as_vector

__all__ = ["Measurement", "BoxSensor", "BeaconLocalizer"]


@dataclass(frozen=True)
class Measurement:
    """y and eps_y for the guard; ``info`` carries extras for plots (e.g. the car's localization polygon)."""

    y: np.ndarray
    eps_y: np.ndarray
    info: dict = field(default_factory=dict)


class BoxSensor:
    """y = x + w_y, |w_y| <= eps_y, w_y drawn by ``draw(rng, eps, mode)``."""

    def __init__(self, eps_y):
        self.eps_y = as_vector(eps_y, "eps_y", nonneg=True)

    def measure(self, x_true, rng: np.random.Generator, draw, prior: Box | None = None) -> Measurement:
        w = draw(rng, self.eps_y)
        return Measurement(y=np.asarray(x_true, float) + w, eps_y=self.eps_y.copy(), info={})

    def biased_noise(self, x_true, direction, eps) -> np.ndarray:
        """The noise (inside its bound ``eps``) that makes the state look shifted by -``direction`` (signs):
        y = x - eps_y * d (the adversary's measurement, ``rrtguard.adversary``); None for noise of another shape."""
        eps, d = np.asarray(eps, dtype=np.float64), np.asarray(direction, dtype=np.float64)
        return -eps * d if eps.shape == d.shape else None


# -- the car: set-theoretic localization from range-bearing beacons (section 5, after li2023set) -----------

_REL = 1e-9   # relative cushion on radii and angles: covers float error in cos/sin/hypot and shapely's overlay


def _wrap(a):
    """Angle(s) to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2 * np.pi)


def _ngon(center, radius: float, n: int, circumscribe: bool) -> np.ndarray:
    """Regular n-gon around ``center``: containing the disk of ``radius`` (circumscribe=True: its inscribed
    circle has that radius) or inside it (vertices on the circle)."""
    R = radius / np.cos(np.pi / n) if circumscribe else radius
    t = np.arange(n) * (2 * np.pi / n)
    return np.asarray(center)[None, :] + R * np.stack([np.cos(t), np.sin(t)], axis=1)


class BeaconLocalizer:
    """Range-bearing beacons -> a polygon P_xy holding the true position and an interval P_theta holding the
    true heading; y, eps_y = centre and half-size of the smallest box over P_xy x P_theta (eq. y_bound with a
    bound that changes every step, section 5).

    Beacon k at b_k measures range r_k = |p - b_k| + w_r (|w_r| <= range_noise) and bearing
    beta_k = atan2(b_k - p) - theta + w_b (|w_b| <= bearing_noise), the direction to the beacon relative to
    the heading.  Consistent sets:
    * range: the annulus r_k - noise <= |p - b_k| <= r_k + noise, as a polygon that contains it (outer ring
      circumscribes the outer circle, the hole is inscribed in the inner circle, radii padded by _REL);
    * heading: theta = atan2(b_k - p) - beta_k - w_b for some p in P_xy, so theta lies in the arc
      [min dir - beta_k - noise, max dir - beta_k + noise], dir ranging over the directions from the convex
      hull of P_xy to b_k (extreme at hull vertices when b_k is outside the hull; beacons inside it or arcs
      of width >= pi are skipped: they give no safe information).
    P_xy = intersection of the annuli (and of the prior box's (x, y) part when given); P_theta = the
    intersection of the arcs, unwrapped onto the real interval ``theta_range`` (X's heading range), or onto the
    prior's heading range when given (hull of the pieces, so it stays an interval).
    """

    def __init__(self, beacons, range_noise: float = 0.1, bearing_noise: float = float(np.deg2rad(1.0)),
                 theta_range=(-np.pi, np.pi), max_chord_error: float = 0.005):
        b = np.array(beacons, dtype=np.float64) if beacons is not None else None
        if b is None or b.ndim != 2 or b.shape[1] != 2 or b.shape[0] < 2:
            raise ValueError(f"beacons: expected a (K, 2) array of positions with K >= 2, got shape "
                             f"{None if b is None else b.shape}")
        if not np.all(np.isfinite(b)):
            raise ValueError("beacons: every coordinate must be finite")
        for name, v in (("range_noise", range_noise), ("bearing_noise", bearing_noise),
                        ("max_chord_error", max_chord_error)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
        if not (bearing_noise < np.pi / 4):
            raise ValueError(f"bearing_noise: must be < pi/4 rad, got {bearing_noise!r}")
        t0, t1 = float(theta_range[0]), float(theta_range[1])
        if not (np.isfinite(t0) and np.isfinite(t1) and t0 < t1):
            raise ValueError(f"theta_range: expected finite lo < hi, got {theta_range!r}")
        self.beacons = b
        self.range_noise = float(range_noise)
        self.bearing_noise = float(bearing_noise)
        self.theta_range = (t0, t1)
        self.max_chord_error = float(max_chord_error)

    @staticmethod
    def default_beacons(plane_box: Box | None = None, n: int = 8) -> np.ndarray:
        """A ring of n beacons around the plane box (radius 0.6 x its larger width: just outside the box sides)."""
        plane_box = plane_box or Box([-50.0, -50.0], [50.0, 50.0])
        c = plane_box.center
        rad = 0.6 * float(np.max(plane_box.width))
        t = np.arange(n) * (2 * np.pi / n) + np.pi / n
        return c[None, :] + rad * np.stack([np.cos(t), np.sin(t)], axis=1)

    @classmethod
    def default_for(cls, scenario, **kw) -> BeaconLocalizer:
        """Beacons from ``scenario.beacons``, or the default ring around its plane box; heading range from X."""
        beacons = scenario.beacons if scenario.beacons is not None else cls.default_beacons(scenario.plane_box)
        kw.setdefault("theta_range", (float(scenario.state_box.lower[2]), float(scenario.state_box.upper[2])))
        return cls(beacons, **kw)

    def _n_sides(self, radius: float) -> int:
        # circumscribed n-gon overshoots by R (1/cos(pi/n) - 1): keep it below max_chord_error
        if radius <= self.max_chord_error:
            return 16
        n = int(np.ceil(np.pi / np.arccos(radius / (radius + self.max_chord_error))))
        return int(min(max(n, 16), 4096))

    def _annulus(self, center, r_lo: float, r_hi: float, window):
        from shapely.geometry import Polygon

        r_hi = r_hi * (1 + _REL) + _REL
        outer = Polygon(_ngon(center, r_hi, self._n_sides(r_hi), circumscribe=True))
        shape = outer.intersection(window) if window is not None else outer
        r_lo = r_lo * (1 - _REL) - _REL
        if r_lo > 0:
            shape = shape.difference(Polygon(_ngon(center, r_lo, self._n_sides(r_lo), circumscribe=False)))
        return shape

    def measure(self, x_true, rng: np.random.Generator, draw, prior: Box | None = None) -> Measurement:
        """Simulate one round of beacon measurements at ``x_true`` and localize (see the class docstring)."""
        x = np.asarray(x_true, dtype=np.float64)
        K = self.beacons.shape[0]
        w = np.asarray(draw(rng, np.r_[np.full(K, self.range_noise), np.full(K, self.bearing_noise)]), float)
        # the noise model is bounded: never exceed it, whatever ``draw`` does
        w_r = np.clip(w[:K], -self.range_noise, self.range_noise)
        w_b = np.clip(w[K:], -self.bearing_noise, self.bearing_noise)
        d = self.beacons - x[None, :2]
        ranges = np.hypot(d[:, 0], d[:, 1]) + w_r
        bearings = _wrap(np.arctan2(d[:, 1], d[:, 0]) - x[2] + w_b)
        return self.localize(ranges, bearings, prior)

    def biased_noise(self, x_true, direction, eps) -> np.ndarray:
        """Ranges and bearings (noise inside ``eps``: K ranges then K bearings) that make the position look
        shifted by -d and the heading by -d_theta (``direction`` = d, signs per state): range k shrinks when -d
        points toward beacon k; bearing_k = atan2(b_k - p) - theta + w_b, so the heading estimate is theta - w_b.
        None for noise of another shape."""
        eps = np.asarray(eps, dtype=np.float64)
        d = np.asarray(direction, dtype=np.float64)
        if eps.shape != (2 * len(self.beacons),):
            return None
        away = np.asarray(x_true, dtype=np.float64)[:2] - self.beacons          # beacon k -> robot
        s_r = -np.sign(away @ d[:2])                                              # d . (p - b_k) > 0: shorter range
        s_b = np.full(len(self.beacons), d[2] if d.size > 2 else 0.0)
        return eps * np.r_[s_r, s_b]

    def localize(self, ranges, bearings, prior: Box | None = None) -> Measurement:
        """P_xy, P_theta and the box measurement from given ranges and bearings (one per beacon)."""
        from shapely.geometry import Point
        from shapely.geometry import box as sbox

        ranges = np.asarray(ranges, dtype=np.float64)
        bearings = np.asarray(bearings, dtype=np.float64)
        # a cheap box first (each outer disk's bounding box), so the polygons stay small
        r_hi = ranges + self.range_noise
        lo = np.max(self.beacons - r_hi[:, None], axis=0)
        hi = np.min(self.beacons + r_hi[:, None], axis=0)
        if prior is not None:
            lo = np.maximum(lo, prior.lower[:2])
            hi = np.minimum(hi, prior.upper[:2])
        pad = _REL * (1 + np.abs(lo) + np.abs(hi))
        lo, hi = lo - pad, hi + pad
        if np.any(lo > hi):
            raise RuntimeError("localization: the measurements are inconsistent with each other or the prior box")
        shape = sbox(lo[0], lo[1], hi[0], hi[1])
        order = np.argsort(ranges)       # nearest beacons first: they cut the most
        for k in order:
            shape = self._annulus(self.beacons[k], ranges[k] - self.range_noise, ranges[k] + self.range_noise, shape)
            if shape.is_empty:
                raise RuntimeError("localization: the measurements are inconsistent (empty position set)")
        poly = shape if shape.geom_type == "Polygon" else shape.convex_hull
        hull = shape.convex_hull
        hx, hy = hull.exterior.coords.xy if hull.geom_type == "Polygon" else (None, None)
        # heading: arcs from each beacon outside the hull, intersected as intervals on the circle
        centre = None
        half = None
        if hx is not None:
            verts = np.stack([np.asarray(hx), np.asarray(hy)], axis=1)
            for k in range(self.beacons.shape[0]):
                b = self.beacons[k]
                if hull.buffer(1e-6).contains(Point(b)):
                    continue
                dirs = np.arctan2(b[1] - verts[:, 1], b[0] - verts[:, 0])
                ref = np.arctan2(b[1] - hull.centroid.y, b[0] - hull.centroid.x)
                dev = _wrap(dirs - ref)
                a_lo = ref + dev.min() - bearings[k] - self.bearing_noise
                a_hi = ref + dev.max() - bearings[k] + self.bearing_noise
                a_lo -= _REL * (1 + abs(a_lo))
                a_hi += _REL * (1 + abs(a_hi))
                if a_hi - a_lo >= np.pi:
                    continue
                c, h = 0.5 * (a_lo + a_hi), 0.5 * (a_hi - a_lo)
                if centre is None:
                    centre, half = c, h
                    continue
                # intersect two arcs shorter than pi: one connected piece; shift c next to centre
                c = centre + _wrap(c - centre)
                nlo, nhi = max(centre - half, c - h), min(centre + half, c + h)
                if nlo > nhi:
                    raise RuntimeError("localization: the bearings are inconsistent (empty heading set)")
                centre, half = 0.5 * (nlo + nhi), 0.5 * (nhi - nlo)
        # the prior's heading range when given (a box certified to hold the state: inside X's range, or past its
        # seam when the guard wraps the heading), else X's
        t_lo, t_hi = self.theta_range if prior is None else (float(prior.lower[2]), float(prior.upper[2]))
        if centre is not None:
            # real representatives arc + 2 pi k that meet [t_lo, t_hi]; hull of the pieces
            k0 = int(np.floor((t_lo - (centre + half)) / (2 * np.pi)))
            k1 = int(np.ceil((t_hi - (centre - half)) / (2 * np.pi)))
            pieces = []
            for kk in range(k0, k1 + 1):
                a, b_ = centre - half + 2 * np.pi * kk, centre + half + 2 * np.pi * kk
                a, b_ = max(a, t_lo), min(b_, t_hi)
                if a <= b_:
                    pieces.append((a, b_))
            if not pieces:
                raise RuntimeError("localization: the bearings are inconsistent with the heading range")
            t_lo, t_hi = min(p[0] for p in pieces), max(p[1] for p in pieces)
        bx0, by0, bx1, by1 = shape.bounds
        lo = np.array([bx0, by0, t_lo])
        hi = np.array([bx1, by1, t_hi])
        y = 0.5 * (lo + hi)
        eps = np.nextafter(np.maximum(hi - y, y - lo), np.inf)
        eps = eps + _REL * (1 + np.abs(y))
        return Measurement(y=y, eps_y=eps, info={"polygon": poly, "theta": (float(t_lo), float(t_hi))})
