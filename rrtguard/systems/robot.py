"""The omnidirectional point robot of the paper's section 4: x+ = x + u + w_x, |w_x| <= eps_x.

Its net is the authors' hand-built one (``rrtguard.model.robot_net``, erratum: it equals x + u on the
domain), its sensor a box around the true state, and the paper's waypoint rule applies as printed.
"""
from __future__ import annotations

from ..model import robot_net
from ..planning.settings import PlannerSettings
from ..scenario import SystemSpec
from .base import Platform
from .truth import RobotTruth

__all__ = ["RobotPlatform"]


class RobotPlatform(Platform):
    name = "robot"
    spec = SystemSpec(n_x=2, n_u=2)
    plane_labels = ("x", "y")
    planner_defaults = PlannerSettings(clearance=0.2, goal_tolerance=1e-6, steer="clip", time_limit=60.0,
                                       max_nodes=50_000, goal_bias=0.05, extend=10, heading_weight=0.0)

    @classmethod
    def default_model(cls, scenario):
        return robot_net(), None

    @classmethod
    def make_truth(cls, scenario, model):
        return RobotTruth(scenario)
