"""The kinematic car of the paper's section 5: wheelbase 5 m, 2 m wide, a trained 8-4 net, beacon localization.

Everything the car needs beyond the point robot lives here: its true kinematics (erratum: row 2 is
p_y + v dt sin(theta) cos(delta)), the shipped net and its rigorous eps_x, the beacon localizer, the body
(``rrtguard.body.CarBody``) and the body-grown, heading-binned obstacles that the guard's certified box
must miss -- the *same* boxes the planner's tree nodes keep ``clearance`` from (one ``body_bins`` setting
for both) -- and the tracking rules a car that cannot stop needs.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..boxes import Box
from ..planning.settings import PlannerSettings
from ..scenario import SystemSpec
from .base import Platform, WaypointPolicy
from .truth import CarTruth

__all__ = ["CarKinematics", "CarPlatform"]


@dataclass(frozen=True)
class CarKinematics:
    """x+ = (p_x + v dt cos(delta) cos(theta), p_y + v dt cos(delta) sin(theta), theta + v dt / l sin(delta)).

    State (p_x, p_y, theta): rear-axle centre and heading; control (v, delta).  Deterministic: its gap to the
    learned net is the model error bounded by eps_x."""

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


class CarPlatform(Platform):
    name = "car"
    spec = SystemSpec(n_x=3, n_u=2, needs_eps_x=False, needs_eps_y=False)
    plane_labels = ("$p_x$ [m]", "$p_y$ [m]")
    kinematics = CarKinematics()
    #: model steps a reachable point of the tree holds its control (0.5 s).  Measured on two held-out maps
    #: (car_pillars_staggered, car_zigzag; seeds 0-5 x 3 modes, 36 runs each): hold 9 reached 32, 6 reached 34,
    #: 5 reached 36 (a long full-lock arc followed by its opposite is an S the pure pursuit lags behind); hold 1,
    #: the planner of before, planned 10-40x slower and missed goals it passed (issue 24)
    hold_steps = 5
    planner_defaults = PlannerSettings(goal_tolerance=1.5, steer="grid", time_limit=120.0,
                                       max_nodes=100_000, goal_bias=0.05, extend=10, heading_weight=5.0,
                                       body=True, body_bins=36, goal_shot=20, restart_nodes=20_000, hold=hold_steps)
    #: the pure-pursuit look-ahead (m): the guard aims at the first waypoint this far from the last box
    lookahead_m = 3.0
    #: weight of the heading (m per rad) in the guard's l1 objective: a heading error of d theta, held over the
    #: look-ahead, is lookahead_m d theta of lateral error.  One step's steering moves only the next heading, so a
    #: lower weight makes a model that knows it (the hand-built net) drive straight past its turns: at 0.5, with
    #: the car maze's set, it circled for 3,000 steps; at 3, reached in 438 (README, the car maze).  Not the
    #: planner's metric weight, which is the ``heading_weight`` planner setting (5.0 above, a map's [planner] key)
    objective_heading_weight = lookahead_m

    @property
    def control_period(self) -> float:
        return self.kinematics.dt

    @classmethod
    def make_policy(cls, scenario, model, eps_x, settings) -> WaypointPolicy:
        """A car cannot stop: look ahead over the waypoints and aim 3 m ahead (pure pursuit); the planner ends its
        path within its goal tolerance of the goal, the loop pops within pop_tolerance of a box, and 1 m more
        allows for the car's tracking error."""
        return WaypointPolicy(lookahead=10, pop_tolerance=0.3, target_distance=cls.lookahead_m,
                              goal_tolerance=float(settings.goal_tolerance) + 0.3 + 1.0)

    @classmethod
    def make_truth(cls, scenario, model) -> CarTruth:
        from ..body import CarBody

        return CarTruth(scenario, cls.kinematics, CarBody(wheelbase=cls.kinematics.wheelbase))

    def turning_radius(self) -> float:
        """The rear axle's minimum turning radius l / tan(delta_max) (m), delta_max from the map's U."""
        return self._turning_radius(self.scenario)

    @classmethod
    def _turning_radius(cls, scenario) -> float:
        U = scenario.control_box
        return cls.kinematics.wheelbase / np.tan(float(np.max(np.abs([U.lower[1], U.upper[1]]))))

    @classmethod
    def default_settings(cls, scenario, model, truth, eps_x=None, horizon: int = 1) -> PlannerSettings:
        """The car's defaults, with the clearance derived from the car, not a per-map key.

        The tree's reference can turn at the minimum radius R; a car that aims ``lookahead_m`` = L ahead
        (pure pursuit) lags such a turn in heading by up to about L / R, and its nose -- wheelbase plus front
        overhang ahead of the rear axle, which the loop steers -- swings sideways by (l + f) sin(L / R).  Every
        tree node's body keeps that much from the walls and X's edges (the body-grown boxes the guard must
        miss): 6 sin(3 / 7.3) = 2.4 m for the bundled car.

        Each reachable point of the tree holds its control ``hold_steps`` model steps at horizon 1, so a sample
        moves the tree a car's length rather than 0.35 m (``planner_defaults``).  At N > 1 one step (``hold`` 1):
        with held motions the car maze at N = 5 and 10 reached 3 of 6 (seed 1 stuck in every mode, tracking error
        3.3 m mean against 0.33 m; ``benchmarks/worst_case.py``), with single steps 6 of 6."""
        reach = truth.body.wheelbase + truth.body.front_overhang
        lag = min(cls.lookahead_m / cls._turning_radius(scenario), np.pi / 2)
        return replace(cls.planner_defaults, clearance=round(float(reach * np.sin(lag)), 3),
                       hold=cls.hold_steps if horizon == 1 else 1)

    @classmethod
    def default_model(cls, scenario):
        from ..learning.car_model import load_shipped_car_model, shipped_car_eps_x

        return load_shipped_car_model(), shipped_car_eps_x()

    @classmethod
    def make_sensor(cls, scenario):
        from ..localization import BeaconLocalizer, BoxSensor

        sc = scenario
        if sc.eps_y is not None:
            return BoxSensor(sc.eps_y)
        return BeaconLocalizer.default_for(sc)

    @classmethod
    def make_guard_obstacles(cls, scenario, truth, settings) -> list[Box]:
        """The obstacles and X's plane edges (walls for the body), grown by the body per heading bin."""
        from ..body import edge_walls, guard_obstacles

        walls = list(scenario.obstacles) + edge_walls(scenario.plane_box)
        return guard_obstacles(walls, scenario.state_box, truth.body, n_bins=int(settings.body_bins))

    @classmethod
    def objective_weights(cls, scenario, model) -> np.ndarray:
        return np.array([1.0, 1.0, cls.objective_heading_weight])

    def planner_filter(self):
        """Tree nodes whose whole body keeps ``clearance`` from the obstacles: outside the guard's body-grown boxes
        grown by the clearance in the plane (and 0.02 rad in heading, for the bins' edges)."""
        from ..planning.rrt import boxes_filter

        c = float(self.planner_settings.clearance)
        return boxes_filter(self.guard_obstacles, [c, c, 0.02])

    def targets(self, waypoints, prior, horizon: int = 1) -> np.ndarray:
        """Pure pursuit: the waypoints ahead (``Platform.targets``) with their heading replaced by the bearing
        from the last certified box's centre to them.  One step of the car moves its position along its
        *current* heading; steering changes only the next heading, so a target heading copied from the path
        would let the guard match the path's direction and never close a lateral offset."""
        T = super().targets(waypoints, prior, horizon)
        if prior is None:
            return T
        c = prior.center
        d = T[:, :2] - c[:2]
        far = np.hypot(d[:, 0], d[:, 1]) > 1e-9
        bearing = np.arctan2(d[:, 1], d[:, 0])
        # unwrap next to the waypoint's own heading (X's heading range is not periodic)
        bearing = T[:, 2] + (bearing - T[:, 2] + np.pi) % (2 * np.pi) - np.pi
        T[:, 2] = np.where(far, np.clip(bearing, self.scenario.state_box.lower[2], self.scenario.state_box.upper[2]),
                           T[:, 2])
        return T

    def passed(self, waypoint, box) -> bool:
        """Behind the certified box's centre along its heading (both known to the controller, not the true state)."""
        c = box.center
        return float((waypoint[:2] - c[:2]) @ np.array([np.cos(c[2]), np.sin(c[2])])) < 0
