"""Safe for good with real inertia: a double integrator driven at full speed into a wall, filtered with and without C.

    python examples/wall_double_integrator.py [--out runs/wall_di.png]

x = (p, v), |a| <= 1 m/s^2, dt = 0.1 s, the speed saturating at 1 m/s (``double_integrator_net``: the exact
dynamics as a 3-2-2-2 ReLU net), walls at p = 0 and p = 4 (the edges of X); the true system adds |w_x| <= eps_x,
the sensor |w_y| <= eps_y, the actuator |w_u| <= eps_u.  The policy pushes a = +1 always.  The horizon-1 guard
without C keeps each next box inside X, but lets the speed build up until no braking is left: it runs out of
certified controls at the wall (the nominal action is then applied, and it hits the wall).  With C
(``InvariantSet.compute``, a few seconds) it brakes in time and holds, for as long as the run goes.
"""
from __future__ import annotations

import argparse

import numpy as np

from rrtguard import Box, SafetyGuard
from rrtguard.control.invariant import InvariantSet
from rrtguard.model import double_integrator_net

X, U = Box([0.0, -1.2], [4.0, 1.2]), Box([-1.0], [1.0])
EPS_X, EPS_U, EPS_Y = np.array([0.002, 0.002]), np.array([0.02]), np.array([0.005, 0.01])
NET = double_integrator_net()


def run(guard, steps: int = 150, seed: int = 0):
    """(true states, steps in the wall (p outside [0, 4]), infeasible steps)."""
    rng = np.random.default_rng(seed)
    x, xs, wall, infeasible = np.array([1.0, 0.0]), [], 0, 0
    for _ in range(steps):
        y = x + rng.uniform(-EPS_Y, EPS_Y)
        res = guard.filter(y, EPS_Y, [1.0])
        infeasible += not res.ok
        u = res.u if res.ok else np.array([1.0])
        x = NET.step(x, U.clip_point(u + rng.uniform(-EPS_U, EPS_U))) + rng.uniform(-EPS_X, EPS_X)
        wall += not X.contains(x)
        xs.append(x)
    return np.array(xs), wall, infeasible


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/wall_di.png")
    args = ap.parse_args(argv)
    C = InvariantSet.compute(NET, X, U, EPS_X, EPS_U, EPS_Y, cells=(160, 96), controls=11)
    print(f"C: {C.n_cells} of {C.mask.size} cells, volume fraction {C.volume_fraction:.3f}, {C.seconds:.1f} s")
    for label, g in (("horizon 1", SafetyGuard(NET, X, U, EPS_X, EPS_U)),
                     ("horizon 1 + C", SafetyGuard(NET, X, U, EPS_X, EPS_U, invariant=C))):
        xs, wall, inf = run(g)
        print(f"{label}: {len(xs)} steps, {wall} in the wall, {inf} infeasible, largest p = {xs[:, 0].max():.3f} m")
    from rrtguard.plotting import plot_invariant

    plot_invariant(C, args.out, labels=("p [m]", "v [m/s]"), trajectory=xs)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
