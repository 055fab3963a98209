"""A validated scenario: one TOML map file -> boxes, uncertainty bounds, task, obstacles, beacons.

(The loader ``load_scenario`` is being written; the dataclass below is the contract every other module
codes against.)
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .boxes import Box

__all__ = ["Scenario", "ScenarioError", "load_scenario"]


class ScenarioError(ValueError):
    """A bad map file; the message names the file, the table and the field."""


@dataclass(frozen=True)
class Scenario:
    path: Path | None            # the map file it came from (None when built in code)
    system: str                  # "robot" or "car"
    state_box: Box               # X; robot (x, y), car (px, py, theta)
    control_box: Box             # U; robot (dx, dy), car (v, steer)
    eps_x: np.ndarray | None     # model error bound; None for the car = take it from the model file
    eps_y: np.ndarray | None     # measurement bound; None for the car = localization gives it each step
    eps_u: np.ndarray            # actuator disturbance bound
    start: np.ndarray            # full start state (car: px, py, theta)
    goal: np.ndarray             # goal position (x, y) in the plane
    obstacles: list[Box] = field(default_factory=list)   # planar (x, y) boxes, clipped to X
    beacons: np.ndarray | None = None                    # (K, 2) beacon positions for the car, or None

    @property
    def name(self) -> str:
        return self.path.stem if self.path else self.system

    @property
    def plane_box(self) -> Box:
        """X projected on the plane (x, y)."""
        return self.state_box.project([0, 1])

    def state_obstacles(self) -> list[Box]:
        """Obstacles as boxes of the full state space (a planar box times the whole range of the other states)."""
        extra_lo = self.state_box.lower[2:]
        extra_hi = self.state_box.upper[2:]
        return [Box(np.r_[o.lower, extra_lo], np.r_[o.upper, extra_hi]) for o in self.obstacles]
