"""The closed loop of the paper's sections 4-5: measure, guard, move, pop waypoints, trace.

Each step k: the sensor gives y_k and eps_y,k (eq. y_bound); the guard solves eq. (mip) for u~_k toward
the current waypoint; the control actually applied is u_k = u~_k + w_u clipped to U (eq. u_bound); the
true system moves (the robot: x + u + w_x).  Waypoints are popped by the platform's policy (the paper:
once inside the certified box); the run ends when the goal is reached, when the guard finds no certified
control (``stuck``, after a bounded number of re-measurements), when the guard fails (``error``: a bug,
never counted as stuck), or at a step limit.  No uncertified control is ever applied: a control is
applied only when the guard returned ``optimal`` *and* an independent ``certify`` call in this loop
agrees.  Collisions and box escapes are counted from the true states, never assumed away.  Nothing here
knows a system's name: everything system-specific comes from the ``Platform``.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from enum import StrEnum

import numpy as np

from .boxes import Box
from .measurement import MeasuredSet
from .periodic import contains_mod, wrap_point
from .systems.base import DynamicsError, Platform, draw_disturbance

__all__ = ["RunStatus", "StepRecord", "TrackResult", "track", "polyline_distance"]


class RunStatus(StrEnum):
    """How a run ended (str-valued: JSON and comparisons with plain strings are unchanged)."""

    REACHED = "reached"
    STUCK = "stuck"            # no certified control exists (honest: horizon-one guards have no recursive feasibility)
    STEP_LIMIT = "step_limit"
    ERROR = "error"            # the guard failed or disagreed with the loop's certificate: a bug, never "stuck"
    NO_PLAN = "no_plan"        # the planner found no path (set by the callers that plan)
    MODEL_BREACH = "model_breach"  # a measurement missed the box certified for it: the model's bounds failed


@dataclass(frozen=True, kw_only=True)
class StepRecord:
    """One applied step of the trace (trace.json): the true state, the measurement, the reference, the
    commanded and applied controls, the certified box and the true next state."""

    k: int
    x: list
    y: list
    eps_y: list
    x_ref: list
    u_cmd: list
    u_applied: list
    box_lower: list
    box_upper: list
    x_next: list
    objective: float | None         # the guard's objective (None on a shifted-tail fallback step)
    guard_ms: float
    n_binaries: int
    tier: str = ""                  # the guard's rung that answered (``control.ladder``)
    deadline: bool = False          # the step's deadline cut the guard's ladder
    polygon: list | None = None     # the localization polygon P_xy, when the sensor gives one
    pred_lower: list | None = None  # the horizon's predicted boxes B_1 .. B_N (N x n_x), horizon > 1 only
    pred_upper: list | None = None

    def to_json(self) -> dict:
        optional = ("polygon", "pred_lower", "pred_upper")
        return {k: v for k, v in asdict(self).items() if v is not None or k not in optional}


@dataclass(kw_only=True)
class TrackResult:
    status: RunStatus = RunStatus.STEP_LIMIT
    steps: int = 0
    collisions: int = 0
    box_escapes: int = 0
    infeasible_steps: int = 0        # guard calls that gave no certified control
    fallback_steps: int = 0          # steps that applied the re-certified tail of the previous plan
    short_steps: int = 0             # horizon > 1: steps that applied the horizon-1 guard's control (no N-step plan)
    witness_steps: int = 0           # steps that started an invariant set's witness (sequence)
    deadline_steps: int = 0          # guard calls the step's deadline cut (the answer then a fallback, or none)
    model_breaches: int = 0          # measurements that missed the box certified for them (``on_breach``)
    a2_broken_steps: int = 0         # with an invariant set: steps measured with a bound wider than C's eps_y (A2)
    replans: list[int] = field(default_factory=list)   # the steps at which the loop replanned (``track``'s replan)
    guard_ms: list[float] = field(default_factory=list)   # wall time of every guard.solve call
    records: list[StepRecord] = field(default_factory=list)
    message: str = ""
    min_clearance: float = float("inf")   # smallest distance of the real robot (or its body) to an obstacle
    #: distance of each true position (plane) to the reference path (start then waypoints, as a polyline)
    tracking_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: every path the loop tracked: (the step it took over, its states from where the loop started it), the
    #: first path and each replan's (``plot_track`` draws them all)
    paths: list = field(default_factory=list)

    @property
    def reached_goal(self) -> bool:
        return self.status == RunStatus.REACHED

    def trace_json(self) -> list[dict]:
        return [r.to_json() for r in self.records]

    def tracking_error_stats(self) -> dict:
        """Mean and max distance of the true positions to the reference path (None before the first step)."""
        e = self.tracking_error
        return {"mean": float(e.mean()), "max": float(e.max())} if e.size else {"mean": None, "max": None}


def polyline_distance(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Euclidean distance of each point (N, 2) to the polyline through ``vertices`` (M, 2)."""
    P = np.asarray(points, dtype=np.float64)[:, None, :]
    V = np.asarray(vertices, dtype=np.float64)
    if len(V) == 1:
        return np.linalg.norm(P[:, 0] - V[0], axis=1)
    a, b = V[:-1][None], V[1:][None]
    ab = b - a
    t = np.clip(((P - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(P - (a + t[..., None] * ab), axis=-1).min(axis=1)


def _guarded_control(platform: Platform, guard, meas, x_ref, res: TrackResult, check, tail, prior, nominal=None):
    """One guard call and the loop's own re-check: (solution, None) when the control may be applied, else
    (solution, (status, message)) -- ``error`` when the guard failed or its ``optimal`` is refuted.

    The guard's ladder does the searching (``control.ladder``: at horizons the trust region around ``tail``, the
    last applied plan's remaining controls, then ``tail`` itself re-certified, the regions around ``nominal``, the
    reference path's own controls toward this step's targets, ...): the loop hands it the measurement, the last
    certified box as ``prior`` (both hold the true state, so the input set is their intersection) and the hints,
    and counts which rung answered (``fallback_steps``: the shifted tail; ``short_steps``: a horizon-1 rung, its
    control certified for the next box like any other, only without an N-step plan behind it;
    ``deadline_steps``: the step's deadline cut the ladder).  ``check``: the loop's own ``GuardProblem`` (the
    platform's model, boxes, eps and obstacles, not the guard's): the independent re-check starts from the same
    input set as the guard."""
    from .control.certificate import certify_plan
    from .control.tiers.fallback import POLYTOPE_WITNESS, TAIL, WITNESS

    sc = platform.scenario
    t0 = time.perf_counter()
    xr = x_ref if len(x_ref) > 1 else x_ref[0]
    hints = {}
    if tail is not None and len(tail) > 0:
        hints["hint"] = tail
    if nominal is not None:
        hints["nominal"] = nominal
    sol = guard.solve(meas.y, meas.eps_y, xr, prior, **hints)
    res.guard_ms.append((time.perf_counter() - t0) * 1e3)
    tier = getattr(sol, "tier", "")
    res.deadline_steps += int(bool(getattr(sol, "deadline", False)))
    if sol.status == "error":
        return sol, (RunStatus.ERROR, f"the guard failed: {sol.message}")
    if sol.status != "optimal":
        return sol, (RunStatus.STUCK, f"{sol.status}: {sol.message}")
    res.fallback_steps += int(tier == TAIL)
    res.short_steps += int(tier.startswith("horizon-1"))
    res.witness_steps += int(tier in (WITNESS, POLYTOPE_WITNESS))
    # belt and braces: an independent re-check of exactly the control we are about to apply
    inputs = MeasuredSet(meas.y, meas.eps_y, sc.state_box, prior, where="tracking", periodic=check.periodic)
    cert = certify_plan(check, inputs, [np.asarray(sol.u, float)])[0]
    if not cert.ok:
        return sol, (RunStatus.ERROR, f"the guard's certified control failed the loop's re-check: {cert.reason}")
    return sol, None


def _move(platform: Platform, x, sol, rng, draw, adversary):
    """The true step under the applied control u~ + w_u (clipped to U) and, when additive, the model error."""
    U = platform.scenario.control_box
    u_cmd = np.asarray(sol.u, float)
    w_u = adversary.actuator(x, u_cmd, sol) if adversary is not None else draw(rng, platform.eps_u)
    u_applied = U.clip_point(u_cmd + w_u)
    x_next = platform.truth.step(x, u_applied)
    if platform.truth.additive_model_error:
        w_x = adversary.model_error(x, u_applied, sol) if adversary is not None else draw(rng, platform.eps_x)
        x_next = x_next + w_x
    return u_cmd, u_applied, x_next


def _record(k, x, meas, x_ref, u_cmd, u_applied, box: Box, x_next, sol, guard_ms) -> StepRecord:
    poly = meas.info.get("polygon")
    pred = getattr(sol, "pred_boxes", None)
    many = pred is not None and len(pred) > 1
    return StepRecord(k=k, x=x.tolist(), y=meas.y.tolist(), eps_y=meas.eps_y.tolist(), x_ref=x_ref[0].tolist(),
                      u_cmd=u_cmd.tolist(), u_applied=u_applied.tolist(), box_lower=box.lower.tolist(),
                      box_upper=box.upper.tolist(), x_next=x_next.tolist(),
                      objective=float(sol.objective) if np.isfinite(sol.objective) else None,
                      guard_ms=guard_ms, n_binaries=int(sol.n_binaries), tier=str(getattr(sol, "tier", "")),
                      deadline=bool(getattr(sol, "deadline", False)),
                      polygon=None if poly is None else [list(p) for p in poly.exterior.coords],
                      pred_lower=[b.lower.tolist() for b in pred] if many else None,
                      pred_upper=[b.upper.tolist() for b in pred] if many else None)


def track(platform: Platform, reference: np.ndarray, *, seed: int = 0, disturbance: str = "uniform",
          max_steps: int = 2000, retries: int = 3, guard=None, progress: Callable | None = None,
          adversary=None, controls: np.ndarray | None = None,
          replan: Callable | None = None, stall_steps: int = 50, max_replans: int = 6,
          on_breach: str = "stop") -> TrackResult:
    """Run the closed loop from the scenario's start along ``reference`` (waypoints, start excluded).

    ``controls``: the reference's own controls (row i leads to waypoint i: ``PlanResult.reference_controls``);
    with a horizon they centre the guard's trust region where there is no previous plan to shift.
    ``replan(x, i) -> PlanResult`` (the i-th replan from the estimate x, the last certified box's centre): called
    when no waypoint was popped for ``stall_steps`` steps (the goal waypoint included: a car that missed the goal
    by a hair, a unicycle stopped facing away from it), or when the certified box's centre stayed farther than
    the platform's ``policy.drift_distance`` from the path it tracks for ``policy.drift_steps`` steps in a row
    (custom systems: half the path's clearance; a unicycle pushed sideways off its path cannot steer back within
    a horizon), at most ``max_replans`` times; the loop then tracks the new path (a failed replan keeps the old
    one).  Safety never depends on it: it only moves the reference.

    ``on_breach``: when a measurement misses the box certified for the state it measures (a model breach: the
    truth left the bounds the certificate assumes, A1-A3; counted in ``model_breaches``), ``"stop"`` (default: the
    run ends with status ``model_breach``) or ``"continue"`` (that step is guarded from the measurement alone).

    With an invariant set C on the guard, ``a2_broken_steps`` counts the applied steps whose measurement bound
    was wider than C's eps_y in some dimension (``InvariantSet.breaks_a2``; the car's localization gives one per
    step): the theorem's A2 is not given there, so C's promise does not cover them; each control is still
    certified.

    ``disturbance``: ``uniform`` or ``corners`` (see ``systems.draw_disturbance``), or ``adversarial`` with an
    ``adversary`` object (``rrtguard.adversary``).  ``retries``: re-measurements after the guard finds no
    certified control, before the run ends as ``stuck``.  ``progress(k, n_waypoints_left)`` is called each step.
    """
    from .control.problem import GuardProblem

    if on_breach not in ("stop", "continue"):
        raise ValueError(f"track: on_breach must be 'stop' or 'continue', got {on_breach!r}")
    sc = platform.scenario
    rng = np.random.default_rng(seed)
    guard = guard or platform.make_guard()
    # the loop's own problem for its re-check: the platform's model, boxes, eps and obstacles, not the guard's
    # (and the dims the guard wraps: a set's heading; the true state is then kept modulo the period)
    per = tuple(getattr(getattr(guard, "problem", None), "periodic", ()))
    check = GuardProblem.build(platform.model, sc.state_box, sc.control_box, platform.eps_x, platform.eps_u,
                               platform.guard_obstacles, margin=0.0, cert_margin=guard.cert_margin, periodic=per,
                               where="tracking")
    draw = (adversary.draw if adversary is not None else
            (lambda r, eps: draw_disturbance(r, eps, disturbance)))
    ref = _Reference(platform, reference, controls)
    x = np.asarray(sc.start, float).copy()
    prior: Box | None = None
    truth = platform.truth   # the simulator's side: true step, collisions, clearance (never the guard's input)
    res = TrackResult(min_clearance=truth.clearance(x))
    horizon = int(getattr(guard, "horizon", 1))
    C = getattr(guard, "invariant", None)   # the set the guard keeps to (its eps_y: assumption A2), or None
    tail = None   # the remaining controls of the last applied plan (the shifted-tail fallback)
    for k in range(max_steps):
        x_ref, nominal = ref.targets(prior, horizon)
        if adversary is not None:
            adversary.begin_step(x)   # the adversary knows the true state (rrtguard.adversary)
        breach = None
        for _ in range(retries + 1):
            meas = platform.sensor.measure(x, rng, draw, prior=prior)
            if prior is not None and MeasuredSet(meas.y, meas.eps_y, sc.state_box, prior, "tracking",
                                                 per).missed_prior:
                # the measured box misses the box certified for this state: A1 (eps_x), A2 (eps_y) or A3 (eps_u)
                # failed, so the last certificate did not hold the truth (the model-breach monitor)
                res.model_breaches += 1
                breach = f"step {k}: the measurement misses the box certified for this step (a bound eps_x, " \
                         f"eps_y or eps_u was violated: the model is wrong here)"
                if on_breach == "stop":
                    break
                prior, tail = None, None   # continue: from the measurement alone, no plan to shift
            sol, failure = _guarded_control(platform, guard, meas, x_ref, res, check, tail, prior, nominal)
            if failure is None or failure[0] == RunStatus.ERROR:
                break
            res.infeasible_steps += 1
        if breach is not None and on_breach == "stop":
            res.status, res.message = RunStatus.MODEL_BREACH, breach
            break
        if failure is not None:
            res.status = failure[0]
            tries = "" if failure[0] == RunStatus.ERROR else f"no certified control after {retries + 1} measurements "
            res.message = f"step {k}: {tries}({failure[1]})" if tries else f"step {k}: {failure[1]}"
            break
        try:
            u_cmd, u_applied, x_next = _move(platform, x, sol, rng, draw, adversary)
        except DynamicsError as exc:  # a user's true dynamics failed: the run's error, not a traceback
            res.status, res.message = RunStatus.ERROR, f"step {k}: the true system failed: {exc}"
            break
        x_next = wrap_point(x_next, sc.state_box, per)   # a heading the guard wraps: the same state modulo 2 pi
        tail = None if sol.controls is None else sol.controls[1:]
        box: Box = sol.box
        res.records.append(_record(k, x, meas, x_ref, u_cmd, u_applied, box, x_next, sol, res.guard_ms[-1]))
        res.steps = k + 1
        res.a2_broken_steps += int(C is not None and C.breaks_a2(meas.eps_y))
        res.box_escapes += int(not contains_mod(box, x_next, sc.state_box, per))
        res.collisions += int(truth.collides(x_next) or not sc.state_box.contains(x_next))
        res.min_clearance = min(res.min_clearance, truth.clearance(x_next))
        prior, x = box, x_next
        ref.advance(k, box, x_ref)
        if progress is not None:
            progress(k, len(ref.waypoints))
        if platform.goal_reached(box):
            res.status, res.message = RunStatus.REACHED, f"goal reached in {res.steps} steps"
            break
        if replan is not None and ref.stalled(k, stall_steps) and len(res.replans) < max_replans:
            res.replans.append(k + 1)
            if ref.replace(k, box, _replan(replan, box.center, len(res.replans))):
                tail = None
    else:
        res.message = f"step limit {max_steps} reached with {len(ref.waypoints)} waypoints left"
    res.paths = ref.segments
    if res.records:   # each step against the path it was tracking
        res.tracking_error = ref.tracking_error(np.array([r.x_next for r in res.records]))
    return res


class _Reference:
    """The path the loop tracks: its waypoints (popped from the front), their controls, the paths tracked so far
    (``segments``: the step each took over and its states), and when it stalls: no waypoint popped for
    ``stall_steps`` steps, or the box's centre farther than the policy's ``drift_distance`` from the path for
    ``drift_steps`` steps in a row."""

    def __init__(self, platform: Platform, reference, controls):
        self.platform = platform
        sc = platform.scenario
        self.waypoints = [np.asarray(w, float) for w in reference]
        if not self.waypoints:
            raise ValueError("the reference path is empty")
        self.n_ref = len(self.waypoints)
        self.controls = (None if controls is None else
                         np.asarray(controls, dtype=np.float64).reshape(self.n_ref, sc.control_box.dim))
        self.segments = [(0, np.vstack([np.asarray(sc.start, float)[None], np.asarray(reference, float)]))]
        self.line = platform.plane_point(self.segments[-1][1])   # the plane polyline of the path being tracked
        self.last_pop, self.n_left, self.off_path = 0, len(self.waypoints), 0
        self.drift_d, self.drift_n = float(platform.policy.drift_distance), int(platform.policy.drift_steps)

    def targets(self, prior: Box | None, horizon: int):
        """(the guard's references, one per horizon step; the path's own controls toward them, or None)."""
        x_ref = self.platform.targets(self.waypoints, prior, horizon)
        nominal = None
        if self.controls is not None and horizon > 1:
            # waypoints are popped from the front only: waypoint j of the list is reference row n_ref - len + j
            rows = self.n_ref - len(self.waypoints) + self.platform.target_indices(self.waypoints, prior, horizon)
            nominal = self.controls[np.clip(rows, 0, self.n_ref - 1)]
        return x_ref, nominal

    def advance(self, k: int, box: Box, x_ref) -> None:
        """After step k with certified box ``box``: pop the waypoints it reached, aim at the goal once every
        waypoint is popped, and count the steps off the path."""
        pf = self.platform
        pf.pop_waypoints(self.waypoints, box)
        if len(self.waypoints) < self.n_left:
            self.last_pop = k
        if not self.waypoints:
            # every waypoint popped but the goal itself not yet reached: aim at the goal position
            self.waypoints.append(pf.goal_waypoint(x_ref[0]))
        self.n_left = len(self.waypoints)
        if self.drift_d > 0:   # the tracking error of this step's box centre, against the path being tracked
            err = float(polyline_distance(pf.plane_point(box.center)[None], self.line)[0])
            self.off_path = self.off_path + 1 if err > self.drift_d else 0

    def stalled(self, k: int, stall_steps: int) -> bool:
        return k - self.last_pop >= stall_steps or (self.drift_d > 0 and self.off_path >= self.drift_n)

    def replace(self, k: int, box: Box, new) -> bool:
        """Track ``new`` (a ``PlanResult``, None when the replan found no path: the old path stays) from step k + 1;
        the stall counters restart either way.  True when the path changed."""
        self.last_pop, self.off_path = k, 0
        if new is None:
            return False
        self.waypoints = [np.asarray(w, float) for w in new.reference]
        self.n_ref = self.n_left = len(self.waypoints)
        self.controls = None if self.controls is None else np.asarray(new.reference_controls, dtype=np.float64)
        self.segments.append((k + 1, np.vstack([box.center[None], np.asarray(new.reference, float)])))
        self.line = self.platform.plane_point(self.segments[-1][1])
        return True

    def tracking_error(self, states) -> np.ndarray:
        """Each true state's distance (plane) to the path it was tracking."""
        pf = self.platform
        X = pf.plane_point(states)
        ends = [s0 for s0, _ in self.segments[1:]] + [len(X)]
        return np.concatenate([polyline_distance(X[s0:e], pf.plane_point(path))
                               for (s0, path), e in zip(self.segments, ends) if e > s0])


def _replan(replan: Callable, x_est: np.ndarray, i: int):
    """``replan(x_est, i)``, or None when it finds no path (the loop keeps its reference)."""
    from .planning import PlanningError

    try:
        new = replan(np.asarray(x_est, dtype=np.float64), i)
    except PlanningError:
        return None
    return new if new is not None and len(new.reference) else None
