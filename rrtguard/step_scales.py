"""What one model step can change, per state dimension: the scales a system with inertia is measured in.

Plain numpy over a ``ReluMLP`` f~ and the boxes X, U; sampled (seeded, so reproducible), never a bound:
* ``step_reach``: the largest change |f~(x, u)_d - x_d| over X x U -- the planner's full-state metric
  (``planning.rrt.metric_weights``) and the custom systems' waypoint popping use it;
* ``stopping_distance``: an estimate of how far the plane position runs on while the other states (a velocity)
  come back from the edge of X to its centre -- the planner's default clearance for custom systems;
* ``control_authority``: how far the control alone moves f~(x, .)_d at a fixed x, the half-width of the interval
  image of {x} x U (Prop. 2 with a point x), its median over X -- the guard's objective weights use it.
"""
from __future__ import annotations

import numpy as np

from .boxes import Box
from .model import ReluMLP

__all__ = ["step_reach", "control_authority", "stopping_distance"]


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


def stopping_distance(model: ReluMLP, state_box: Box, control_box: Box, plane=(0, 1)) -> float:
    """0.5 k r_plane: k = max over the non-plane states d of ceil(half_width_X[d] / r_d) steps to bring d from X's
    edge to its centre (r = ``step_reach``), the position moving at most r_plane per step and on average half of
    it while braking (exact for the double integrator from full speed: v_max^2 / (2 a_max) = 0.5 k dt v_max).
    An estimate, not a bound; 0 when every state is in the plane."""
    r = step_reach(model, state_box, control_box)
    P = [int(plane[0]), int(plane[1])]
    others = [d for d in range(state_box.dim) if d not in P and r[d] > 0]
    if not others:
        return 0.0
    k = max(int(np.ceil(state_box.half_width[d] / r[d] - 1e-9)) for d in others)
    return 0.5 * k * float(np.max(r[P]))
