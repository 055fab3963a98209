"""A user's own system, given entirely by its map file: ``system = "custom"`` and a ``[model]`` table.

The map gives X, U, eps_x, eps_y, eps_u in full dimension (their lengths set n_x and n_u), and

    [model]
    file     = "double_integrator.npz"   # .npz / .pt / .onnx, relative to the map file (rrtguard.io)
    plane    = [0, 1]                    # the two state indices of the plane: obstacles, goal, plots
    dynamics = "my_module:step"          # optional: f(x, u) -> x+, the true system

The net f~ is the model of eq. (nn_structure) and eps_x its error bound (eq. bound_cube).  The true system:

* without ``dynamics``: the net plus an additive model error w_x, |w_x| <= eps_x, drawn by the chosen
  disturbance mode (``additive_model_error`` True) -- exactly the setting the guard certifies;
* with ``dynamics``: the user's f itself (``additive_model_error`` False, no extra error is added: the
  user's f is the truth, and eps_x is the user's claim that |f - f~| <= eps_x on X x U; the closed loop
  counts box escapes, so a wrong claim shows up there).  It is code, so the map must be loaded with
  ``trust_code=True`` (``--trust-code``); the module is read from the map's folder by file path, else
  installed by name, never from the current folder (``load_dynamics_module``); the function is checked once
  at build time on the start state and U's centre (it must return n_x finite numbers), and a failure during
  a run (any exception, SystemExit included) ends the run with status ``error`` (``DynamicsError``).

An eps_x stored in the model file is not used (the map's ``[uncertainty] eps_x`` is required); ``--model
FILE`` replaces the map's model as for every system, and its stored eps_x then wins.

Planner defaults (a map's ``[planner]`` table overrides each): ``grid`` steering (any net), the clearance of
``derived_clearance`` (per state dimension, in its units: room for a certified box, braking room where the
dimension drifts, capped so the start and the goal keep room; 0 with a ``[guard] invariant`` set, whose
states the guard holds for good), goal tolerance = 2% of the plane's smaller side (l1), the full-state metric
(``metric = "full"``: every state dimension scaled by what one model step can change in it, so the tree tells
a node that arrives at speed from one that can still turn), held motions of one stop (``hold`` =
``step_scales.stopping_steps``), goal shots of twice that (10 to 40 steps) and restarts from 10,000 nodes.
The loop pops a waypoint once the certified box comes within half of one step's largest displacement (sampled
over X x U) of it in each plane dimension, looking 10 waypoints ahead: a system with inertia passes waypoints
between steps.

"Reached" is in the plane's own units: the run reaches the goal when the whole certified box's plane
projection -- hence the true state -- lies within ``goal_tolerance`` (l1) of the goal (``goal_reached``).
"""
from __future__ import annotations

import hashlib
import importlib
import importlib.util
import os
import re
import sys
from pathlib import Path

import numpy as np

from ..planning.safe_set import clearance_vector
from ..planning.settings import PlannerSettings
from ..scenario import SystemSpec
from ..step_scales import control_authority, drift_weights, step_reach, stopping_extent, stopping_steps
from .base import Platform, WaypointPolicy
from .rest import rest_state
from .truth import DynamicsError, FunctionTruth, NetTruth

__all__ = ["CustomPlatform", "load_dynamics_module", "derived_clearance"]


def derived_clearance(scenario, model, eps_x=None) -> float | tuple:
    """The tree's default clearance, per state dimension in its units: on each plane dimension d the larger of
    the room for a certified box around a waypoint, max(4 (eps_x + eps_y)_d, 1 % of X's width), and, where d
    drifts (``step_scales.drift_weights``: a position, not a velocity the control sets), the braking run in d
    (``step_scales.stopping_extent``: a one-step guard tracking a waypoint at speed has room to stop); 0 on the
    other states.  Then capped, so that X keeps room and neither end of the task is cut off: at most
    a quarter of X's width, at most 0.9 of the start's and the goal's distance to X's faces in d, and scaled down
    (never below the box's room) until both lie outside every obstacle grown by it.  One number when both plane
    dimensions get the same and the others 0 (the plane's clearance, as a map writes it), else one per state.
    ``eps_x``: the platform's (from the map or the model file); None takes the map's."""
    from ..planning.rrt import tree_obstacles
    from ..planning.safe_set import SafeSet

    sc, X = scenario, scenario.state_box
    P = list(sc.plane)
    ex = sc.eps_x if eps_x is None else np.asarray(eps_x, dtype=np.float64)
    eps = ex + sc.eps_y if ex is not None and sc.eps_y is not None else np.zeros(X.dim)
    box_room = np.zeros(X.dim)
    box_room[P] = np.maximum(4 * eps[P], 0.01 * X.width[P])
    c = box_room.copy()
    # braking room in the plane's drift dimensions (a position; not a velocity the control sets directly)
    w = drift_weights(model, X, sc.control_box)[P]
    drift = w >= 0.5 * w.max() if w.max() > 0 else np.zeros(2, dtype=bool)
    c[P] = np.maximum(c[P], np.where(drift, stopping_extent(model, X, sc.control_box, sc.plane), 0.0))
    goal_state = np.array(sc.start, dtype=np.float64)
    goal_state[P] = sc.goal
    ends = np.stack([np.asarray(sc.start, dtype=np.float64), goal_state])
    face = np.minimum(ends - X.lower, X.upper - ends).min(axis=0)
    c[P] = np.minimum(c[P], np.minimum(0.25 * X.width[P], 0.9 * face[P]))
    safe = SafeSet(X, tree_obstacles(sc), plane=sc.plane)
    t = min(safe.room(e, direction=c) for e in ends) if np.any(c > 0) else np.inf
    if t < 1:
        c = c * 0.9 * max(t, 0.0)
    c = np.array([float(f"{v:.6g}") for v in np.maximum(c, box_room)])
    others = [i for i in range(X.dim) if i not in P]
    if c[P[0]] == c[P[1]] and not np.any(c[others]):
        return float(c[P[0]])
    return tuple(float(v) for v in c)


def load_dynamics_module(name: str, folder: Path | None):
    """The module ``name`` (dotted) of a map's ``dynamics``: from the map's folder by file path when
    ``folder/a/b.py`` (or ``folder/a/b/__init__.py``) exists, else an installed module by its name, searched
    with the current folder (``''`` and cwd, which ``python -m`` puts first on sys.path) taken off sys.path:
    a map never picks up a stray ``.py`` from where the command happens to run.  Whatever the module raises
    while loading (SystemExit too; not KeyboardInterrupt) is an ImportError naming it."""
    rel = Path(*name.split("."))
    cand = [] if folder is None else [folder / rel.with_suffix(".py"), folder / rel / "__init__.py"]
    hit = next((c for c in cand if c.is_file()), None)
    try:
        if hit is not None:
            # a private name per file, so two maps' "dyn" modules (or an installed "dyn") never collide
            key = hashlib.sha1(str(hit.resolve()).encode()).hexdigest()[:12]
            spec = importlib.util.spec_from_file_location(f"_rrtguard_map_{key}_{rel.name}", hit)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            return module
        cwd = {"", os.getcwd()}
        saved = sys.path[:]
        sys.path[:] = [p for p in sys.path if p not in cwd and os.path.abspath(p or ".") != os.getcwd()]
        try:
            return importlib.import_module(name)
        finally:
            sys.path[:] = saved
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # ImportError, or anything the module raises (SystemExit too) while loading
        where = f" (looked for {cand[0]} in the map's folder, then installed modules)" if cand else ""
        raise ImportError(f"cannot import module {name!r}{where}: {type(exc).__name__}: {exc}") from None


class CustomPlatform(Platform):
    name = "custom"
    # eps_x may come from the model file (``rrtguard fit`` writes it): the map's [uncertainty] eps_x is optional
    spec = SystemSpec(n_x=None, n_u=None, model=True, needs_eps_x=False)
    #: how much less a control's effect on a non-plane state counts than on the plane (``objective_weights``)
    plane_priority = 0.4

    @property
    def control_period(self) -> float | None:
        """The map's [model] dt (seconds per step), if it gives one."""
        return (self.scenario.model or {}).get("dt")

    # -- labels (from the map's [model] names; ``Platform.state_names``) ------------------------------------
    @property
    def plane_labels(self) -> tuple:
        sc = self.scenario
        return (tuple(self.state_names[i] for i in sc.plane) if (sc.model or {}).get("state_names")
                else tuple(f"$x_{i}$" for i in sc.plane))

    @property
    def equal_aspect(self) -> bool:
        """Plots keep an equal aspect unless the map's names give the plane two units, "p (m)", "v (m/s)"."""
        units = [re.findall(r"[(\[]([^)\]]*)[)\]]\s*$", lab) for lab in self.plane_labels]
        return not (all(units) and units[0] != units[1])

    @staticmethod
    def _where(scenario, key: str) -> str:
        return f"{scenario.path or '<map>'}: [model] {key}"

    @classmethod
    def default_settings(cls, scenario, model, truth, eps_x=None, horizon: int = 1) -> PlannerSettings:
        """The planner defaults derived from the map and its net (module docstring); with a ``[guard] invariant``
        set the tree keeps inside it instead of a clearance (``Platform.plan``), so the clearance is 0."""
        sc = scenario
        d = list(sc.plane)
        side = float(np.min(sc.state_box.width[d]))
        hold = max(1, stopping_steps(model, sc.state_box, sc.control_box, sc.plane))   # a motion ~ one stop
        clearance = 0.0 if sc.guard.get("invariant") is not None else derived_clearance(sc, model, eps_x)
        return PlannerSettings(clearance=clearance, goal_tolerance=0.02 * side, steer="grid",
                               time_limit=60.0, max_nodes=50_000, goal_bias=0.1, extend=10, heading_weight=0.0,
                               metric="full", hold=hold, goal_shot=min(max(10, 2 * hold), 40), restart_nodes=10_000)

    def plan_settings(self, **overrides) -> PlannerSettings:
        """The planner aims at half the goal tolerance: ``goal_tolerance`` is the run's (the whole certified box
        within it), and a path that ended at its rim would leave the box that tracks it, which is itself wide and
        a little off the path, outside; the other half is theirs.  An explicit ``goal_tolerance`` override is the
        planner's own."""
        st = super().plan_settings(**overrides)
        if overrides.get("goal_tolerance") is not None:
            return st
        return st.resolve(goal_tolerance=0.5 * float(self.policy.goal_tolerance))

    @classmethod
    def make_policy(cls, scenario, model, eps_x, settings) -> WaypointPolicy:
        """A system with inertia passes waypoints between two steps: a box within half a step's reach of a
        waypoint has reached it, per plane dimension (so in each dimension's own units, rad and rad/s alike).
        A goal tolerance no certified box can meet (below eps_x: every box is at least that wide on each side)
        is a ValueError naming the field."""
        P = list(scenario.plane)
        pop = 0.5 * step_reach(model, scenario.state_box, scenario.control_box)[P]
        tol, floor = float(settings.goal_tolerance), float(np.sum(eps_x[P]))
        if tol < floor:
            raise ValueError(f"{scenario.path or '<map>'}: [planner] goal_tolerance: {tol:g} is below the sum of "
                             f"eps_x over the plane ({floor:g}), the least l1 half-width of a certified box, so no run "
                             f"could reach the goal")
        gb = scenario.goal_box
        if gb is not None and np.any(gb.width < 2 * eps_x):
            d = int(np.flatnonzero(gb.width < 2 * eps_x)[0])
            raise ValueError(f"{scenario.path or '<map>'}: [task] goal_box: its width {gb.width[d]:g} in state {d} is "
                             f"below twice its eps_x ({2 * eps_x[d]:g}), the least width of a certified box, so no "
                             f"run could reach the goal")
        gs = scenario.goal_state
        tight = [] if gs is None else [(d, e) for d, e in zip(gs.dims, gs.tolerance) if e < eps_x[d]]
        if tight:
            d, e = tight[0]
            raise ValueError(f"{scenario.path or '<map>'}: [task] goal_state tolerance: {e:g} for state {d} is below "
                             f"its eps_x ({eps_x[d]:g}), the least half-width of a certified box, so no run could "
                             f"reach the goal")
        # off the path by half its clearance (the stopping distance), the path no longer keeps room to brake
        # for the robot: a nonholonomic system pushed sideways cannot steer back onto it within a horizon
        c = clearance_vector(settings.clearance, scenario.state_box.dim, scenario.plane)
        return WaypointPolicy(lookahead=10, pop_tolerance=pop, goal_tolerance=tol,
                              drift_distance=0.5 * float(np.min(c[P])))

    # -- the model -------------------------------------------------------------------------------
    @classmethod
    def default_model(cls, scenario):
        """The map's ``[model] file`` and the eps_x it stores (None without); its input must be n_x + n_u wide and
        its output n_x."""
        from ..io import load_model_with_extras, model_eps_x

        sc = scenario
        f = Path(sc.model["file"])
        if not f.is_file():
            raise ValueError(f"{cls._where(sc, 'file')}: no such model file {f}")
        try:
            net, extras = load_model_with_extras(f)
            stored = model_eps_x(f, extras, sc.state_box)   # the file's eps_x, used when the map gives none
        except ValueError as exc:
            raise ValueError(f"{cls._where(sc, 'file')}: {exc}") from None
        n_x, n_u = sc.state_box.dim, sc.control_box.dim
        if net.n_in != n_x + n_u or net.n_out != n_x:
            raise ValueError(f"{cls._where(sc, 'file')}: {f.name} maps {net.n_in} inputs to {net.n_out} outputs, but "
                             f"the map's bounds need {n_x + n_u} inputs (state {n_x} + control {n_u}) and {n_x} "
                             f"outputs")
        return net, stored

    def goal_waypoint(self, last: np.ndarray) -> np.ndarray:
        """The goal position, the ``[task] goal_state`` values in its dimensions, and every other state at rest
        (``rest.rest_state`` next to ``last``): a system with inertia must stop there, not pass through it at the
        last waypoint's speed."""
        key = tuple(np.asarray(last, float).tolist())
        if getattr(self, "_goal_cache", {}).get("key") != key:
            sc = self.scenario
            w = np.array(last, dtype=np.float64)
            w[list(self.plane_dims)] = sc.goal
            fixed = () if sc.goal_state is None else sc.goal_state.dims
            if fixed:
                w[list(fixed)] = sc.goal_state.value
            gb = sc.goal_box
            if gb is not None:   # the dimensions the goal box narrows: aim at its centre there
                narrow = [d for d in self.goal_box_dims() if d not in self.plane_dims and d not in fixed]
                w[narrow] = gb.center[narrow]
                fixed = tuple(fixed) + tuple(narrow)
            reach = step_reach(self.model, sc.state_box, sc.control_box)
            self._goal_cache = {"key": key, "w": rest_state(self.model, sc.state_box, sc.control_box, w,
                                                            self.plane_dims, reach, self.eps_x, fixed=fixed)}
        return self._goal_cache["w"].copy()

    def targets(self, waypoints: list, prior, horizon: int = 1) -> np.ndarray:
        """``Platform.targets``, with the horizon's steps past the path's end aimed at the goal at rest
        (``goal_waypoint``) rather than at the last waypoint repeated, which is still moving."""
        T = super().targets(waypoints, prior, horizon)
        past = self.target_indices(waypoints, prior, horizon) >= len(waypoints)
        if past.any():
            T[past] = self.goal_waypoint(waypoints[-1])
        return T

    def goal_reached(self, box) -> bool:
        """Reached means the true state is at the goal: every point of the certified box's plane projection (so
        the true state, which the box contains) lies within ``goal_tolerance`` (l1, in the plane's own units,
        the map's ``[planner] goal_tolerance`` or the default) of the goal, and, with a ``[task] goal_state``,
        the box lies within value +- tolerance in each of its dimensions.  The other states are free."""
        if self.scenario.goal_box is not None:
            if not self.scenario.goal_box.contains_box(box):
                return False
        elif box.project(list(self.plane_dims)).max_distance_l1(self.scenario.goal) > self.policy.goal_tolerance:
            return False
        gs = self.scenario.goal_state
        if gs is None:
            return True
        d = list(gs.dims)
        return bool(np.all(box.lower[d] >= gs.value - gs.tolerance) and np.all(box.upper[d] <= gs.value + gs.tolerance))

    def goal_error(self, x) -> list:
        """``Platform.goal_error`` with the ``[task] goal_state`` dimensions' errors x_d - value as well."""
        err = super().goal_error(x)
        gs = self.scenario.goal_state
        if gs is not None:
            for d, v in zip(gs.dims, gs.value):
                err[d] = float(np.asarray(x, float)[d] - v)
        return err

    def pop_waypoints(self, waypoints: list, box) -> None:
        """The paper's rule (``Platform.pop_waypoints``), then drop the waypoints before the one nearest to the
        box's centre (plane, l2) among the next ``lookahead``: a system with inertia that drifted past a
        waypoint without its box touching it would otherwise turn back for it."""
        super().pop_waypoints(waypoints, box)
        if len(waypoints) > 1:
            c = self.plane_point(box.center)
            window = self.plane_point(np.array(waypoints[: self.policy.lookahead]))
            del waypoints[: int(np.argmin(np.linalg.norm(window - c, axis=1)))]

    @classmethod
    def objective_weights(cls, scenario, model) -> np.ndarray:
        """The guard's l1 weights (eq. mip_objective): 1 on the plane, and on another state d
        ``plane_priority`` a_plane / a_d, a the ``control_authority`` (how far U moves each state in one step,
        a_plane the smaller of the plane's two).  A one-step guard moves the other states (a velocity, say) far
        more than the plane ones (the double integrator: dt in velocity, dt^2 / 2 in position per unit of u),
        so equal weights let it chase the waypoint's other states while the position drifts; with these weights
        a control's effect on any other state is worth ``plane_priority`` < 1 of its effect on the position,
        which keeps the plane first.  ``plane_priority`` = 0.4 gives 0.02 on maps/double_integrator.toml, the
        value tracked to the goal there for seeds 1-3 in every disturbance mode by hand (0.1 got stuck in 3 of 9)."""
        sc = scenario
        a = control_authority(model, sc.state_box, sc.control_box)
        P = list(sc.plane)
        a_plane = float(np.min(a[P]))
        w = np.where(a > 0, cls.plane_priority * a_plane / np.where(a > 0, a, 1.0), 1.0)
        w[P] = 1.0
        return w

    # -- the true system ---------------------------------------------------------------------------
    @classmethod
    def make_truth(cls, scenario, model):
        """The user's dynamics (``FunctionTruth``) from a trusted map, imported and checked once on the start state
        and U's centre; else the net itself (``NetTruth``, the loop adds the model error)."""
        name = (scenario.model or {}).get("dynamics")
        if not name:
            return NetTruth(scenario, model)
        sc = scenario
        if not sc.model.get("trusted"):
            raise ValueError(f"{cls._where(sc, 'dynamics')}: {name!r} is code the map would run; load the "
                             f"map with trust_code=True (command line: --trust-code)")
        mod, _, fn = name.partition(":")
        folder = Path(sc.path).resolve().parent if sc.path else None
        try:
            module = load_dynamics_module(mod, folder)
        except ImportError as exc:
            raise ValueError(f"{cls._where(sc, 'dynamics')}: {exc}") from None
        f = getattr(module, fn, None)
        if not callable(f):
            raise ValueError(f"{cls._where(sc, 'dynamics')}: module {mod!r} has no function {fn!r}")
        truth = FunctionTruth(sc, f, name)
        try:
            truth.step(sc.start, sc.control_box.center)
        except DynamicsError as exc:
            raise ValueError(f"{cls._where(sc, 'dynamics')}: checked on the start state and U's centre: "
                             f"{exc}") from None
        return truth

    @property
    def dynamics_name(self) -> str | None:
        return (self.scenario.model or {}).get("dynamics")

    @property
    def dynamics(self):
        """The user's f(x, u) when the map gives ``dynamics``, else None."""
        return getattr(self.truth, "f", None)
