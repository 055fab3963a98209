"""The closed loop of the paper's sections 4-5: measure, guard, move, pop waypoints, trace.

Each step k: the sensor gives y_k and eps_y,k (eq. y_bound); the guard solves eq. (mip) for u~_k toward
the current waypoint; the control actually applied is u_k = u~_k + w_u clipped to U (eq. u_bound); the
true system moves (robot: x + u + w_x).  A waypoint is popped once it lies inside the certified box;
the run ends when the goal does, when the guard finds no certified control (``stuck``, after a bounded
number of re-measurements), or at a step limit.  No uncertified control is ever applied: a control is
applied only when the guard returned ``optimal`` *and* an independent ``certify`` call in this loop
agrees.  Collisions and box escapes are counted from the true states, never assumed away.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .boxes import Box
from .localization import BoxSensor, Measurement
from .model import ReluMLP
from .scenario import Scenario
from .systems import SYSTEMS, draw_disturbance

__all__ = ["TrackingSetup", "make_setup", "track", "TrackResult", "STATUSES"]

STATUSES = ("reached", "stuck", "step_limit")


@dataclass
class TrackingSetup:
    """Everything the loop needs for one scenario; ``make_setup`` builds it for the bundled systems."""

    scenario: Scenario
    system: object                     # RobotSystem | CarSystem: the true dynamics
    model: ReluMLP
    eps_x: np.ndarray
    guard_obstacles: list[Box]         # boxes of the full state space the certified box must miss
    sensor: object                     # .measure(x, rng, draw, prior) -> Measurement
    weights: np.ndarray                # per-dimension weights of the l1 objective
    pop_dims: list[int]                # a waypoint is popped when it lies in the box along these dims
    body: object | None = None         # the car's body (None: a point robot)
    encoding: str = "fast"
    #: how many upcoming waypoints are tested against the certified box; the loop pops through the
    #: furthest one inside (1 = the paper's rule: only the current waypoint)
    lookahead: int = 1
    #: a waypoint within this l_inf distance of the certified box (along pop_dims) counts as reached
    pop_tolerance: float = 0.0
    #: a car cannot stop or reverse: pop the current waypoint once it lies behind the certified box's
    #: centre along its heading, even if no box happened to contain it
    pop_passed: bool = False
    #: aim the guard at the first waypoint at least this far (l2, in the plane) from the last certified box's
    #: centre, a pure-pursuit look-ahead that lets a car correct lateral error (0: the current waypoint)
    target_distance: float = 0.0
    #: the run ends when the goal position lies within this l1 distance of the certified box (0: inside it)
    goal_tolerance: float = 0.0

    @property
    def eps_u(self) -> np.ndarray:
        return self.scenario.eps_u

    def make_guard(self, **kw):
        from .control.guard import SafetyGuard

        return SafetyGuard(self.model, state_box=self.scenario.state_box, control_box=self.scenario.control_box,
                           eps_x=self.eps_x, eps_u=self.eps_u, obstacles=self.guard_obstacles,
                           encoding=kw.pop("encoding", self.encoding), weights=self.weights, **kw)

    def clearance(self, x, border: bool = False) -> float:
        """Distance from the real robot at state x to the nearest hazard: an obstacle or (``border``) the edge
        of X's plane.  The point robot: Euclidean distance of (x, y), negative by the penetration depth inside
        an obstacle; the car: distance of its body polygon (0 on contact; shapely distances are unsigned)."""
        sc = self.scenario
        plane = sc.plane_box
        x = np.asarray(x, dtype=np.float64)
        if self.body is None:
            p = x[:2]
            best = float(np.min(np.minimum(p - plane.lower, plane.upper - p))) if border else float("inf")
            for o in sc.obstacles:
                gap = np.maximum(o.lower - p, p - o.upper)
                d = float(np.linalg.norm(np.maximum(gap, 0.0))) if np.any(gap > 0) else float(np.max(gap))
                best = min(best, d)
            return best
        from shapely.geometry import box as sbox

        poly = self.body.polygon(x)
        frame = sbox(plane.lower[0], plane.lower[1], plane.upper[0], plane.upper[1])
        best = (poly.distance(frame.exterior) if frame.contains(poly) else 0.0) if border else float("inf")
        for o in sc.obstacles:
            best = min(best, poly.distance(sbox(o.lower[0], o.lower[1], o.upper[0], o.upper[1])))
        return float(best)

    def collides(self, x) -> bool:
        """True when the real robot at state x touches an obstacle (the car: its whole body)."""
        sc = self.scenario
        if self.body is None:
            p = np.asarray(x)[:2]
            return any(o.contains(p) for o in sc.obstacles)
        poly = self.body.polygon(x)
        from shapely.geometry import box as sbox

        return any(poly.intersects(sbox(o.lower[0], o.lower[1], o.upper[0], o.upper[1])) for o in sc.obstacles)


def make_setup(scenario: Scenario, model: ReluMLP | None = None, eps_x=None, encoding: str = "fast",
               heading_weight: float = 0.5, theta_bins: int = 36, target_distance: float = 3.0) -> TrackingSetup:
    """Wire scenario, model, sensor and obstacles for the robot or the car (the car's options: the heading
    weight of the objective, heading bins of the body-grown obstacles, the look-ahead target distance)."""
    system = SYSTEMS[scenario.system]
    if scenario.system == "robot":
        model = model or system.default_model()
        model.check_io(system.n_x, system.n_u, where=model.name)
        eps = scenario.eps_x if eps_x is None else np.asarray(eps_x, float)
        return TrackingSetup(scenario, system, model, eps, scenario.state_obstacles(), BoxSensor(scenario.eps_y),
                             np.ones(system.n_x), [0, 1], None, encoding)
    # the car: learned model with its eps_x, beacons, body-grown heading-binned obstacles
    from .body import CarBody, guard_obstacles
    from .localization import BeaconLocalizer
    from .training import load_shipped_car_model, shipped_car_eps_x

    if model is None:
        model = load_shipped_car_model()
        if eps_x is None:
            eps_x = shipped_car_eps_x()
    model.check_io(system.n_x, system.n_u, where=model.name)
    if eps_x is None:
        eps_x = scenario.eps_x
    if eps_x is None:
        raise ValueError(f"{model.name}: the car needs eps_x: store it in the model file (array eps_x) "
                         f"or in the map's [uncertainty] eps_x")
    body = CarBody()
    obstacles = guard_obstacles(scenario.obstacles, scenario.state_box, body, n_bins=theta_bins)
    if scenario.eps_y is not None:
        sensor = BoxSensor(scenario.eps_y)
    else:
        sensor = BeaconLocalizer(scenario.beacons) if scenario.beacons is not None else BeaconLocalizer.default_for(scenario)
    weights = np.array([1.0, 1.0, heading_weight])
    return TrackingSetup(scenario, system, model, np.asarray(eps_x, float), obstacles, sensor, weights, [0, 1],
                         body, encoding, lookahead=10, pop_tolerance=0.3, pop_passed=True, 
                         target_distance=target_distance,
                         # the planner ends its path within its goal tolerance of the goal; the loop pops a waypoint
                         # within pop_tolerance of a box, and allows 1 m more for the car's tracking error
                         goal_tolerance=float(scenario.planner.get("goal_tolerance", 1.5)) + 0.3 + 1.0)


@dataclass
class TrackResult:
    status: str                      # "reached" | "stuck" | "step_limit"
    reached_goal: bool
    steps: int
    collisions: int
    box_escapes: int
    infeasible_steps: int            # guard calls that gave no certified control
    guard_ms: list[float]            # wall time of every guard.solve call
    records: list[dict] = field(default_factory=list)
    message: str = ""
    min_clearance: float = float("inf")   # smallest distance of the real robot (the car: its body) to an obstacle

    def guard_ms_stats(self) -> dict:
        g = np.asarray(self.guard_ms) if self.guard_ms else np.zeros(1)
        return {"median": float(np.median(g)), "p90": float(np.percentile(g, 90)),
                "p99": float(np.percentile(g, 99)), "max": float(np.max(g))}


def _pop_waypoints(setup: TrackingSetup, waypoints: list, box: Box) -> None:
    """Pop waypoints the certified box has reached (the paper: x^(i) is removed once it lies in the box)."""
    d = setup.pop_dims
    flat = box.project(d)
    while waypoints:
        window = waypoints[:max(1, setup.lookahead)]
        inside = [i for i, w in enumerate(window) if flat.contains(w[d], tol=setup.pop_tolerance)]
        if inside:
            del waypoints[:inside[-1] + 1]
            continue
        if setup.pop_passed and len(waypoints) > 1:
            # behind the box centre along the heading (both known to the controller, not the true state)
            c = box.center
            if (waypoints[0][:2] - c[:2]) @ np.array([np.cos(c[2]), np.sin(c[2])]) < 0:
                waypoints.pop(0)
                continue
        break


def _target(setup: TrackingSetup, waypoints: list, prior: Box | None) -> np.ndarray:
    """The waypoint the guard aims at this step (see TrackingSetup.target_distance)."""
    if setup.target_distance <= 0 or prior is None:
        return waypoints[0]
    c = prior.center[:2]
    for w in waypoints:
        if np.hypot(*(w[:2] - c)) >= setup.target_distance:
            return w
    return waypoints[-1]


def track(setup: TrackingSetup, reference: np.ndarray, *, seed: int = 0, disturbance: str = "uniform",
          max_steps: int = 2000, retries: int = 3, guard=None, progress: Callable | None = None,
          adversary=None) -> TrackResult:
    """Run the closed loop from the scenario's start along ``reference`` (waypoints, start excluded).

    ``disturbance``: ``uniform`` or ``corners`` (see systems.draw_disturbance), or ``adversarial`` with an
    ``adversary`` object (rrtguard.campaign).  ``retries``: re-measurements after the guard finds no
    certified control, before the run ends as ``stuck``.  ``progress(k, n_waypoints_left)`` is called each step.
    """
    from .control.certificate import certify_arrays, stack_obstacles

    sc = setup.scenario
    rng = np.random.default_rng(seed)
    guard = guard or setup.make_guard()
    U = sc.control_box
    obs_lo, obs_hi = stack_obstacles(setup.guard_obstacles, sc.state_box.dim)
    draw = (adversary.draw if adversary is not None else
            (lambda r, eps: draw_disturbance(r, eps, disturbance)))
    waypoints = [np.asarray(w, float) for w in reference]
    goal = np.asarray(sc.goal, float)
    if not waypoints:
        raise ValueError("the reference path is empty")
    x = np.asarray(sc.start, float).copy()
    prior: Box | None = None
    res = TrackResult("step_limit", False, 0, 0, 0, 0, [])
    res.min_clearance = setup.clearance(x)
    for k in range(max_steps):
        x_ref = _target(setup, waypoints, prior)
        sol, meas = None, None
        if adversary is not None and hasattr(adversary, "begin_step"):
            adversary.begin_step(setup, x)   # the adversary knows the true state (rrtguard.adversary)
        for _ in range(retries + 1):
            meas: Measurement = setup.sensor.measure(x, rng, draw, prior=prior)
            t0 = time.perf_counter()
            sol = guard.solve(meas.y, meas.eps_y, x_ref)
            res.guard_ms.append((time.perf_counter() - t0) * 1e3)
            if sol.status == "optimal":
                # belt and braces: an independent re-check of exactly the control we are about to apply
                cert = certify_arrays(setup.model, sc.state_box, U, setup.eps_x, setup.eps_u, obs_lo, obs_hi,
                                      meas.y, meas.eps_y, np.asarray(sol.u, float), margin=guard.cert_margin)
                if cert.ok:
                    break
                sol.status, sol.message = "uncertified", cert.reason
            res.infeasible_steps += 1
        if sol is None or sol.status != "optimal":
            res.status = "stuck"
            res.message = (f"step {k}: no certified control after {retries + 1} measurements "
                           f"({sol.status}: {sol.message})")
            break
        u_cmd = np.asarray(sol.u, float)
        w_u = adversary.actuator(x, u_cmd, sol) if adversary is not None else draw(rng, setup.eps_u)
        u_applied = U.clip_point(u_cmd + w_u)
        x_next = setup.system.step(x, u_applied)
        if setup.system.additive_model_error:
            w_x = adversary.model_error(x, u_applied, sol) if adversary is not None else draw(rng, setup.eps_x)
            x_next = x_next + w_x
        box: Box = sol.box
        rec = {"k": k, "x": x.tolist(), "y": meas.y.tolist(), "eps_y": meas.eps_y.tolist(), "x_ref": x_ref.tolist(),
               "u_cmd": u_cmd.tolist(), "u_applied": u_applied.tolist(), "box_lower": box.lower.tolist(),
               "box_upper": box.upper.tolist(), "x_next": x_next.tolist(), "objective": float(sol.objective),
               "guard_ms": res.guard_ms[-1], "n_binaries": int(sol.n_binaries)}
        if "polygon" in meas.info:
            rec["polygon"] = [list(p) for p in meas.info["polygon"].exterior.coords]
        res.records.append(rec)
        res.steps = k + 1
        if not box.contains(x_next):
            res.box_escapes += 1
        if setup.collides(x_next) or not sc.state_box.contains(x_next):
            res.collisions += 1
        res.min_clearance = min(res.min_clearance, setup.clearance(x_next))
        prior = box
        _pop_waypoints(setup, waypoints, box)
        x = x_next
        if progress is not None:
            progress(k, len(waypoints))
        if box.project([0, 1]).distance_l1(goal) <= setup.goal_tolerance:
            res.status, res.reached_goal = "reached", True
            res.message = f"goal reached in {res.steps} steps"
            break
        if not waypoints:
            # every waypoint popped but the goal itself not yet inside a box: aim at the goal position
            last = x_ref.copy()
            last[:2] = goal
            waypoints.append(last)
    else:
        res.message = f"step limit {max_steps} reached with {len(waypoints)} waypoints left"
    return res
