"""The guard's Python API in a few lines: load a model, build a guard, solve toward a reference, filter an action."""
from pathlib import Path

import numpy as np

from rrtguard import Box, SafetyGuard, load_model_with_extras

root = Path(__file__).resolve().parent.parent
model, _ = load_model_with_extras(root / "maps" / "double_integrator.npz")   # .npz / .pt / .onnx; x+ = f(x, u)
X = Box([0, 0, -1, -1], [6, 6, 1, 1])                                         # state box (p_x, p_y, v_x, v_y)
U = Box([-10, -10], [10, 10])                                                 # control box
wall = Box([0, 2.8, -1, -1], [4, 3.2, 1, 1])                                  # an obstacle in the state space
guard = SafetyGuard(model, X, U, eps_x=[0.005] * 4, eps_u=[0.5] * 2, obstacles=[wall], horizon=3)
y, eps_y = np.array([1.0, 2.5, 0.0, 1.0]), np.full(4, 0.02)                  # measurement and its bound
r = guard.solve(y, eps_y, x_ref=[1.0, 4.0, 0.0, 1.0])                         # certified step toward a reference
print("solve :", r.status, np.round(r.u, 3), "box", np.round(r.box.lower[:2], 3), np.round(r.box.upper[:2], 3))
f = guard.filter(y, eps_y, u_nominal=[0.0, 10.0])                             # closest certified action
print("filter:", f.status, "nominal [0, 10] ->", np.round(f.u, 3), f"{f.solve_ms:.1f} ms")
