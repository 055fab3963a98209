"""The rest state at the goal: where a system with inertia should stop, derived from its net.

A goal in the plane leaves the other states (a velocity, a heading) free, but the guard aims at a full
state: copying the last waypoint's speed makes it drive through the goal at speed and on.  ``rest_state``
finds, next to a given state, a fixed point of the net with the plane position kept: the other states z and
a grid control u with f~((p, z), u) ~ (p, z).  Plain numpy; a sampled estimate, never a bound (the guard's
certificate does not depend on it: it only picks the target the guard steers to).
"""
from __future__ import annotations

import numpy as np

from ..boxes import Box
from ..model import ReluMLP

__all__ = ["rest_state"]


def _control_grid(control_box: Box, per_axis: int) -> np.ndarray:
    axes = [np.linspace(lo, hi, per_axis) for lo, hi in zip(control_box.lower, control_box.upper)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, control_box.dim)
    return np.vstack([grid, control_box.center[None]])


def rest_state(model: ReluMLP, state_box: Box, control_box: Box, near, plane=(0, 1), scale=None, eps=None, *,
               fixed=(), values: int = 21, per_axis: int = 5, sweeps: int = 3) -> np.ndarray:
    """``near`` with its plane dimensions (and ``fixed``) kept and every other dimension moved to make the state
    most nearly a fixed point of the net under some control of a grid on U (``per_axis`` per axis and U's centre).

    The one-step residual of x under u, in units of ``scale`` (what one step can change per dimension,
    ``step_scales.step_reach``; so metres and radians count alike), is the l2 norm of the plane's displacement
    (a heading does not change how far a unicycle moves) plus the l1 norm of the other dimensions' changes; a
    state's score is its least residual over the grid.  Coordinate descent over ``values`` candidates per free
    dimension (X's range, evenly, and the current value), ``sweeps`` times: each takes its least-score value,
    except that a dimension whose score varies by no more than the net's own noise, 2 max(eps / scale) + 0.01
    (``eps``: the model's eps_x), keeps ``near``'s value.  A unicycle's heading stays and its speed goes to 0,
    a double integrator's velocities go to 0."""
    x = np.array(near, dtype=np.float64)
    n, P = x.size, list(plane)
    scale = np.ones(n) if scale is None else np.asarray(scale, float)
    scale = np.where(scale > 0, scale, 1.0)
    tie = 0.01 + (0.0 if eps is None else 2.0 * float(np.max(np.asarray(eps, float) / scale)))
    free = [d for d in range(n) if d not in set(P) | set(fixed)]
    other = [d for d in range(n) if d not in set(P)]
    U = _control_grid(control_box, per_axis)

    def score(X: np.ndarray) -> np.ndarray:   # (k, n) -> (k,): the least residual over the control grid
        k = len(X)
        Xr, Ur = np.repeat(X, len(U), axis=0), np.tile(U, (k, 1))
        r = (model.step(Xr, Ur) - Xr) / scale
        r = np.linalg.norm(r[:, P], axis=1) + np.abs(r[:, other]).sum(axis=1)
        return r.reshape(k, len(U)).min(axis=1)

    for _ in range(sweeps):
        before = x.copy()
        for d in free:
            cand = np.unique(np.append(np.linspace(state_box.lower[d], state_box.upper[d], values), x[d]))
            X = np.broadcast_to(x, (cand.size, n)).copy()
            X[:, d] = cand
            s = score(X)
            # a dimension the score hardly depends on (a heading at rest) keeps near's value; else its argmin
            x[d] = near[d] if s.max() - s.min() <= tie else cand[int(np.argmin(s))]
        if np.array_equal(x, before):
            break
    return x
