"""Fit the unicycle-with-speed model of maps/unicycle.toml from sampled transitions (``rrtguard.fit``).

x = (p_x, p_y, theta, v), u = (omega, a), dt = 0.1 s: p+ = p + dt v (cos theta, sin theta), theta+ = theta + dt omega,
v+ = v + dt a.  8000 transitions uniform over X x U (theta in [-pi/2, 3pi/2]); hidden 16,16 (plus the
pass-through neurons: 6-22-22-4); eps_x = 2 x the held-out maximum error
(a measured bound, not a proof), written into the model file and printed for the map's [uncertainty] eps_x.

    python scripts/make_unicycle.py
"""
from pathlib import Path

import numpy as np

from rrtguard.boxes import Box
from rrtguard.learning.fit import fit_result, save_fit

DT = 0.1
# theta in [-pi/2, 3pi/2]: the net is not periodic, so X's theta faces are walls the guard's boxes must keep
# off; the map's route heads east, north and then west, and west (pi) must lie inside, not on a face
X = Box([0.0, 0.0, -0.5 * np.pi, 0.0], [10.0, 10.0, 1.5 * np.pi, 1.0])
U = Box([-1.0, -1.0], [1.0, 1.0])


def unicycle_step(x, u):
    x, u = np.atleast_2d(x), np.atleast_2d(u)
    th, v = x[:, 2], x[:, 3]
    return np.stack([x[:, 0] + DT * v * np.cos(th), x[:, 1] + DT * v * np.sin(th), th + DT * u[:, 0],
                     v + DT * u[:, 1]], axis=1)


if __name__ == "__main__":
    rng = np.random.default_rng(0)
    x, u = X.sample(rng, 8000), U.sample(rng, 8000)
    r = fit_result(x, u, unicycle_step(x, u), (16, 16), steps=4000, seed=0, progress=True)
    out = Path(__file__).resolve().parent.parent / "maps" / "unicycle.npz"
    save_fit(r, out)
    print(f"wrote {out}: {r.model}, eps_x = {np.round(r.eps_x, 6).tolist()} ({r.info['train_seconds']:.0f} s)")
