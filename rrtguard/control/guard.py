"""The safety guard: per step, the paper's eq. (mip) (horizon N) through a ladder of rungs, then the certificate.

``SafetyGuard(model, state_box, control_box, eps_x, eps_u, obstacles, encoding, weights)`` is built once: its
``GuardProblem`` (the fixed data, checked once, obstacles indexed) and its ``Ladder`` (the rungs its
``GuardOptions`` choose, ``ladder.build_ladder``).  Per step

* ``solve(y, eps_y, x_ref)`` returns a ``GuardResult``: the certified control whose certified box(es) lie in X,
  miss every obstacle and are l1-closest to the reference (eq. mip_objective);
* ``filter(y, eps_y, u_nominal)``: the certified control closest to a nominal one;
* ``recertify(y, eps_y, controls)``: a given plan, certified (no solver);

each from the input set [max(x_lo, y - eps_y), min(x_hi, y + eps_y)] cap prior (eq. mip_input_x,
``MeasuredSet``).  The ladder (module ``ladder``) tries its rungs cheapest first -- the trust region around a
hint, the shifted tail, the exact vertex enumeration and MILP, an invariant set's witness -- and the float64
certificate (``certificate``) decides: only a control it passes is returned with status "optimal".  A step's
``deadline`` bounds the whole ladder; a cut step applies the best certified control there is and says so.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..boxes import Box, as_vector
from ..limits import check_horizon
from ..measurement import MeasuredSet
from ..model import ReluMLP
from ..periodic import near
from .backends import DEFAULT_TIME_LIMIT, backend_names
from .certificate import certify_plan
from .increments import cached_table
from .ladder import GuardOptions, Ladder, build_ladder
from .polytope import PolytopeSet
from .problem import GuardProblem
from .result import GuardResult, GuardStatus
from .tier import Clock, Query
from .trust import plan_hint

__all__ = ["SafetyGuard", "GuardResult", "GuardStatus", "GuardOptions", "DEFAULT_TIME_LIMIT", "backend_names"]


class SafetyGuard:
    """Certified safety guard for a ReLU model x+ ~ f~(x, u) (eq. mip + certificate), horizon N.

    The problem: model, X, U, eps_x, eps_u, obstacles (boxes of the full state space), ``weights`` (per state
    dimension, eq. mip_objective), ``u_weights`` (``filter``'s l1 distance to the nominal control, default 1),
    ``margin`` (the solver margin: X shrunk, obstacles grown in every rung; default from the tolerance argument in
    ``certificate``), ``cert_margin`` (the separation the certificate demands, default margin / 100).

    horizon: N >= 1 decision controls u_k..u_{k+N-1} and predicted boxes B_1..B_N, each inside X and off every
    obstacle; N = 1 is eq. (mip) exactly.  The objective of ``solve`` sums the weighted worst-case l1 distances of
    every B_i to its own reference with equal weight per step (a box later in the horizon is wider, so its
    distance already weighs its uncertainty; equal weights keep the first step's term as in eq. (mip)).
    invariant: an ``InvariantSet`` C for this model, X, U, eps_x, eps_u and obstacles (a set made for others is a
    ValueError naming what differs); every predicted box must then lie in C (the boxes of X minus C join the
    obstacles, so the certificate checks it too), and C's witnesses are the ladder's last rung.  At horizon 1 the
    guard is then feasible from every state of C for every measurement within C's eps_y (README, "Safe for good").
    A set with periodic dims (``InvariantSet.periodic``, the car's heading) makes the guard wrap them
    (``GuardProblem.periodic``): the measured box wraps instead of being cut by X there (``MeasuredSet``), the
    certificate cuts a box at the seam (``certificate``), and a step whose measured box crosses the seam runs only
    the rungs that need no solver (C's grid controls, the shifted tail, its witnesses): the solving rungs keep their
    boxes inside X as it is.  The true state is then taken modulo the period (``tracking``).
    Or a ``PolytopeSet`` P (``polytope``): every predicted box must lie in P (its faces are rows of every MILP and
    a check of the certificate), and P's linear witness at the measured centre is the last rung; the same
    guarantee from every state of P.

    The ladder's options (``GuardOptions``; give ``options=`` or any of its fields by keyword): ``encoding``
    (``fast`` default, ``tight``, ``paper``), ``backend`` (a registered name, ``backends.backend_names()``:
    highs, bnb, cvxpy, scip), ``time_limit`` (seconds per solver call, default 10; a call it stops gives no
    control: status "timeout"), ``deadline`` (seconds per step, whole ladder and certificate; default None),
    ``trust`` (a fraction of U's width: with a hint, the trust region around it first), ``vertex``, ``prefilter``,
    ``u_splits``, ``n_slots``, ``trust_lp``, ``symbolic_lp``, ``region_binaries_max``, ``mip_start``, ``tail``,
    ``rollout``, ``wide``, ``short``, ``search`` (see ``GuardOptions``).  ``GuardOptions.for_loop(N)`` is the
    closed loop's.
    """

    def __init__(self, model: ReluMLP, state_box: Box, control_box: Box, eps_x, eps_u, obstacles=(),
                 encoding: str | None = None, weights=None, *, horizon: int = 1, invariant=None,
                 margin: float | None = None, cert_margin: float | None = None, u_weights=None,
                 options: GuardOptions | None = None, **option_kw):
        t0 = time.perf_counter()
        fields = {f.name for f in dataclasses.fields(GuardOptions)}
        unknown = set(option_kw) - fields
        if unknown:
            raise TypeError(f"SafetyGuard: unknown option(s) {', '.join(sorted(unknown))} (see GuardOptions)")
        if options is not None and not isinstance(options, GuardOptions):
            raise ValueError(f"SafetyGuard: options must be GuardOptions, got {type(options).__name__}")
        if encoding is not None:
            option_kw["encoding"] = encoding
        self.options = dataclasses.replace(options or GuardOptions(), **option_kw).check("SafetyGuard")
        self.horizon = check_horizon(horizon, "SafetyGuard: horizon")
        problem = GuardProblem.build(model, state_box, control_box, eps_x, eps_u, obstacles, weights=weights,
                                     u_weights=u_weights, margin=margin, cert_margin=cert_margin)
        self.invariant = invariant
        if invariant is not None:
            problem = _with_invariant(problem, invariant)
        self.problem = problem
        o = self.options
        one = None
        if self.horizon > 1 and (o.short or o.rollout or invariant is not None):
            one = Ladder(problem, build_ladder(problem, o, 1, invariant), 1)
        self.one_step = one   # the horizon-1 ladder of the same problem (its rungs end a short ladder)
        self.ladder = Ladder(problem, build_ladder(problem, o, self.horizon, invariant, one), self.horizon)
        self.build_ms = (time.perf_counter() - t0) * 1e3
        self.ladder.build_ms = self.build_ms
        if one is not None:
            one.build_ms = self.build_ms

    # -- the problem's data (read-only views) ---------------------------------------------------------
    model = property(lambda self: self.problem.model)
    state_box = property(lambda self: self.problem.state_box)
    control_box = property(lambda self: self.problem.control_box)
    eps_x = property(lambda self: self.problem.eps_x)
    eps_u = property(lambda self: self.problem.eps_u)
    weights = property(lambda self: self.problem.weights)
    u_weights = property(lambda self: self.problem.u_weights)
    solver_margin = property(lambda self: self.problem.solver_margin)
    cert_margin = property(lambda self: self.problem.cert_margin)
    n_x = property(lambda self: self.problem.n_x)
    n_u = property(lambda self: self.problem.n_u)
    encoding = property(lambda self: self.options.encoding)
    backend_name = property(lambda self: self.options.backend)
    time_limit = property(lambda self: self.options.time_limit)
    deadline = property(lambda self: self.options.deadline)

    @property
    def obstacles(self) -> list[Box]:
        """Every box the certified boxes must miss (the map's, and X minus C with an invariant set)."""
        return list(self.problem.obstacles)

    @property
    def trust(self) -> np.ndarray | None:
        """The trust region's default half widths per control dimension (None: regions only where a call
        gives ``trust``)."""
        return None if self.options.trust is None else self._trust_width(self.options.trust, "SafetyGuard: trust")

    def _trust_width(self, trust, field: str) -> np.ndarray:
        """A trust fraction (one, or one per control dimension) as half-widths of the control region."""
        f = as_vector(trust, field, None, nonneg=True)
        if f.size not in (1, self.n_u):
            raise ValueError(f"{field}: expected 1 or {self.n_u} numbers, got {f.size}")
        U = self.control_box
        return np.broadcast_to(f, (self.n_u,)) * (U.upper - U.lower)

    # -- per step -----------------------------------------------------------------------------------
    def _x_refs(self, x_ref, where: str) -> np.ndarray:
        """x_ref of shape (n_x,) (used for every predicted box) or (horizon, n_x), as (horizon, n_x)."""
        try:
            a = np.asarray(x_ref, dtype=np.float64)
        except (TypeError, ValueError):
            a = None  # as_vector names the field
        if a is not None and a.ndim == 2:
            if a.shape != (self.horizon, self.n_x) or not np.all(np.isfinite(a)):
                raise ValueError(f"{where}: x_ref must have shape ({self.n_x},) or ({self.horizon}, {self.n_x}) "
                                 f"with finite entries, got shape {a.shape}")
            return a
        return np.broadcast_to(as_vector(x_ref, f"{where}: x_ref", self.n_x), (self.horizon, self.n_x))

    def query(self, y, eps_y, x_ref=None, prior: Box | None = None, *, u_nominal=None, hint=None, nominal=None,
              trust=None, deadline=None, where: str = "guard.solve") -> Query:
        """One step's ``Query`` for the ladder (the inputs of ``solve`` / ``filter``, validated; ValueError
        naming the argument)."""
        t0 = time.perf_counter()
        meas = MeasuredSet(y, eps_y, self.state_box, prior, where=where, periodic=self.problem.periodic)
        if u_nominal is not None:
            u_nom = as_vector(u_nominal, f"{where}: u_nominal", self.n_u)
            x_refs = np.zeros((self.horizon, self.n_x))
        else:
            u_nom, x_refs = None, self._x_refs(x_ref, where)
            if self.problem.periodic and not meas.empty:
                # a heading's reference: its copy nearest the measured box (the MILP's boxes live in X as it is, and
                # its distance is not round the circle)
                x_refs = np.array(x_refs)
                c = 0.5 * (meas.lower + meas.upper)
                for j in self.problem.periodic:
                    x_refs[:, j] = near(x_refs[:, j], c[j], self.state_box.width[j])
        if deadline is None:
            deadline = self.options.deadline
        elif isinstance(deadline, bool) or not (isinstance(deadline, (int, float)) and 0 < deadline < np.inf):
            raise ValueError(f"{where}: deadline must be a positive number of seconds, got {deadline!r}")
        H = tail = N = None
        if hint is not None:
            rows = hint
            steps = 1 if self.invariant is None else self.invariant.steps
            if steps > self.horizon and np.ndim(hint) == 2 and self.horizon < len(hint) < steps:
                rows = np.asarray(hint)[:self.horizon]   # the rest of a k-step witness: its head centres regions
            H = plan_hint(rows, self.horizon, self.control_box, f"{where}: hint")
            tail = self.control_box.clip_point(np.atleast_2d(np.asarray(hint, dtype=np.float64)))
        elif trust is not None:
            raise ValueError(f"{where}: trust needs a hint (the controls to centre the trust region on)")
        if nominal is not None:
            N = plan_hint(nominal, self.horizon, self.control_box, f"{where}: nominal")
        width = trust if trust is not None else self.options.trust
        d = None if width is None else self._trust_width(width, f"{where}: trust")
        u_clip = None if u_nom is None else self.control_box.clip_point(u_nom)
        return Query(meas=meas, x_refs=x_refs, clock=Clock(t0, deadline), u_nom=u_nom, u_clip=u_clip, hint=H,
                     tail=tail, nominal=N, trust=d)

    def solve(self, y, eps_y, x_ref, prior: Box | None = None, *, hint=None, nominal=None, trust=None,
              full: bool = True, deadline: float | None = None, only=None) -> GuardResult:
        """One guard step; bad input raises ValueError, solver trouble gives status "error", a time limit or the
        deadline with nothing certified "timeout" (never raises, never returns an uncertified control).

        x_ref: the reference of B_1, shape (n_x,) (then used for every predicted box) or one per box,
        shape (horizon, n_x); finite, of any size: the MILP sees it clipped into X (the same optimal controls;
        ``objective`` is still measured to the reference as given).
        prior: a box known to hold the true state (the last certified box B_1), intersected with the measured box
        (``rrtguard.measurement.MeasuredSet``; an empty intersection gives "infeasible").
        hint: controls to start from (1 to N rows, e.g. the last plan shifted, ``trust.shifted_plan``): the
        centre of the trust region, and (N > 1) the shifted tail the ladder re-certifies as it is.
        nominal: a second centre (the reference path's own controls toward this step's targets).
        trust: the trust region's half width as a fraction of U's width per control dimension (or one for all;
        default the guard's ``trust``): the step restricted to u_i in hint_i +- trust (U_hi - U_lo) first, a
        restriction (much faster at long horizons) that can miss the optimum; its result says so in ``message``.
        full: False runs the trust regions' rungs only (not the exact vertex enumeration and full MILP, seconds at
        long horizons, nor the fallbacks): the trust region's failure is returned.
        deadline: seconds for this step (default the guard's): the ladder stops there and applies the best
        certified control it has (``GuardResult.deadline`` marks the step).
        only: names of the rungs to run (``guard.ladder.tiers``; tests and benchmarks of one rung).

        Every vector argument has exactly n entries (no scalar broadcasting; ``boxes.as_vector``)."""
        q = self.query(y, eps_y, x_ref, prior, hint=hint, nominal=nominal, trust=trust, deadline=deadline)
        r = self.ladder.run(q, only=only, full=full)
        if not full and not r.ok and q.trust is not None:
            r = dataclasses.replace(r, message=f"no certified control in the trust region: {r.message}")
        return r

    def filter(self, y, eps_y, u_nominal, prior: Box | None = None, *, hint=None, deadline: float | None = None,
               only=None) -> GuardResult:
        """The certified control whose first entry u_k is closest to ``u_nominal`` (weighted l1, weights
        ``u_weights``), with the same certificate as ``solve``.  With a horizon N the later controls only
        keep the predicted boxes feasible (no objective on them: any certified tail is accepted).  ``hint``: the
        last applied plan shifted (the trust region's centre and the shifted tail, as in ``solve``).

        A finite ``u_nominal`` of any size is clipped into U before any rung sees it (the l1 distance to a point
        outside the box U is a constant plus the distance to its clip, so the optimal control is the same;
        ``objective`` is still the distance to ``u_nominal`` as given); a non-finite one is a ValueError.
        prior: as in ``solve``."""
        q = self.query(y, eps_y, None, prior, u_nominal=u_nominal, hint=hint, deadline=deadline,
                       where="guard.filter")
        return self.ladder.run(q, only=only)

    def certificates(self, y, eps_y, controls, prior: Box | None = None, symbolic: bool = True) -> list:
        """The certificates of B_1..B_k of ``controls`` (k rows) from this measurement (``certificate
        .certify_plan``; stops at the first failure); ``symbolic=False``: the interval chain alone."""
        meas = MeasuredSet(y, eps_y, self.state_box, prior, where="guard.certificates", periodic=self.problem.periodic)
        return certify_plan(self.problem, meas, self._controls(controls, "guard.certificates"), symbolic)

    def _controls(self, controls, where: str) -> np.ndarray:
        try:
            U = np.asarray(controls)
            U = np.atleast_2d(U.astype(np.float64)) if U.dtype.kind in "fiu" else None
        except (TypeError, ValueError):
            U = None
        if U is None:
            raise ValueError(f"{where}: controls must be 1 to {self.horizon} rows of {self.n_u} real numbers, "
                             f"got {controls!r:.80}")
        if U.ndim != 2 or U.shape[1] != self.n_u or not 1 <= len(U) <= self.horizon or not np.all(np.isfinite(U)):
            raise ValueError(f"{where}: controls must be 1 to {self.horizon} finite rows of {self.n_u}, "
                             f"got shape {U.shape}")
        return self.control_box.clip_point(U)

    def recertify(self, y, eps_y, controls, prior: Box | None = None) -> GuardResult:
        """Certify a given control sequence (1 to ``horizon`` controls) from this measurement: every predicted
        box by the same float64 certificate as ``solve``, no solver.  Status "optimal" with those controls and
        boxes when all pass, else "uncertified" naming the step.

        ``prior``: a box known to hold the true state (the last step's certified box B_1); the measured box is
        intersected with it (``MeasuredSet``; a prior that is not a Box of the state's dimension is a
        ValueError, one the measurement misses gives "uncertified").  The shifted tail of the last plan then
        passes whenever interval propagation is monotone in its input box (the new input box lies inside B_1,
        so each new box lies inside the corresponding old one, which passed): a certified continuation for
        N - 1 steps after any solved step."""
        t0 = time.perf_counter()
        meas = MeasuredSet(y, eps_y, self.state_box, prior, where="guard.recertify", periodic=self.problem.periodic)
        U = self._controls(controls, "guard.recertify")
        if meas.empty:
            return GuardResult(status=GuardStatus.UNCERTIFIED, message=f"guard.recertify: {meas.reason}",
                               build_ms=self.build_ms, solve_ms=(time.perf_counter() - t0) * 1e3)
        certs = certify_plan(self.problem, meas, U)
        total = (time.perf_counter() - t0) * 1e3
        if not certs[-1].ok:
            return GuardResult(status=GuardStatus.UNCERTIFIED, message=f"the given controls fail at step "
                               f"{len(certs)} of {len(U)}: {certs[-1].reason}", build_ms=self.build_ms,
                               solve_ms=total, overhead_ms=total, certificate=certs[-1])
        boxes = [c.box for c in certs]
        return GuardResult(status=GuardStatus.OPTIMAL, u=U[0], box=boxes[0], build_ms=self.build_ms, solve_ms=total,
                           overhead_ms=total, certificate=certs[0], controls=U, pred_boxes=boxes,
                           message="re-certified given controls", tier="recertify")

    def __repr__(self) -> str:
        return (f"SafetyGuard({self.model}, horizon {self.horizon}, {len(self.problem.obstacles)} obstacles, "
                f"rungs {[t.name for t in self.ladder.tiers]})")


def _with_invariant(problem: GuardProblem, invariant) -> GuardProblem:
    """``problem`` with the set: P's faces, or X minus C as terminal boxes (k steps) or obstacles (one step), the set's
    periodic dims and its increment table; a set that does not fit this guard is a ValueError naming it."""
    polytope = isinstance(invariant, PolytopeSet)
    if not (polytope or hasattr(invariant, "complement_boxes")):
        raise ValueError(f"SafetyGuard: invariant must be an InvariantSet or a PolytopeSet, got "
                         f"{type(invariant).__name__}")
    invariant.check_matches("SafetyGuard: invariant", problem.model, problem.state_box, problem.control_box,
                            problem.eps_x, problem.eps_u, obstacles=list(problem.obstacles))
    if not problem.solver_margin < invariant.separation:
        raise ValueError(f"SafetyGuard: invariant: the set's witnesses keep separation {invariant.separation:g}, "
                         f"not more than this guard's solver margin {problem.solver_margin:g}")
    if polytope:                # every certified box in P: P's faces join the problem
        return problem.with_faces(invariant.H, invariant.h)
    if invariant.steps > 1:     # returns within k steps: C binds a plan's last box (the k-step theorem)
        problem = problem.with_terminal(invariant.complement_boxes())
    else:                       # control invariant: every box in C: X minus C as extra obstacles
        problem = problem.with_obstacles(invariant.complement_boxes())
    # the set's witnesses are certified with the boxes its search used; a set that wraps a dim makes the guard wrap it
    problem = problem.with_periodic(invariant.periodic)
    problem = problem.with_increments(cached_table(problem.model, problem.state_box, problem.control_box,
                                                   problem.eps_u, invariant.controls))
    if problem.periodic:
        problem.wide   # noqa: B018 -- built here, with the guard, not on its first step
    return problem
