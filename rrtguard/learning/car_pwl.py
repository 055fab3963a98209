"""A hand-built car net: the kinematic bicycle's increment written as a piecewise-linear ReLU net, no training.

It has the pass-through form of ``car_model`` (px, py, theta, v, delta each carried by an exact neuron), so
``bound.bound_eps_x`` bounds its error rigorously and the guard, the planner and ``rrtguard invariant`` take it as
they take the trained 8-4 net (``--model FILE``).  The increment g = x+ - x of eq. (car model), section 5, is
rewritten with products of two factors only:

    g1 = dt v cos(d) cos(th) = (dt / 2) v [cos(th + d) + cos(th - d)]
    g2 = dt v cos(d) sin(th) = (dt / 2) v [sin(th + d) + sin(th - d)]
    g3 = (dt / l) v sin(d)

* hidden layer 1: the interpolants of cos and sin on phi = th + d and on phi = th - d (nodes every ``h_angle``,
  shared by cos and sin), of sin on d (nodes every ``h_delta``), and v; each interpolant is written about 0:
  its slope there, plus a ramp ReLU(phi - t) per node t > 0 and ReLU(t - phi) per node t < 0, so the fewest
  ramps are active near 0;
* hidden layer 2: each product v c = ((v + c)^2 - (v - c)^2) / 4 (c = C+ + C-, S+ + S-, sin d), each square the
  interpolant of w^2 on nodes every ``h_square`` (convex: all ramps of one sign);
* output: x + (dt / 2) v c_1, (dt / 2) v c_2, (dt / l) v c_3.

A priori, |interpolant of cos or sin - cos or sin| <= h_angle^2 / 8 and the square's interpolant exceeds w^2 by
at most h_square^2 / 4, so |e_1|, |e_2| <= (dt / 2) (v_max h_angle^2 / 4 + h_square^2 / 16) and
|e_3| <= (dt / l) (v_max sin(d_max + h_delta) h_delta^2 / 8 + h_square^2 / 16) (``a_priori_error``; the squares'
node ranges hold every v +- c, so nothing is extrapolated on X x U); ``bound_eps_x`` gives the rigorous figure.
The defaults give about 0.0034 m, 0.0035 m, 0.0009 rad (the trained 8-4: 0.065 m, 0.065 m, 0.0175 rad), with
113 + 78 learned neurons (8 + 4): the guard's MILP has many more binaries (README, "The car maze").
"""
from __future__ import annotations

import numpy as np

from ..boxes import Box
from ..model import ReluMLP
from .car_model import _PASS_OFFSET, car_domain, check_kinematics

__all__ = ["car_pwl_net", "a_priori_error"]


class _Layer:
    """Rows (w, b) of one hidden layer's learned neurons, each added once (keyed)."""

    def __init__(self, n_in: int):
        self.n_in, self.rows, self.keys = n_in, [], {}

    def neuron(self, key, w, b: float) -> int:
        if key not in self.keys:
            self.keys[key] = len(self.rows)
            self.rows.append((np.asarray(w, np.float64), float(b)))
        return self.keys[key]

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([r[0] for r in self.rows]).reshape(-1, self.n_in), np.array([r[1] for r in self.rows])


def _nodes(lo: float, hi: float, h: float) -> np.ndarray:
    """Nodes every h on [lo, hi] widened to whole steps, with 0 a node when 0 lies in [lo, hi]."""
    if lo <= 0.0 <= hi:
        return h * np.arange(np.floor(lo / h), np.ceil(hi / h) + 1)
    return lo + h * np.arange(int(np.ceil((hi - lo) / h)) + 1)


def _interpolant(layer: _Layer, w, lo: float, hi: float, h: float, f) -> tuple[dict, float]:
    """The interpolant of f at nodes every h over z = w . input in [lo, hi], as (coefficients on ``layer``'s
    neurons, constant): slope at the node c nearest 0 (through ReLU(z - lo + 1) = z - lo + 1, exact on the
    domain), a ramp ReLU(z - t) per node t > c and ReLU(t - z) per node t <= c; extrapolated linearly."""
    w = np.asarray(w, np.float64)
    t = _nodes(lo, hi, h)
    y = f(t)
    s = np.diff(y) / np.diff(t)
    i0 = int(np.argmin(np.abs(t))) if len(t) > 2 else 0
    i0 = min(i0, len(s) - 1)
    coef: dict = {}
    lin = layer.neuron(("lin", tuple(w)), w, 1.0 - lo)
    coef[lin] = s[i0]
    const = y[i0] - s[i0] * (t[i0] - lo + 1.0)
    for j in range(i0 + 1, len(t) - 1):    # slope s[j] right of t[j]
        n = layer.neuron(("r", tuple(w), t[j]), w, -t[j])
        coef[n] = coef.get(n, 0.0) + (s[j] - s[j - 1])
    for j in range(1, i0 + 1):             # slope s[j - 1] left of t[j]
        n = layer.neuron(("l", tuple(w), t[j]), -w, t[j])
        coef[n] = coef.get(n, 0.0) + (s[j] - s[j - 1])
    return coef, const


def _add(*forms) -> tuple[dict, float]:
    coef: dict = {}
    const = 0.0
    for c, k in forms:
        for n, a in c.items():
            coef[n] = coef.get(n, 0.0) + a
        const += k
    return coef, const


def _row(form, n: int, v_neuron: int, v_offset: float, sign: float) -> tuple[np.ndarray, float]:
    """w . h1 + b = v + sign * c for the form c (v = ReLU(v - v_lo + 1) - (1 - v_lo))."""
    coef, const = form
    w = np.zeros(n)
    for i, a in coef.items():
        w[i] += sign * a
    w[v_neuron] += 1.0
    return w, sign * const - v_offset


def _square(layer: _Layer, key, w, b: float, lo: float, hi: float, h: float) -> tuple[list, float]:
    """The interpolant of z^2 at nodes lo + j h over z = w . h1 + b in [lo, hi]: lo^2 + (2 lo + h)(z - lo) +
    2 h sum_j ReLU(z - t_j) over the inner nodes; as ([(neuron, coefficient)], constant)."""
    t = lo + h * np.arange(int(np.ceil((hi - lo) / h)) + 1)
    terms = [(layer.neuron((key, "lin"), w, b - lo + 1.0), 2 * lo + h)]    # z - lo + 1, exact on the domain
    terms += [(layer.neuron((key, tj), w, b - tj), 2 * h) for tj in t[1:-1]]
    return terms, lo * lo - (2 * lo + h)


def car_pwl_net(kinematics, h_angle: float = 0.15, h_delta: float = 0.2, h_square: float = 0.5,
                X: Box | None = None, U: Box | None = None) -> ReluMLP:
    """The hand-built net of the module docstring for ``kinematics`` (``.dt``, ``.wheelbase``) on X x U
    (default ``car_domain()``: U grown by the actuator bound)."""
    check_kinematics(kinematics)
    for name, h in (("h_angle", h_angle), ("h_delta", h_delta), ("h_square", h_square)):
        if not (isinstance(h, (int, float)) and np.isfinite(h) and h > 0):
            raise ValueError(f"car_pwl_net: {name} must be a number > 0, got {h!r}")
    Xd, Ud = car_domain()
    X, U = X or Xd, U or Ud
    if X.dim != 3 or U.dim != 2:
        raise ValueError(f"car_pwl_net: X must have 3 dimensions and U 2, got {X.dim} and {U.dim}")
    (t_lo, t_hi), (v_lo, v_hi), (d_lo, d_hi) = (X.lower[2], X.upper[2]), (U.lower[0], U.upper[0]), \
        (U.lower[1], U.upper[1])
    if not (v_lo > -_PASS_OFFSET[3] and d_lo > -_PASS_OFFSET[4] and t_lo > -_PASS_OFFSET[2]):
        raise ValueError("car_pwl_net: X x U must lie where the pass-through neurons are exact")
    dt, b3 = float(kinematics.dt), float(kinematics.dt) / float(kinematics.wheelbase)
    L1 = _Layer(3)                          # inputs (theta, v, delta)
    plus, minus, delta = (1.0, 0.0, 1.0), (1.0, 0.0, -1.0), (0.0, 0.0, 1.0)
    p_lo, p_hi = t_lo + d_lo, t_hi + d_hi   # th + d; th - d spans [t_lo - d_hi, t_hi - d_lo]
    m_lo, m_hi = t_lo - d_hi, t_hi - d_lo
    c1 = _add(_interpolant(L1, plus, p_lo, p_hi, h_angle, np.cos), _interpolant(L1, minus, m_lo, m_hi, h_angle, np.cos))
    c2 = _add(_interpolant(L1, plus, p_lo, p_hi, h_angle, np.sin), _interpolant(L1, minus, m_lo, m_hi, h_angle, np.sin))
    c3 = _interpolant(L1, delta, d_lo, d_hi, h_delta, np.sin)
    iv = L1.neuron(("v",), (0.0, 1.0, 0.0), 1.0 - v_lo)
    n1 = len(L1.rows)
    L2 = _Layer(n1)
    # |c1|, |c2| <= 2 and |c3| <= max |sin| over d's nodes (interpolants: convex combinations of node values)
    ranges = (2.0, 2.0, float(np.max(np.abs(np.sin(_nodes(d_lo, d_hi, h_delta))))))
    gains = (dt / 2, dt / 2, b3)
    terms_all, consts = [], np.zeros(3)
    for i, (form, c_max, gain) in enumerate(zip((c1, c2, c3), ranges, gains, strict=True)):
        lo, hi = v_lo - c_max, v_hi + c_max
        for sign in (1.0, -1.0):           # v c = (sq(v + c) - sq(v - c)) / 4
            w, b = _row(form, n1, iv, 1.0 - v_lo, sign)
            terms, k = _square(L2, (i, sign), w, b, lo, hi, h_square)
            terms_all += [(i, n, sign * gain / 4 * a) for n, a in terms]
            consts[i] += sign * gain / 4 * k
    n2 = len(L2.rows)
    readout = np.zeros((3, n2))
    for i, n, a in terms_all:
        readout[i, n] += a
    A1, c1b = L1.arrays()
    A2, c2b = L2.arrays()
    npt = _PASS_OFFSET.size
    W1 = np.zeros((n1 + npt, 5))
    W1[:n1, 2:] = A1
    W1[n1:] = np.eye(npt)
    W2 = np.zeros((n2 + npt, n1 + npt))
    W2[:n2, :n1] = A2
    W2[n2:, n1:] = np.eye(npt)
    W3 = np.zeros((3, n2 + npt))
    W3[:, :n2] = readout
    W3[:, n2:n2 + 3] = np.eye(3)            # x + g: px, py, theta from their pass-through neurons
    return ReluMLP([(W1, np.r_[c1b, _PASS_OFFSET]), (W2, np.r_[c2b, np.zeros(npt)]),
                    (W3, consts - _PASS_OFFSET[:3])], name=f"car pwl net {n1}-{n2}")


def a_priori_error(kinematics, h_angle: float = 0.15, h_delta: float = 0.2, h_square: float = 0.5,
                   U: Box | None = None) -> np.ndarray:
    """The module docstring's bound on |f - f~| per output for ``car_pwl_net`` with these steps (looser than
    ``bound_eps_x``'s; the tests hold the net to it)."""
    U = U or car_domain()[1]
    v_max = float(np.max(np.abs([U.lower[0], U.upper[0]])))
    d_max = min(float(np.max(np.abs([U.lower[1], U.upper[1]]))) + h_delta, np.pi / 2)
    dt, b3 = float(kinematics.dt), float(kinematics.dt) / float(kinematics.wheelbase)
    xy = dt / 2 * (v_max * h_angle ** 2 / 4 + h_square ** 2 / 16)
    return np.array([xy, xy, b3 * (v_max * np.sin(d_max) * h_delta ** 2 / 8 + h_square ** 2 / 16)])
