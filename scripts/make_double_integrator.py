"""Write the planar double integrator's exact ReLU net (maps/ and tests/data/double_integrator.npz).

x = (p_x, p_y, v_x, v_y), u = (a_x, a_y), x+ = A x + B u with dt = 0.1 (zero-order hold):
p+ = p + dt v + dt^2/2 a, v+ = v + dt a.  The net is exact on |z| < 50 with pass-through neurons
ReLU(z + 50) - 50 (as ``rrtguard.model.robot_net``): W1 = I6, b1 = 50, W2 = [A B], b2 = -[A B] 50.
Every neuron is stable on X x U, so the guard needs no binaries for them.

    python scripts/make_double_integrator.py
"""
from pathlib import Path

import numpy as np

from rrtguard.model import ReluMLP

DT = 0.1


def double_integrator_matrices(dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    A = np.eye(4)
    A[0, 2] = A[1, 3] = dt
    B = np.zeros((4, 2))
    B[0, 0] = B[1, 1] = dt * dt / 2
    B[2, 0] = B[3, 1] = dt
    return A, B


def double_integrator_net(dt: float = DT, c: float = 50.0) -> ReluMLP:
    A, B = double_integrator_matrices(dt)
    M = np.hstack([A, B])
    return ReluMLP([(np.eye(6), c * np.ones(6)), (M, -M @ (c * np.ones(6)))], name="double integrator net")


if __name__ == "__main__":
    root = Path(__file__).resolve().parent.parent
    net = double_integrator_net()
    for folder in ("maps", "tests/data"):
        net.save(root / folder / "double_integrator.npz")
        print(f"wrote {folder}/double_integrator.npz: {net}")
