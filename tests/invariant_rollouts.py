"""Rollouts of the theorem's policy (``rrtguard.control.invariant_policy.WitnessPolicy``) for the invariant tests.

From states sampled in C: measurements anywhere within eps_y (uniform, or at the corners), the applied control
u~ + w_u clipped into U, the true next state f~(x, u) + w_x; counts the steps with no certified control, with the
true state unsafe or outside its certified box, and with the state out of C for more than C.steps steps."""
from __future__ import annotations

import numpy as np

from rrtguard.control.invariant_policy import WitnessPolicy
from rrtguard.periodic import contains_mod


def rollouts(C, net, X, U, eps_x, eps_u, eps_y, obstacles, rng, n_starts, n_steps, nominal=None, mode="uniform",
             truth=None, wrap=None, first_in_c=False):
    """``first_in_c``: draw each start and its first measurement until the measured box lies in C (the extra
    assumption of a set with hulls "in C")."""
    pol = WitnessPolicy(C, net, X, U, eps_x, eps_u, obstacles)
    step = truth or (lambda x, u, wx: net.step(x, u) + wx)
    c_lo, c_hi = C.cells.bounds()
    ids = np.flatnonzero(C.alive)
    n_x, n_u = X.dim, U.dim
    out = {"steps": 0, "unsafe": 0, "none": 0, "late": 0, "outside_box": 0, "witness": 0, "tail": 0, "nominal": 0}

    def draw(n):
        return rng.choice([-1.0, 1.0], n) if mode == "corners" else rng.uniform(-1, 1, n)

    for _ in range(n_starts):
        for _ in range(10_000):
            k = ids[rng.integers(ids.size)]
            x = rng.uniform(c_lo[k], c_hi[k])
            y0 = x + draw(n_x) * eps_y
            lo, hi = np.maximum(y0 - eps_y, X.lower), np.minimum(y0 + eps_y, X.upper)
            if not first_in_c or C.alive[C.cells.leaves_meeting(lo, hi)].all():
                break
        else:   # C too thin for a measured box inside it: no start meets the assumption
            out["no_start"] = out.get("no_start", 0) + 1
            continue
        pol.reset()
        since_c = 0
        for i in range(n_steps):
            y = y0 if i == 0 else x + draw(n_x) * eps_y
            r = pol.step(y, eps_y, None if nominal is None else nominal(x, rng))
            out["steps"] += 1
            if r.u is None:
                out["none"] += 1
                break
            out[r.source] += 1
            x = step(x, U.clip_point(r.u + draw(n_u) * eps_u), draw(n_x) * eps_x)
            out["outside_box"] += int(not contains_mod(r.box, x, X, C.periodic))
            if wrap is not None:
                x = wrap(x)
            out["unsafe"] += int(not X.contains(x) or any(o.contains(x) for o in obstacles))
            since_c = 0 if C.contains(x) else since_c + 1
            out["late"] += int(since_c > C.steps)
    return out

