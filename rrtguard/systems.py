"""True dynamics of the demo systems and the bounded disturbances that act on them.

The controller never sees these functions: it knows the system only through the ReLU model and
the bounds eps_x, eps_y, eps_u.  The simulator uses them to move the real system.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import ReluMLP, robot_net

__all__ = ["RobotSystem", "CarSystem", "SYSTEMS", "draw_disturbance", "DISTURBANCE_MODES"]

DISTURBANCE_MODES = ("uniform", "corners")


def draw_disturbance(rng: np.random.Generator, eps: np.ndarray, mode: str) -> np.ndarray:
    """A disturbance w with |w| <= eps element-wise: ``uniform`` draws from the box, ``corners`` picks a
    random vertex (each component at +-eps, the worst case for box propagation)."""
    eps = np.asarray(eps, dtype=np.float64)
    if mode == "uniform":
        return rng.uniform(-eps, eps)
    if mode == "corners":
        return np.where(rng.random(eps.shape) < 0.5, -eps, eps)
    raise ValueError(f"unknown disturbance mode {mode!r} (choose from {', '.join(DISTURBANCE_MODES)})")


@dataclass(frozen=True)
class RobotSystem:
    """Omnidirectional point robot (paper section 4): x+ = x + u + w, |w| <= eps_x."""

    name: str = "robot"
    n_x: int = 2
    n_u: int = 2
    state_names: tuple = ("x", "y")
    control_names: tuple = ("dx", "dy")
    #: the model error enters as additive process noise on the true system
    additive_model_error: bool = True

    def step(self, x, u) -> np.ndarray:
        return np.asarray(x, float) + np.asarray(u, float)

    def default_model(self) -> ReluMLP:
        return robot_net()


@dataclass(frozen=True)
class CarSystem:
    """Kinematic car of section 5 (errata fixed: row 2 is p_y + v dt sin(theta) cos(delta)).

    State (p_x, p_y, theta): rear-axle centre and heading; control (v, delta).  The true system is
    deterministic; its gap to the learned net is the model error bounded by eps_x.
    """

    name: str = "car"
    n_x: int = 3
    n_u: int = 2
    state_names: tuple = ("px", "py", "theta")
    control_names: tuple = ("v", "steer")
    additive_model_error: bool = False
    wheelbase: float = 5.0
    dt: float = 0.1

    def step(self, x, u) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        px, py, th = x[..., 0], x[..., 1], x[..., 2]
        v, d = u[..., 0], u[..., 1]
        ds = v * self.dt * np.cos(d)
        return np.stack([px + ds * np.cos(th), py + ds * np.sin(th),
                         th + v * self.dt / self.wheelbase * np.sin(d)], axis=-1)


SYSTEMS = {"robot": RobotSystem(), "car": CarSystem()}
