"""What one model step can change, per state dimension: the scales a system with inertia is measured in.

Plain numpy over a ``ReluMLP`` f~ and the boxes X, U; sampled (seeded, so reproducible), never a bound:
* ``step_reach``: the largest change |f~(x, u)_d - x_d| over X x U -- the planner's full-state metric
  (``planning.rrt.metric_weights``) and the custom systems' waypoint popping use it;
* ``stopping_distance``: how far the plane position runs on while braking as hard as the grid of controls allows,
  simulated from X's corners (l2 in the plane); ``stopping_extent``, the same run per plane dimension in that
  dimension's units -- the planner's default clearance for custom systems; ``stopping_steps``, the steps that
  takes -- the planner's default ``hold`` for custom systems;
* ``control_authority``: how far the control alone moves f~(x, .)_d at a fixed x, the half-width of the interval
  image of {x} x U (Prop. 2 with a point x), its median over X -- the guard's objective weights use it;
  ``control_spread``, the same from sampled controls instead of the interval image (never wider; equal for a net
  that is affine in u) -- the invariant command's control grid uses it.
"""
from __future__ import annotations

import numpy as np

from .boxes import Box
from .model import ReluMLP

__all__ = ["step_reach", "control_authority", "control_spread", "drift_weights", "stopping_distance", "stopping_extent",
           "stopping_steps"]


def step_reach(model: ReluMLP, state_box: Box, control_box: Box, n: int = 2048) -> np.ndarray:
    """max |f~(x, u)_d - x_d| per state dimension d over n uniform samples of X x U plus U's corners at X's
    centre."""
    rng = np.random.default_rng(0)
    x, u = state_box.sample(rng, n), control_box.sample(rng, n)
    corners = control_box.corners()
    x = np.vstack([x, np.broadcast_to(state_box.center, (len(corners), state_box.dim))])
    u = np.vstack([u, corners])
    return np.max(np.abs(model.step(x, u) - x), axis=0)


def control_authority(model: ReluMLP, state_box: Box, control_box: Box, n: int = 256) -> np.ndarray:
    """Median over n sampled states x of the half-width of f~({x} x U)'s interval box, per state dimension (for a
    linear f~ = A x + B u exactly |B| half_width(U))."""
    rng = np.random.default_rng(0)
    x = state_box.sample(rng, n)
    lo, hi = model.interval_bounds(np.hstack([x, np.broadcast_to(control_box.lower, (n, control_box.dim))]),
                                   np.hstack([x, np.broadcast_to(control_box.upper, (n, control_box.dim))])).output
    return np.median((hi - lo) / 2, axis=0)


def control_spread(model: ReluMLP, state_box: Box, control_box: Box, n: int = 256, m: int = 64) -> np.ndarray:
    """Median over n sampled states x of half the range of f~(x, u)_d over U's corners and m sampled controls, per
    state dimension: ``control_authority`` without the interval image's overestimate (a net with cancellations, the
    hand-built car's, moves far less with u than its interval image says); for f~ = A x + B u the same number."""
    rng = np.random.default_rng(0)
    x = state_box.sample(rng, n)
    u = np.vstack([control_box.corners(), control_box.sample(rng, m)])
    f = model.step(np.repeat(x, len(u), axis=0), np.tile(u, (n, 1))).reshape(n, len(u), -1)
    return np.median((f.max(axis=1) - f.min(axis=1)) / 2, axis=0)


def drift_weights(model: ReluMLP, state_box: Box, control_box: Box) -> np.ndarray:
    """Per state dimension, how much of one step's motion the control does not set: 1 - a_d / r_d, clipped to
    [0, 1], with a the ``control_authority`` and r the ``step_reach``.  A position moved by its velocity gets
    nearly 1 (the double integrator with |a| <= 1, dt = 0.1: 1 - 0.01 / 0.1 = 0.9), a velocity the control sets
    directly 0, a state no step moves 0.  Braking means stopping the drift: ``stopping_distance`` minimises
    the plane's motion weighted by it, and the default clearance keeps braking room only in drift dimensions."""
    a, r = control_authority(model, state_box, control_box), step_reach(model, state_box, control_box)
    return np.clip(1.0 - a / np.where(r > 0, r, 1.0), 0.0, 1.0) * (r > 0)


def stopping_distance(model: ReluMLP, state_box: Box, control_box: Box, plane=(0, 1), n: int = 64,
                      max_steps: int = 200, grid: int = 5) -> float:
    """How far the plane position runs on while the system brakes: from X's corners and n sampled states, each
    step applies the grid control (``grid`` per axis, corners included) that moves the plane position least (l2,
    each plane dimension weighted by its ``drift_weights`` relative to the larger: equal for a plane of two
    positions; a plane (p, v) brakes p),
    while each step moves it less than the one before and by at least 5% of the largest one-step reach; the
    largest total l2 distance.  The
    double integrator with |a| <= 1, dt = 0.1 from 1 m/s: 0.09 + 0.08 + ... + 0.01 = 0.45 m.  A greedy estimate by
    simulation of the net, not a bound; the heading of a unicycle, say, does not count (it moves no position)."""
    return _braking(model, state_box, control_box, plane, n, max_steps, grid)[0]


def stopping_extent(model: ReluMLP, state_box: Box, control_box: Box, plane=(0, 1), n: int = 64,
                    max_steps: int = 200, grid: int = 5) -> np.ndarray:
    """``stopping_distance``'s braking runs per plane dimension: the largest distance (sum of |step|) any run
    moves in each of the two plane dimensions, each in its own units.  The double integrator with |a| <= 1,
    dt = 0.1 from 1 m/s on both axes: 0.45 m on each (an axis-aligned wall needs 0.45 m, not the diagonal's
    sqrt(2) 0.45)."""
    return _braking(model, state_box, control_box, plane, n, max_steps, grid)[2]


def stopping_steps(model: ReluMLP, state_box: Box, control_box: Box, plane=(0, 1), n: int = 64,
                   max_steps: int = 200, grid: int = 5) -> int:
    """The most steps braking takes in ``stopping_distance``'s simulation (0 for a system that never moves the
    plane on its own): the double integrator with |a| <= 1, dt = 0.1 from 1 m/s, 9 steps of 0.09 ... 0.01 m.
    The planner's default ``hold`` for custom systems: one held motion about as long as a stop."""
    return _braking(model, state_box, control_box, plane, n, max_steps, grid)[1]


def _braking(model: ReluMLP, state_box: Box, control_box: Box, plane, n: int, max_steps: int,
             grid: int) -> tuple[float, int, np.ndarray]:
    """(``stopping_distance``, ``stopping_steps``, ``stopping_extent``) from one braking simulation."""
    rng = np.random.default_rng(0)
    corners = state_box.corners()
    corners = corners[rng.permutation(len(corners))[:64]]
    x = np.vstack([corners, state_box.sample(rng, n)])
    axes = [np.linspace(lo, hi, grid) for lo, hi in zip(control_box.lower, control_box.upper)]
    U = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, control_box.dim)
    P = [int(plane[0]), int(plane[1])]
    reach = step_reach(model, state_box, control_box)[P]
    w = drift_weights(model, state_box, control_box)[P]
    w = w / w.max() if w.max() > 0 else np.ones(2)
    # stopped: a step moves less than 5% of the largest one-step reach (a coarse grid may never reach rest exactly)
    stop = 0.05 * float(np.max(w * reach))
    total, steps = np.zeros(len(x)), np.zeros(len(x), dtype=np.int64)
    per_dim = np.zeros((len(x), 2))
    prev = np.full(len(x), np.inf)
    moving = np.ones(len(x), dtype=bool)
    for _ in range(max_steps):
        if not moving.any():
            break
        xm = x[moving]
        nxt = model.step(np.repeat(xm, len(U), axis=0), np.tile(U, (len(xm), 1))).reshape(len(xm), len(U), -1)
        # brake: the grid control that moves the plane least, each dimension weighted by how much of its motion
        # is drift (a velocity the control sets directly is not "moving"; a position is)
        d = np.linalg.norm(w * (nxt[:, :, P] - xm[:, None, P]), axis=2)
        k = np.argmin(d, axis=1)
        best = d[np.arange(len(xm)), k]
        moved = np.linalg.norm(nxt[np.arange(len(xm)), k][:, P] - xm[:, P], axis=1)
        idx = np.flatnonzero(moving)
        # braking is over once a step no longer moves less than the one before (at rest, or a coarse grid
        # oscillating about rest) or moves less than ``stop``; that step is not counted
        done = (best >= prev[idx]) | (best < stop)
        total[idx[~done]] += moved[~done]
        per_dim[idx[~done]] += np.abs(nxt[np.arange(len(xm)), k][:, P] - xm[:, P])[~done]
        steps[idx[~done]] += 1
        prev[idx] = best
        x[idx] = np.clip(nxt[np.arange(len(xm)), k], state_box.lower, state_box.upper)
        moving[idx[done]] = False
    return float(np.max(total)), int(np.max(steps)), per_dim.max(axis=0)
