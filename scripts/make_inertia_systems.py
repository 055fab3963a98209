"""Write the exact ReLU net of the double integrator with inertia (maps/di_inertia.npz).

di_inertia: a planar double integrator with real inertia, x = (p_x, p_y, v_x, v_y), u = (a_x, a_y), |a| <= 1 m/s^2,
dt = 0.1 s, the speed saturating at 1 m/s per axis (semi-implicit Euler):
    v+ = clip(v + dt a, -1, 1),   p+ = p + dt v+.
clip(z, -1, 1) = ReLU(z + 1) - ReLU(z - 1) - 1 is exact with two neurons per axis (the "clip neurons"); the
positions pass through as ReLU(p + c) - c, exact for |p| < c.  One hidden layer of 6 neurons; only the clip
neurons can be unstable (when v + dt a may cross +-1), so the guard needs at most 4 binaries.

    python scripts/make_inertia_systems.py
"""
from pathlib import Path

import numpy as np

from rrtguard.model import ReluMLP

DT, VMAX, C = 0.1, 1.0, 50.0


def di_inertia_net(dt: float = DT, vmax: float = VMAX, c: float = C) -> ReluMLP:
    """Hidden h = [p_x + c, p_y + c, z_x + vmax, z_x - vmax, z_y + vmax, z_y - vmax]^+ with z = v + dt a."""
    W1 = np.zeros((6, 6))
    b1 = np.zeros(6)
    W1[0, 0] = W1[1, 1] = 1.0
    b1[:2] = c
    for k, (v, a) in enumerate(((2, 4), (3, 5))):     # z_k = v_k + dt a_k
        W1[2 + 2 * k, v] = W1[3 + 2 * k, v] = 1.0
        W1[2 + 2 * k, a] = W1[3 + 2 * k, a] = dt
        b1[2 + 2 * k], b1[3 + 2 * k] = vmax, -vmax
    W2 = np.zeros((4, 6))
    b2 = np.zeros(4)
    for k in range(2):                                 # v+_k = h_{+} - h_{-} - vmax; p+_k = p_k + dt v+_k
        W2[2 + k, 2 + 2 * k], W2[2 + k, 3 + 2 * k], b2[2 + k] = 1.0, -1.0, -vmax
        W2[k, k], b2[k] = 1.0, -c
        W2[k, 2 + 2 * k], W2[k, 3 + 2 * k], b2[k] = dt, -dt, b2[k] - dt * vmax
    return ReluMLP([(W1, b1), (W2, b2)], name="double integrator with inertia")


def di_inertia_step(x, u, dt: float = DT, vmax: float = VMAX) -> np.ndarray:
    """The same system in closed form (tests compare the net with it)."""
    x, u = np.asarray(x, float), np.asarray(u, float)
    v = np.clip(x[..., 2:4] + dt * u, -vmax, vmax)
    return np.concatenate([x[..., :2] + dt * v, v], axis=-1)


if __name__ == "__main__":
    root = Path(__file__).resolve().parent.parent
    net = di_inertia_net()
    net.save(root / "maps" / "di_inertia.npz")
    print(f"wrote maps/di_inertia.npz: {net}")
