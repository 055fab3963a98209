"""The platform interface: the controller's view of one system on one scenario, behind one small class.

The closed loop, the planner, the plots, the adversary and the campaign hold no branch on a system's name:
they ask the ``Platform``.  A platform owns what the controller may know:

* the model and its eps_x (the system's default model when the user gives none), eps_u, and the sensor;
* the guard's obstacles (boxes of the full state space the certified box must miss) and the objective's
  weights;
* the planner's default settings and validity filter;
* the waypoint-popping and goal policy; the plane's dimensions and labels for plots;

and, apart from all of it, ``truth`` (``systems/truth.py``): the true step, whether the model error enters it
as additive noise, the real robot's collisions, clearance and outline, which the loop, the adversary and the
campaign use and the guard never sees.

A platform is built in one fixed order by ``Platform.parts`` (the factory the constructor calls): model and
eps_x, then the truth, the planner settings, the sensor, the guard obstacles, the weights, the policy; each
part is a classmethod of the system's subclass that takes the scenario and the parts before it as arguments,
so no part reads a half-built platform.  A new system is one module with a ``Platform`` subclass and one line
in the registry (``rrtguard/systems/__init__.py``).
"""
from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..boxes import Box
from ..fit_range import ModelRangeWarning, range_warning
from ..limits import check_horizon
from ..model import ReluMLP
from ..planning.settings import PlannerSettings
from ..scenario import Scenario, SystemSpec
from .truth import DISTURBANCE_MODES, MODES, DynamicsError, Truth, draw_disturbance

__all__ = ["Platform", "Parts", "WaypointPolicy", "DynamicsError", "draw_disturbance", "DISTURBANCE_MODES", "MODES"]

@dataclass(frozen=True)
class WaypointPolicy:
    """How the loop walks the reference (the paper's rule: pop x^(i) once it lies in the certified box).

    lookahead: upcoming waypoints tested against the box; the loop pops through the furthest one inside.
    pop_tolerance: a waypoint within this l_inf distance of the box (in the plane; one number or one per plane
    dimension) counts as inside.
    target_distance: aim at the first waypoint at least this far (l2, in the plane) from the last box's
    centre, a pure-pursuit look-ahead (0: the current waypoint).
    goal_tolerance: the run ends when the goal lies within this l1 distance of the box's plane projection.
    drift_distance: the closed loop replans when the certified box's centre has stayed farther than this (l2, in
    the plane) from the path it tracks for ``drift_steps`` steps: the path's clearance no longer covers the
    robot (0: never).
    """

    lookahead: int = 1
    pop_tolerance: float | np.ndarray = 0.0
    target_distance: float = 0.0
    goal_tolerance: float = 0.0
    drift_distance: float = 0.0
    drift_steps: int = 10


@dataclass(frozen=True)
class Parts:
    """What ``Platform.parts`` builds, in this order (each from the scenario and the parts above it)."""

    model: ReluMLP
    eps_x: np.ndarray
    truth: Truth
    planner_settings: PlannerSettings
    sensor: object
    guard_obstacles: list
    weights: np.ndarray
    policy: WaypointPolicy


class Platform:
    """One system on one scenario (see the module docstring).  Subclasses set the class attributes and
    implement ``default_model`` and ``make_truth``; every other part has the point robot's behaviour."""

    name: ClassVar[str]
    spec: ClassVar[SystemSpec]
    plane_labels: ClassVar[tuple[str, str]] = ("x", "y")
    #: plots draw the plane with an equal aspect (False when its two axes have different units)
    equal_aspect: bool = True
    planner_defaults: ClassVar[PlannerSettings] = PlannerSettings()

    def __init__(self, scenario: Scenario, model: ReluMLP | None = None, eps_x=None, *,
                 planner: dict | None = None, encoding: str = "fast", horizon: int | None = None):
        self.scenario = scenario
        #: the guard's horizon N: the argument, else the map's [guard] horizon, else 1 (eq. (mip) exactly)
        self.horizon = check_horizon(horizon if horizon is not None else scenario.guard.get("horizon", 1))
        self.plane_dims = tuple(scenario.plane)
        self.encoding = encoding
        p = type(self).parts(scenario, model, eps_x, planner, horizon=self.horizon)
        self.model, self.eps_x, self.truth = p.model, p.eps_x, p.truth
        self.planner_settings, self.sensor = p.planner_settings, p.sensor
        self.weights, self.policy = p.weights, p.policy
        self.guard_obstacles: list[Box] = p.guard_obstacles
        self._invariant = None
        #: one line when the model's file records the data it was fitted on (``rrtguard fit``) and the map's X x U
        #: leaves that range, where the net extrapolates and its eps_x does not hold; else None.  Also issued as a
        #: ``ModelRangeWarning`` (the command prints it as ``rrtguard: warning: MAP: ...`` instead)
        self.range_warning = self.model_range_warning(scenario, self.model)
        if self.range_warning is not None:
            warnings.warn(self.range_warning, ModelRangeWarning, stacklevel=2)

    @classmethod
    def parts(cls, scenario: Scenario, model: ReluMLP | None = None, eps_x=None, planner: dict | None = None,
              horizon: int = 1) -> Parts:
        """The factory: every part of the platform, computed in order from the scenario and the parts before it."""
        model, eps = cls.model_and_eps(scenario, model, eps_x)
        truth = cls.make_truth(scenario, model)
        settings = cls.default_settings(scenario, model, truth, eps, horizon=horizon).resolve(scenario.planner,
                                                                                             **(planner or {}))
        if settings.body and truth.body is None:
            # a point system has no body to keep clear: never ignore the key silently
            raise ValueError(f"{scenario.path or '<map>'}: [planner] body: the {cls.name} system has no body "
                             f"(it is a point in the plane; only the car's planner keeps a body clear), so body = "
                             f"true would mean nothing: remove the key")
        return Parts(model=model, eps_x=eps, truth=truth, planner_settings=settings,
                     sensor=cls.make_sensor(scenario),
                     guard_obstacles=cls.make_guard_obstacles(scenario, truth, settings),
                     weights=cls.objective_weights(scenario, model),
                     policy=cls.make_policy(scenario, model, eps, settings))

    @classmethod
    def default_settings(cls, scenario: Scenario, model: ReluMLP, truth: Truth, eps_x=None,
                         horizon: int = 1) -> PlannerSettings:
        """The planner's defaults for this system on this scenario (a map's [planner] table overrides them); ``eps_x``
        the platform's (the map's or the model file's, ``model_and_eps``), for defaults derived from it.  With a
        ``[guard] invariant`` set the tree keeps inside it (``plan``), where the guard holds every state, so the
        clearance, which only keeps room for the guard, is 0."""
        if scenario.guard.get("invariant") is not None:
            from dataclasses import replace

            return replace(cls.planner_defaults, clearance=0.0)
        return cls.planner_defaults

    # -- the model -------------------------------------------------------------------------------
    @classmethod
    def default_model(cls, scenario: Scenario) -> tuple[ReluMLP, np.ndarray | None]:
        """The system's own net and, when its file stores one, its eps_x."""
        raise NotImplementedError

    @classmethod
    def model_and_eps(cls, scenario: Scenario, model, eps_x) -> tuple[ReluMLP, np.ndarray]:
        """The model (the given one, else ``default_model``) and its eps_x: the given one (a ``--model`` file's),
        else the map's [uncertainty] eps_x, else the one the model file stores."""
        stored = None
        if model is None:
            model, stored = cls.default_model(scenario)
        model.check_io(scenario.state_box.dim, scenario.control_box.dim, where=model.name)
        eps = next((e for e in (eps_x, scenario.eps_x, stored) if e is not None), None)
        if eps is None:
            raise ValueError(f"{model.name}: the {cls.name} needs eps_x: store it in the model file (array eps_x) "
                             f"or in the map's [uncertainty] eps_x")
        return model, np.asarray(eps, dtype=np.float64)

    @classmethod
    def model_range_warning(cls, scenario: Scenario, model: ReluMLP) -> str | None:
        """``range_warning`` for the model's recorded fit range (``ReluMLP.fit_range``) against the map's X and U,
        prefixed with the model's name (its file), or None (no range recorded, or X x U inside it)."""
        names = scenario.model or {}
        text = range_warning(getattr(model, "fit_range", None), scenario.state_box, scenario.control_box,
                             state_names=names.get("state_names"), control_names=names.get("control_names"))
        return None if text is None else f"{model.name}: {text}"

    @property
    def eps_u(self) -> np.ndarray:
        return self.scenario.eps_u

    # -- the true system (``truth``: the simulator's side, never the controller's input) -------------------
    @classmethod
    def make_truth(cls, scenario: Scenario, model: ReluMLP) -> Truth:
        """The simulator's truth (``systems.truth``)."""
        raise NotImplementedError

    # -- sensing and guarding --------------------------------------------------------------------
    @classmethod
    def make_sensor(cls, scenario: Scenario):
        """An object with ``measure(x_true, rng, draw, prior) -> Measurement`` and
        ``biased_noise(x_true, direction, eps)`` (rrtguard.localization)."""
        from ..localization import BoxSensor

        return BoxSensor(scenario.eps_y)

    @classmethod
    def make_guard_obstacles(cls, scenario: Scenario, truth: Truth, settings: PlannerSettings) -> list[Box]:
        """Boxes of the full state space the certified box must miss: the plane obstacles x every other state."""
        return scenario.state_obstacles()

    @classmethod
    def objective_weights(cls, scenario: Scenario, model: ReluMLP) -> np.ndarray:
        return np.ones(scenario.state_box.dim)

    @classmethod
    def make_policy(cls, scenario: Scenario, model: ReluMLP, eps_x: np.ndarray,
                    settings: PlannerSettings) -> WaypointPolicy:
        """How the loop walks the reference: the paper's rule (pop a waypoint once it lies in the box)."""
        return WaypointPolicy()

    @property
    def invariant(self):
        """The map's [guard] invariant set (``InvariantSet``, or a ``PolytopeSet``), loaded and checked against this
        platform's model, boxes, eps and obstacles on first use; None without one.  ValueError naming the file
        otherwise."""
        path = self.scenario.guard.get("invariant")
        if path is None or self._invariant is not None:
            return self._invariant
        from ..control.invariant import InvariantSet
        from ..control.polytope import PolytopeSet
        from ..control.polytope_file import is_polytope_file

        sc = self.scenario
        if is_polytope_file(path):   # a safe polytope (``rrtguard invariant --around-equilibrium``): re-proven
            C = PolytopeSet.load(path, self.model)
            C.check_matches(f"{path}", self.model, sc.state_box, sc.control_box, self.eps_x, self.eps_u,
                            eps_y=sc.eps_y, obstacles=self.guard_obstacles)
        else:
            C = InvariantSet.load(path)
            C.check_matches(f"{path}", self.model, sc.state_box, sc.control_box, self.eps_x, self.eps_u,
                            eps_y=sc.eps_y if sc.eps_y is not None else C.eps_y, obstacles=self.guard_obstacles)
        self._invariant = C
        return C

    @property
    def control_period(self) -> float | None:
        """Seconds per step of the model (the guard's default deadline), when the system knows it."""
        return None

    @property
    def deadline(self) -> float | None:
        """The guard's deadline per step (seconds; None: none): the map's [guard] deadline (a number, or "off"),
        else the system's control period, else ``control.ladder.LOOP_DEADLINE``."""
        from ..control.ladder import LOOP_DEADLINE

        if "deadline" in self.scenario.guard:
            return self.scenario.guard["deadline"]
        return self.control_period or LOOP_DEADLINE

    def make_guard(self, **options):
        """The ``SafetyGuard`` this platform's closed loop uses: the closed loop's ladder at the platform's horizon
        (``GuardOptions.for_loop``), the deadline of the map's [guard] deadline, else the system's control period,
        else ``ladder.LOOP_DEADLINE``; with the map's [guard] invariant every certified box must lie in that set.
        ``options``: ``GuardOptions`` fields overriding these (and ``invariant``)."""
        from ..control.guard import SafetyGuard
        from ..control.ladder import GuardOptions

        sc = self.scenario
        invariant = options.pop("invariant", self.invariant)
        loop = {"encoding": self.encoding, "deadline": self.deadline}
        opts = GuardOptions.for_loop(self.horizon, **{**loop, **options})
        return SafetyGuard(self.model, sc.state_box, sc.control_box, self.eps_x, self.eps_u, self.guard_obstacles,
                           weights=self.weights, horizon=self.horizon, invariant=invariant, options=opts)

    # -- planning ------------------------------------------------------------------------------
    def planner_filter(self) -> Callable[[np.ndarray], np.ndarray] | None:
        """An extra validity test for tree nodes (states (N, n_x) -> (N,) bool), or None."""
        return None

    def plan_settings(self, **overrides) -> PlannerSettings:
        """The settings the planner runs with: this platform's (``overrides`` replace given ones)."""
        return self.planner_settings.resolve(**overrides)

    def plan(self, seed: int = 0, progress=None, start=None, **overrides):
        """The reachability-guided RRT with ``plan_settings(**overrides)``, from ``start`` (a state; default the
        scenario's: the closed loop replans from its estimate, ``tracking.track``).  A ``start`` inside the
        clearance band (closer than the clearance to an obstacle or X's faces in some dimension) plans at 0.9 of
        its own room along the clearance vector (``planning.rrt.start_room``); the scenario's own start keeps
        the clearance (too large a one is the map's error, said as such).  With the map's ``[guard] invariant``
        set C every tree node lies in C (``InvariantSet.contains``), where the guard can hold it for good."""
        import dataclasses

        from ..planning.rrt import plan, start_room
        from ..planning.safe_set import clearance_vector

        scenario = self.scenario
        settings = self.plan_settings(**overrides)
        if start is not None:
            scenario = dataclasses.replace(scenario, start=self.scenario.state_box.clip_point(
                np.asarray(start, dtype=np.float64)))
            c = clearance_vector(settings.clearance, scenario.state_box.dim, scenario.plane)
            room = start_room(scenario, c) if np.any(c > 0) else np.inf
            if 0 < room < 1:
                # a replan from inside the clearance band (the robot was pushed near a wall): no node could
                # leave that start at the full clearance, so this tree keeps 0.9 of the start's own room
                scaled = 0.9 * room * (float(settings.clearance) if np.ndim(settings.clearance) == 0 else c)
                settings = dataclasses.replace(settings, clearance=scaled if np.ndim(scaled) == 0
                                               else tuple(float(v) for v in scaled))
        filt, C = self.planner_filter() if settings.body else None, self.invariant
        note = ""
        if C is not None:  # tree nodes inside the invariant set: the guard can hold every one of them
            self._check_goal_in(C, settings)
            filt = C.contains if filt is None else (lambda x, f=filt: np.asarray(f(x), bool) & C.contains(x))
            note = "inside the invariant set of [guard] invariant"
        return plan(scenario, self.model, settings, seed=seed, progress=progress, state_filter=filt,
                    filter_note=note)

    def _check_goal_in(self, C, settings) -> None:
        """PlanningError at once when no state within the goal tolerance of the goal (per plane dimension, a box
        that holds the planner's l1 ball) lies in the invariant set: every tree node must lie in it, so no search
        could reach the goal."""
        from ..planning.rrt import PlanningError

        sc = self.scenario
        P, g, tol = list(sc.plane), np.asarray(sc.goal, np.float64), float(settings.goal_tolerance)
        lo, hi = sc.state_box.lower.copy(), sc.state_box.upper.copy()
        lo[P], hi[P] = g - tol, g + tol
        if C.meets(Box(lo, hi)):
            return
        ext = C.extent()
        names = self.state_names
        span = ", ".join(f"{names[d]} in [{ext.lower[d]:.4g}, {ext.upper[d]:.4g}]" for d in P)
        raise PlanningError(f"{sc.path or sc.name}: [task] goal {g.tolist()} lies outside the set of [guard] "
                            f"invariant ({sc.guard.get('invariant')}): every tree node must lie in it, so no plan "
                            f"can reach the goal; the set spans {span}: move the goal inside it, or plan without "
                            f"[guard] invariant")

    # -- names (from the map's [model] table) ----------------------------------------------------------------
    @property
    def state_names(self) -> tuple:
        m = self.scenario.model or {}
        return m.get("state_names") or tuple(f"x{i}" for i in range(self.scenario.state_box.dim))

    @property
    def control_names(self) -> tuple:
        m = self.scenario.model or {}
        return m.get("control_names") or tuple(f"u{i}" for i in range(self.scenario.control_box.dim))

    def plane_point(self, x) -> np.ndarray:
        return np.asarray(x, dtype=np.float64)[..., list(self.plane_dims)]

    # -- the waypoint and goal policy ------------------------------------------------------------------
    def passed(self, waypoint: np.ndarray, box: Box) -> bool:
        """True when ``waypoint`` is behind the certified box (a robot that cannot stop drops it)."""
        return False

    def pop_waypoints(self, waypoints: list, box: Box) -> None:
        """Pop the waypoints the certified box has reached (the paper: x^(i) is removed once it lies in the box),
        through the furthest one inside within the look-ahead, and those ``passed``."""
        d = list(self.plane_dims)
        flat = box.project(d)
        pol = self.policy
        while waypoints:
            window = waypoints[:max(1, pol.lookahead)]
            inside = [i for i, w in enumerate(window) if flat.contains(w[d], tol=pol.pop_tolerance)]
            if inside:
                del waypoints[:inside[-1] + 1]
                continue
            if len(waypoints) > 1 and self.passed(waypoints[0], box):
                waypoints.pop(0)
                continue
            break

    def targets(self, waypoints: list, prior: Box | None, horizon: int = 1) -> np.ndarray:
        """The waypoints the guard aims at this step, one per horizon step, shape (horizon, n_x): the first
        at least ``WaypointPolicy.target_distance`` ahead of the last box's centre (l2, in the plane; 0 or no
        box yet: the current waypoint), then the ones after it (the reference has one waypoint per model step),
        the last repeated past the end."""
        idx = self.target_indices(waypoints, prior, horizon)
        return np.stack([waypoints[i] for i in np.minimum(idx, len(waypoints) - 1)])

    def target_indices(self, waypoints: list, prior: Box | None, horizon: int = 1) -> np.ndarray:
        """The waypoint indices ``targets`` aims at, one per horizon step (past the end: len(waypoints) and on)."""
        j = 0
        if self.policy.target_distance > 0 and prior is not None:
            c = self.plane_point(prior.center)
            j = next((i for i, w in enumerate(waypoints)
                      if np.hypot(*(self.plane_point(w) - c)) >= self.policy.target_distance), len(waypoints) - 1)
        return np.arange(j, j + horizon)

    def goal_reached(self, box: Box) -> bool:
        """With a ``[task] goal_box``: the whole certified box lies in it (so the true state does).  Else the goal
        lies within ``goal_tolerance`` (l1) of the certified box's plane projection."""
        if self.scenario.goal_box is not None:
            return self.scenario.goal_box.contains_box(box)
        return box.project(list(self.plane_dims)).distance_l1(self.scenario.goal) <= self.policy.goal_tolerance

    def goal_box_dims(self) -> list[int]:
        """The state dimensions the ``[task] goal_box`` narrows (its range inside X's), none without one."""
        gb, X = self.scenario.goal_box, self.scenario.state_box
        if gb is None:
            return []
        return [int(d) for d in np.flatnonzero((gb.lower > X.lower) | (gb.upper < X.upper))]

    def goal_error(self, x) -> list:
        """The state x's error to the goal, per state dimension: x_d - goal_d in the plane, None where the goal
        leaves a dimension free (summary.json's ``goal_error``); with a ``[task] goal_box``, how far x_d lies
        outside the box's range (0 inside) in each dimension the box narrows, None in the others."""
        x = np.asarray(x, dtype=np.float64)
        err: list = [None] * x.size
        gb = self.scenario.goal_box
        if gb is not None:
            for d in self.goal_box_dims():
                err[d] = float(x[d] - np.clip(x[d], gb.lower[d], gb.upper[d]))
            return err
        for d, g in zip(self.plane_dims, self.scenario.goal):
            err[d] = float(x[d] - g)
        return err

    def goal_waypoint(self, last: np.ndarray) -> np.ndarray:
        """A waypoint at the goal position (the rest of the state as in ``last``), once all waypoints are popped."""
        w = np.array(last, dtype=np.float64)
        w[list(self.plane_dims)] = self.scenario.goal
        return w

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.scenario.name}, {self.model})"
