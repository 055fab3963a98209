"""A 6-state system (issue 23): a 3-D double integrator, x = (p_x, p_y, p_z, v_x, v_y, v_z), u = (a_x, a_y, a_z).

|a| <= 1 m/s^2 per axis, dt 0.1 s, the speed saturating at 1 m/s per axis (``rrtguard.model.double_integrator_net``
per axis, exact), X = [0, 6]^3 m x [-1, 1]^3 m/s, a pillar in the middle (x, y in [2.5, 3.5], all z), eps_x 0.002,
eps_y 0.005, eps_u 0.01; writes maps/di6.npz and maps/di6.toml.

    python scripts/make_di6.py
"""
from pathlib import Path

import numpy as np

from rrtguard.model import ReluMLP, double_integrator_axes


def di6_net() -> ReluMLP:
    """Three copies of the 1-D net, block-diagonal, inputs and outputs ordered by state type."""
    return double_integrator_axes(3, dt=0.1, v_max=1.0, name="di6 net")


MAP = """# A 3-D double integrator (scripts/make_di6.py): 6 states, |a| <= 1 m/s^2, |v| <= 1 m/s, dt 0.1 s, exact net.
system = "custom"
name = "di6"

[model]
file  = "di6.npz"
plane = [0, 1]
state_names = ["p_x (m)", "p_y (m)", "p_z (m)", "v_x (m/s)", "v_y (m/s)", "v_z (m/s)"]

[bounds]
state_lower   = [0.0, 0.0, 0.0, -1.0, -1.0, -1.0]
state_upper   = [6.0, 6.0, 6.0, 1.0, 1.0, 1.0]
control_lower = [-1.0, -1.0, -1.0]
control_upper = [1.0, 1.0, 1.0]

[uncertainty]
eps_x = [0.002, 0.002, 0.002, 0.002, 0.002, 0.002]
eps_y = [0.005, 0.005, 0.005, 0.005, 0.005, 0.005]
eps_u = [0.01, 0.01, 0.01]

[task]
start = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]
goal  = [5.0, 5.0]

[[obstacles]]
lower = [2.5, 2.5]
upper = [3.5, 3.5]
"""

if __name__ == "__main__":
    root = Path(__file__).resolve().parent.parent
    net = di6_net()
    rng = np.random.default_rng(0)
    x = rng.uniform([0, 0, 0, -1, -1, -1], [6, 6, 6, 1, 1, 1], (2000, 6))
    u = rng.uniform(-1, 1, (2000, 3))
    v = np.clip(x[:, 3:] + 0.1 * u, -1, 1)
    assert np.allclose(net.step(x, u), np.c_[x[:, :3] + 0.1 * v, v], atol=1e-12)
    net.save(root / "maps" / "di6.npz")
    (root / "maps" / "di6.toml").write_text(MAP)
    print(f"wrote maps/di6.npz ({net}), maps/di6.toml")
