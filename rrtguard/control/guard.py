"""The safety guard: per step, the MILP of the paper's eq. (mip) (horizon N), then the certificate.

``SafetyGuard(model, state_box, control_box, eps_x, eps_u, obstacles, encoding, weights)`` is built once;
``guard.solve(y, eps_y, x_ref)`` returns a ``GuardResult``; ``guard.filter(y, eps_y, u_nominal)`` the
certified control closest to a nominal one.  Per step the guard

1. forms the measured state box [max(x_lo, y - eps_y), min(x_hi, y + eps_y)] (eq. mip_input_x),
2. propagates it x all of U through the net (interval arithmetic, outward rounded): the reachable box R
   of every admissible control; its layer bounds are the per-step pre-bounds (Sec. 3.2) (``reach``);
   with a horizon N, R_{i+1} is the propagation of (R_i cap X) x U,
3. keeps only obstacles that meet R_i (sound: every certified box lies in R_i, as interval propagation is
   monotone in its input box), found through an STRtree on their (x, y) projections for large maps,
4. assembles the MILP (``formulation.assemble``; X shrunk and obstacles grown by the solver margin;
   for highspy with stable neurons substituted out, through the per-layout cache) and solves it with
   HiGHS (directly through highspy, or through cvxpy Parameters on a fixed layout built once),
5. certifies the returned controls (clipped into U) independently against all obstacles
   (``certificate.certify_horizon``); only passing controls are returned with status "optimal".
"""
from __future__ import annotations

import dataclasses
import math
import time
import types

import numpy as np

from ..boxes import Box, as_vector, check_eps_x
from ..limits import check_horizon
from ..measurement import MeasuredSet
from ..model import ReluMLP
from ..symbolic import symbolic_chain
from .certificate import certify_measured, stack_obstacles
from .formulation import ENCODINGS, MilpSpec, StageData, StepData, assemble
from .layout_cache import LayoutCache
from .phase_lp import PhaseLpSolver, phase_lp
from .reach import Reach
from .result import GuardResult, GuardStatus, describe_exception
from .solver import TOL
from .symbolic_lp import region_chain, symbolic_lp
from .trust import control_regions, fix_to_hint, hint_point, plan_hint, restrict_controls
from .vertex import VertexSolver

__all__ = ["SafetyGuard", "GuardResult", "GuardStatus", "BACKENDS"]

BACKENDS = ("highs", "cvxpy", "bnb")
_TOL = TOL           # primal/MIP feasibility and integrality tolerance (solver.TOL)
_MAX_LAYOUTS = 256   # compact layouts kept per guard (``layout_cache``)
_NO_CAND = np.zeros(0, dtype=np.int64)
#: seconds per HiGHS call unless the caller says otherwise (``time_limit=None``: no limit).  The guard runs in a
#: control loop: an answer after 10 s is no answer, and one solve of a 4-512-512-2 net took 95 s without it
DEFAULT_TIME_LIMIT = 10.0
#: the symbolic LP's regions, as fractions of the trust region (``_run_symbolic_lp``)
SYMBOLIC_SHRINK = (1.0, 0.25, 0.0625, 0.015625)
#: the symbolic LP runs when the hint's last interval box is this many times wider than its symbolic box in some
#: dimension: where the interval chain has blown up (the pendulum 3-16-16-2: 19-47x at N = 2, 60-100x at N = 3,
#: 1e4x at N = 5; the shipped car ~1x).  Below it the interval tiers keep the step: on the tests' random 2-4-2 and
#: 2-4-3-2 nets at N = 2, 3 the ratio passed 2 in 24 % of 4,800 hints, 10 in 0.3 %, 20 never
SYMBOLIC_GAIN = 20.0
#: stages of back-substitution in the symbolic tier's chains (``symbolic.symbolic_chain``; 1 took the pendulum's
#: N = 10 boxes from 650 to 1.8 wide at fixed controls, more stages gained little)
SYMBOLIC_DEPTH = 1


def _check_options(model, state_box, control_box, encoding, backend, time_limit, u_splits, horizon) -> None:
    if not isinstance(model, ReluMLP):
        raise ValueError(f"SafetyGuard: model must be a ReluMLP, got {type(model).__name__}")
    for name, b in (("state_box", state_box), ("control_box", control_box)):
        if not isinstance(b, Box):
            raise ValueError(f"SafetyGuard: {name} must be a Box, got {type(b).__name__}")
    model.check_io(state_box.dim, control_box.dim, "SafetyGuard: model")
    if encoding not in ENCODINGS:
        raise ValueError(f"SafetyGuard: encoding must be one of {ENCODINGS}, got {encoding!r}")
    if backend not in BACKENDS:
        raise ValueError(f"SafetyGuard: backend must be one of {BACKENDS}, got {backend!r}")
    if time_limit is not None and (isinstance(time_limit, bool) or not (isinstance(time_limit, (int, float))
                                                                          and time_limit > 0)):
        raise ValueError(f"SafetyGuard: time_limit must be a positive number of seconds, got {time_limit!r}")
    if not (isinstance(u_splits, int) and u_splits >= 1):
        raise ValueError(f"SafetyGuard: u_splits must be a positive integer, got {u_splits!r}")
    check_horizon(horizon, "SafetyGuard: horizon")


class SafetyGuard:
    """Certified safety guard for a ReLU model x+ ~ f~(x, u) (eq. mip + certificate), horizon N.

    encoding: ``fast`` (default), ``tight`` or ``paper`` (see ``formulation``); backend: ``highs``
    (highspy directly, default) or ``cvxpy`` (a DPP problem built once, HiGHS underneath).
    margin: the solver margin (X shrunk, obstacles grown in the MILP); default from the tolerance
    argument in ``certificate``; cert_margin: the separation the certificate demands (default margin/100).
    time_limit: seconds per HiGHS call, default ``DEFAULT_TIME_LIMIT`` = 10 s (None: no limit); when it is hit
    the step's status is "timeout" and no control is returned (HiGHS's incumbent is not applied).
    u_splits: cells per control dimension for the per-step pre-bounds of deeper nets (see ``reach``).
    horizon: N >= 1 decision controls u_k..u_{k+N-1} and predicted boxes B_1..B_N, each inside X and off
    every obstacle; N = 1 is eq. (mip) exactly.  The objective of ``solve`` sums the weighted worst-case
    l1 distances of every B_i to its own reference with equal weight per step (a box later in the
    horizon is wider, so its distance already weighs its uncertainty; equal weights keep the first step's
    term as in eq. (mip)).
    u_weights: per control dimension, the weights of ``filter``'s l1 distance to the nominal control
    (default 1).
    invariant: an ``InvariantSet`` C for this model, X, U, eps_x, eps_u; every predicted box must then lie in C
    (the boxes of X minus C join the obstacles, so the certificate checks it too).  At horizon 1 the guard is then
    feasible from every state of C for every measurement within C's eps_y (README, "Safe for good").
    trust: the default of ``solve``'s ``trust`` (a fraction of U's width, one or per control dimension):
    with a hint, ``solve`` first tries the trust region around it (``trust``); None: exact search only.
    """

    def __init__(self, model: ReluMLP, state_box: Box, control_box: Box, eps_x, eps_u, obstacles=(),
                 encoding: str = "fast", weights=None, *, backend: str = "highs",
                 time_limit: float | None = DEFAULT_TIME_LIMIT,
                 margin: float | None = None, cert_margin: float | None = None, prefilter: bool = True,
                 n_slots: int | None = None, u_splits: int = 8, horizon: int = 1, u_weights=None, invariant=None,
                 trust=None, vertex: bool = True):
        t0 = time.perf_counter()
        _check_options(model, state_box, control_box, encoding, backend, time_limit, u_splits, horizon)
        obstacles = list(obstacles)  # once: an iterator is read here, for this guard and its horizon-1 fallback
        self._one_step = None  # with an invariant set and N > 1: the horizon-1 guard it falls back on (``_in_c``)
        self._one_step_args = ((model, state_box, control_box, eps_x, eps_u, obstacles, encoding, weights),
                               dict(backend=backend, time_limit=time_limit, margin=margin, cert_margin=cert_margin,
                                    prefilter=prefilter, u_splits=u_splits, u_weights=u_weights, invariant=invariant))
        self.model, self.state_box, self.control_box = model, state_box, control_box
        self.n_x, self.n_u, self.horizon = state_box.dim, control_box.dim, int(horizon)
        self.eps_x = as_vector(eps_x, "SafetyGuard: eps_x", self.n_x, nonneg=True)
        check_eps_x(self.eps_x, state_box, "SafetyGuard: eps_x")
        self.eps_u = as_vector(eps_u, "SafetyGuard: eps_u", self.n_u, nonneg=True)
        self.weights = (np.ones(self.n_x) if weights is None else
                        as_vector(weights, "SafetyGuard: weights", self.n_x, nonneg=True))
        self.u_weights = (np.ones(self.n_u) if u_weights is None else
                          as_vector(u_weights, "SafetyGuard: u_weights", self.n_u, nonneg=True))
        self.invariant = invariant
        if invariant is not None:  # every certified box must lie in C: X minus C as extra obstacles (``invariant``)
            if not hasattr(invariant, "guard_obstacles"):
                raise ValueError(f"SafetyGuard: invariant must be an InvariantSet, got {type(invariant).__name__}")
            obstacles = list(obstacles) + invariant.guard_obstacles("SafetyGuard: invariant", model, state_box,
                                                                    control_box, self.eps_x, self.eps_u)
        self.obstacles = list(obstacles)
        self.trust = None if trust is None else self._trust_width(trust, "SafetyGuard: trust")
        self.obs_lo, self.obs_hi = stack_obstacles(self.obstacles, self.n_x)
        self.encoding, self.backend_name, self.time_limit, self.prefilter = encoding, backend, time_limit, prefilter
        glob = self._set_margins(margin, cert_margin)
        if invariant is not None and not self.solver_margin < invariant.separation:
            raise ValueError(f"SafetyGuard: invariant: the set's witnesses keep separation {invariant.separation:g}, "
                             f"not more than this guard's solver margin {self.solver_margin:g}")
        self._reach = Reach(model, control_box, self.eps_x, self.eps_u, self._og_lo, self._og_hi,
                            cells=encoding != "paper", u_splits=u_splits, prefilter=prefilter)
        n_obs = len(self.obstacles)
        self.n_slots = n_obs if not prefilter else (min(n_obs, 8) if n_slots is None else int(n_slots))
        # highspy takes a fresh model each step, so it may drop stable neurons; cvxpy needs a fixed layout
        self._spec = MilpSpec(model, control_box.lower, control_box.upper, self.eps_x, self.eps_u, self.weights,
                              encoding, compact=backend != "cvxpy",
                              fixed_pre=glob.pre[:-1] if encoding == "paper" else None, horizon=self.horizon)
        self._fspec = None
        self._layouts = LayoutCache(_MAX_LAYOUTS)
        self._backend = None
        self.mip_start = False  # a hint as HiGHS MIP start (measured slower: HiGHS completes it by a sub-MIP)
        #: with a trust region, first the LP with every binary fixed as at the hint (``trust.fix_to_hint``)
        self.trust_lp = True
        #: a trust region's MILP with more free binaries than this is declined (status timeout, at once) instead of
        #: solved (seconds at N = 10), for a caller with cheaper fallbacks; None (default): no limit.  The closed
        #: loop keeps None: on the unicycle the declined MILPs were the plans that arrived (README, inertia)
        self.region_binaries_max: int | None = None
        self._phase_solver = None
        #: at N > 1, when the phase LP gives no certified plan: the LP on the symbolic chain's boxes (``symbolic_lp``)
        self.symbolic_lp = True
        self._make_backend(self.n_slots)
        # horizon 1, one or two controls: the exact vertex enumeration first, the MILP when it does not apply
        self._vertex = (VertexSolver(model, control_box.lower, control_box.upper, self.eps_u, self.eps_x)
                        if vertex and self.horizon == 1 and encoding != "paper" and backend != "cvxpy" else None)
        self.build_ms = (time.perf_counter() - t0) * 1e3

    # -- set-up ---------------------------------------------------------------------------------
    def _trust_width(self, trust, field: str) -> np.ndarray:
        """A trust fraction (one, or one per control dimension) as half-widths of the control region."""
        f = as_vector(trust, field, None, nonneg=True)
        if f.size not in (1, self.n_u):
            raise ValueError(f"{field}: expected 1 or {self.n_u} numbers, got {f.size}")
        return np.broadcast_to(f, (self.n_u,)) * (self.control_box.upper - self.control_box.lower)

    def _set_margins(self, margin, cert_margin):
        """Solver and certificate margins, X shrunk and the obstacles grown by the solver margin; returns the
        interval bounds over X x U (the paper's pre-bounds, Sec. 3.2)."""
        X, U = self.state_box, self.control_box
        self._zlo = np.concatenate([X.lower, U.lower])
        self._zhi = np.concatenate([X.upper, U.upper])
        glob = self.model.interval_bounds(self._zlo, self._zhi, outward=True)
        self.solver_margin = float(margin) if margin is not None else self._default_margin(glob)
        self.cert_margin = float(cert_margin) if cert_margin is not None else self.solver_margin / 100
        for nm, v in (("margin", self.solver_margin), ("cert_margin", self.cert_margin)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"SafetyGuard: {nm} must be finite and >= 0, got {v}")
        self._xs_lo = X.lower + self.solver_margin
        self._xs_hi = X.upper - self.solver_margin
        if np.any(self._xs_lo > self._xs_hi):
            raise ValueError(f"SafetyGuard: state_box is thinner than twice the solver margin {self.solver_margin:g}")
        self._og_lo = self.obs_lo - self.solver_margin
        self._og_hi = self.obs_hi + self.solver_margin
        return glob

    def _default_margin(self, glob) -> float:
        """m_s = max(1e-6 scale, 10 tau (1 + M_max)(layers + 1) prod max(1, ||W||_inf)) (see certificate)."""
        scale = max(1.0, float(np.max(np.abs(np.r_[self._zlo, self._zhi]))))
        m_max = max(float(np.max(np.abs(np.r_[lo, hi]))) for lo, hi in glob.pre)
        amp = 1.0
        for W, _ in self.model.layers:
            amp *= max(1.0, float(np.max(np.abs(W).sum(axis=1))))
        return max(1e-6 * scale, 10 * _TOL * (1 + max(m_max, scale)) * (len(self.model.layers) + 1) * amp)

    def _make_backend(self, n_slots: int) -> None:
        """The solver backend; for cvxpy a DPP problem on the fixed layout with ``n_slots`` obstacle slots
        (the filter's problem is built on its first use)."""
        self.n_slots = n_slots
        if self.backend_name == "bnb":
            from .bnb_backend import BnbBackend

            if self._backend is None:
                self._backend = BnbBackend(self.time_limit, _TOL)
            self._filter_backend = self._backend
        elif self.backend_name == "highs":
            from .highs_backend import HighsBackend

            if self._backend is None:
                self._backend = HighsBackend(self.time_limit, _TOL)
            self._filter_backend = self._backend
        else:
            self._backend = self._cvxpy_backend(self._spec)
            self._filter_backend = None

    def _cvxpy_backend(self, spec: MilpSpec):
        from .cvxpy_backend import CvxpyBackend

        # the layout does not depend on the numbers: any consistent step builds the template
        c = self.state_box.center
        pre, r_lo, r_hi = self._reach.bounds(c, c)
        stage = self._stage_data(c, _NO_CAND, self.n_slots, pre, r_lo, r_hi)
        tmpl = StepData(a0x=c, b0x=c, stages=[stage] * self.horizon, u_nom=self.control_box.center)
        return CvxpyBackend(assemble(spec, tmpl), self.time_limit, _TOL)

    def _filter_spec(self) -> MilpSpec:
        """The spec of ``filter``: ``solve``'s with the objective on u_0 (built on first use)."""
        if self._fspec is None:
            self._fspec = dataclasses.replace(self._spec, u_weights=self.u_weights)
        return self._fspec

    # -- per step -------------------------------------------------------------------------------
    def _stage_data(self, x_ref, cand, n_slots, pre, r_lo, r_hi) -> StageData:
        """One predicted box's numbers: pre-bounds, the box it must stay in, ``n_slots`` obstacle slots
        holding the candidate obstacles ``cand`` (the rest inactive)."""
        if self.encoding == "paper":
            big_lo, big_hi = self._xs_lo, self._xs_hi
        else:
            big_lo, big_hi = np.maximum(self._xs_lo, r_lo), np.minimum(self._xs_hi, r_hi)
        K = n_slots
        obs_lo = np.tile(big_lo, (K, 1))
        obs_hi = np.tile(big_hi, (K, 1))
        active = np.zeros(K, bool)
        k = cand.size
        obs_lo[:k] = self._og_lo[cand]
        obs_hi[:k] = self._og_hi[cand]
        active[:k] = True
        return StageData(x_ref=x_ref, pre=pre, big_lo=big_lo, big_hi=big_hi, obs_lo=obs_lo,
                         obs_hi=obs_hi, active=active, can_lo=obs_lo >= big_lo, can_hi=obs_hi <= big_hi)

    def _fail(self, status, msg, t0, n_bin=0, solver_ms=0.0, n_obs=0, milp_box=None, milp_obj=float("nan"),
              cert=None) -> GuardResult:
        total = (time.perf_counter() - t0) * 1e3
        # no box for a failed step (a rejected box is not certified; it stays in ``certificate``)
        return GuardResult(status=GuardStatus(status), milp_box=milp_box, n_binaries=n_bin, build_ms=self.build_ms,
                           solve_ms=total, overhead_ms=total - solver_ms, solver_ms=solver_ms, message=msg,
                           milp_objective=milp_obj, n_obstacles=n_obs, certificate=cert)

    def _measure(self, y, eps_y, prior, where: str) -> MeasuredSet:
        """The step's input set (``rrtguard.measurement``): the measured box cap X cap prior."""
        return MeasuredSet(y, eps_y, self.state_box, prior, where=where)

    def _reach_stages(self, a0x, b0x, u_in=None):
        """Per stage i: (pre-bounds, R_i, candidate obstacles), R_{i+1} from (R_i cap X shrunk) x U (or x the
        stage's trust region ``u_in``); or an error message when every reachable box of some stage leaves X."""
        out = []
        lo, hi = a0x, b0x
        for i in range(self.horizon):
            pre, r_lo, r_hi = self._reach.bounds(lo, hi, None if u_in is None else (u_in[0][i], u_in[1][i]))
            lo, hi = np.maximum(self._xs_lo, r_lo), np.minimum(self._xs_hi, r_hi)
            # paper: the MILP proves the last stage infeasible itself; an empty box cannot be propagated
            if np.any(lo > hi) and (self.encoding != "paper" or i < self.horizon - 1):
                return None, ("every reachable next-state box leaves X" if i == 0 else
                              f"every reachable box of predicted step {i + 1} leaves X")
            out.append((pre, r_lo, r_hi, self._reach.candidates(r_lo, r_hi)))
        return out, ""

    def _build_step(self, a0x, b0x, x_refs, u_nom, u_in=None):
        """(the step's data: reachable boxes, prefiltered obstacles; the number of obstacles in the MILP;
        "") or (None, 0, why every control is infeasible)."""
        stages, msg = self._reach_stages(a0x, b0x, u_in)
        if stages is None:
            return None, 0, msg
        n_cand = max(s[3].size for s in stages)
        if self.backend_name == "cvxpy" and n_cand > self.n_slots:  # grow the fixed-size problem, rebuild once
            self._make_backend(max(2 * self.n_slots, n_cand))
        # the MILP sees the references clipped into X and u_nom clipped into U: every feasible box lies in X,
        # and for [l, h] inside X and r >= x_hi, max(|l - r|, |h - r|) = (r - x_hi) + max(|l - x_hi|, |h - x_hi|)
        # (likewise |u - n| = (n - u_hi) + |u - u_hi| for u in U, n >= u_hi): a constant plus the distance to the
        # clipped point, so the optimal controls are the same and a reference of 1e20 puts no 1e20 into the MILP
        x_refs = self.state_box.clip_point(x_refs)
        u_nom = None if u_nom is None else self.control_box.clip_point(u_nom)
        data = [self._stage_data(x_refs[i], cand, self.n_slots if self.backend_name == "cvxpy" else cand.size,
                                 pre, r_lo, r_hi)  # highspy takes a fresh model each step: no empty slots
                for i, (pre, r_lo, r_hi, cand) in enumerate(stages)]
        n_obs = stages[0][3].size if self.horizon == 1 else np.unique(np.concatenate([s[3] for s in stages])).size
        return StepData(a0x=a0x, b0x=b0x, stages=data, u_nom=u_nom), int(n_obs), ""

    def _assemble(self, spec: MilpSpec, step: StepData):
        """``assemble``, through the per-layout cache for the compact (highspy) layout (``layout_cache``)."""
        return self._layouts.assemble(spec, step)

    def _x_refs(self, x_ref) -> np.ndarray:
        """x_ref of shape (n_x,) (used for every predicted box) or (horizon, n_x), as (horizon, n_x)."""
        try:
            a = np.asarray(x_ref, dtype=np.float64)
        except (TypeError, ValueError):
            a = None  # as_vector names the field
        if a is not None and a.ndim == 2:
            if a.shape != (self.horizon, self.n_x) or not np.all(np.isfinite(a)):
                raise ValueError(f"guard.solve: x_ref must have shape ({self.n_x},) or ({self.horizon}, {self.n_x}) "
                                 f"with finite entries, got shape {a.shape}")
            return a
        return np.broadcast_to(as_vector(x_ref, "guard.solve: x_ref", self.n_x), (self.horizon, self.n_x))

    def solve(self, y, eps_y, x_ref, prior: Box | None = None, *, hint=None, trust=None,
              full: bool = True) -> GuardResult:
        """One guard step; bad input raises ValueError, solver trouble gives status "error" and a hit time limit
        "timeout" (never raises, never returns an uncertified control).

        x_ref: the reference of B_1, shape (n_x,) (then used for every predicted box) or one per box,
        shape (horizon, n_x); finite, of any size: the MILP sees it clipped into X (the same optimal controls;
        ``objective`` is still measured to the reference as given).
        prior: a box known to hold the true state, intersected with the measured box
        (``rrtguard.measurement.MeasuredSet``; an empty intersection gives "infeasible").
        hint: controls to start from (1 to N rows, e.g. the last plan shifted, ``trust.shifted_plan``): the
        centre of the trust region below (alone it changes nothing unless ``mip_start`` is set).
        trust: with a hint, a fraction of U's width per control dimension (or one for all; default the
        guard's ``trust``): first the step restricted to u_i in hint_i +- trust (U_hi - U_lo) (``trust``:
        much faster at long horizons, but a restriction that can miss the optimum; its result says so in
        ``message``) -- the LP of the hint's phases and faces (``phase_lp``; with ``trust_lp``), then where
        the hint's interval boxes blow up the LP on the symbolic chain's boxes (``symbolic_lp``; with
        ``symbolic_lp``), else the region's MILP -- then the full MILP when that gives no certified control.
        Without ``trust`` the hint is only a MIP start (when ``mip_start`` is set; off by default, it was
        measured slower).
        full: False skips that full MILP (seconds at long horizons) and returns the trust region's failure,
        for a caller with a cheaper certified fallback (the closed loop: the shifted tail, ``recertify``).

        Every vector argument has exactly n entries (no scalar broadcasting; ``boxes.as_vector``)."""
        t0 = time.perf_counter()
        meas = self._measure(y, eps_y, prior, "guard.solve")
        x_refs = self._x_refs(x_ref)
        return self._in_c(self._solve(t0, meas, x_refs, hint, trust, full), "solve", y, eps_y, x_refs[0],
                          prior=prior)

    def _solve(self, t0, meas: MeasuredSet, x_refs, hint, trust, full=True) -> GuardResult:
        """``solve`` after its input checks: the trust region around the hint first when there is one."""
        if hint is None:
            if trust is not None:
                raise ValueError("guard.solve: trust needs a hint (the controls to centre the trust region on)")
            return self._run(t0, meas, x_refs, None)
        H = plan_hint(hint, self.horizon, self.control_box, "guard.solve: hint")
        d = self.trust if trust is None else self._trust_width(trust, "guard.solve: trust")
        if d is not None:
            regions = control_regions(self.control_box, self.eps_u, H, d)
            if self.trust_lp:  # the LP of the hint's phases and faces first (``phase_lp``, ``trust.fix_to_hint``)
                decided, r = self._run_phase_lp(t0, meas, x_refs, H, regions)
                if self.symbolic_lp and self.horizon > 1 and (r is None or not r.ok):
                    rs = self._run_symbolic_lp(t0, meas, x_refs, H, d)
                    if rs is not None:
                        return rs
                if not decided:  # an obstacle the plan does not decide: the MILP with the other binaries fixed
                    r = self._run(t0, meas, x_refs, None, H, regions, fix=True)
                if r.ok:
                    what = "the LP of the hint's phases and faces" if decided else "the hint's fixed binaries"
                    return dataclasses.replace(r, message=f"optimal for {what} in the trust region around the hint")
            r = self._run(t0, meas, x_refs, None, H, regions)
            if r.ok:
                return dataclasses.replace(r, message="optimal within the trust region around the hint")
            if not full:
                return dataclasses.replace(r, message=f"no certified control in the trust region: {r.message}")
        return self._run(t0, meas, x_refs, None, H)

    def _run_phase_lp(self, t0, meas: MeasuredSet, x_refs, hint, regions):
        """(decided, result): the trust region's LP with every phase and face fixed as at the hint, in closed
        form (``phase_lp``); decided is False when the hint point does not decide it (then result is None)."""
        if meas.empty:
            return False, None
        U = self.control_box
        step, n_obs, _ = self._build_step(meas.lower, meas.upper, x_refs, None, regions[2:])
        if step is None:
            return False, None
        point = hint_point(self.model, meas.lower, meas.upper, np.clip(hint, regions[0], regions[1]), U.lower,
                           U.upper, self.eps_u, self.eps_x)
        lp = phase_lp(self.model, meas.lower, meas.upper, regions[0], regions[1], U.lower, U.upper, self.eps_u,
                      self.eps_x, step.stages, point, self.weights)
        if lp is None:
            return False, None
        if self._phase_solver is None:
            self._phase_solver = PhaseLpSolver(_TOL, self.time_limit)
        out = self._phase_solver.solve(lp)
        if out.status != "optimal" or not np.all(np.isfinite(out.z)):
            return True, self._fail(out.status if out.status != "optimal" else "error", out.message, t0, 0,
                                    out.solver_ms, n_obs)
        nv, nx = lp.n_v, self.n_x
        v = out.z[:nv]
        (m_lo, c_lo), (m_hi, c_hi) = lp.box0
        z = np.concatenate([v, m_lo @ v + c_lo, m_hi @ v + c_hi])  # u, then B_1's endpoints (the MILP box)
        cols = {"u": np.arange(nv).reshape(self.horizon, self.n_u), "x_lo": nv + np.arange(nx)[None],
                "x_hi": nv + nx + np.arange(nx)[None]}
        return True, self._certified(t0, z, types.SimpleNamespace(cols=cols), out, meas, x_refs, None, 0, n_obs)

    def _run_symbolic_lp(self, t0, meas: MeasuredSet, x_refs, hint, d) -> GuardResult | None:
        """The symbolic LP (``symbolic_lp``) on the trust region of half-width ``d`` around the hint, then on
        regions 4, 16 and 64 times smaller (its boxes are relaxations over the region: a smaller region gives
        tighter ones, down to the fixed-control boxes of the certificate); the first certified plan, or None.
        Only where the interval chain blows up: when the hint's last interval box is ``SYMBOLIC_GAIN`` times
        wider than its symbolic box in some dimension; elsewhere the interval tiers (no relaxation over the
        region, objectives comparable with the full MILP's) keep the step."""
        if meas.empty:
            return None
        U = self.control_box
        refs = self.state_box.clip_point(x_refs)
        if self._phase_solver is None:
            self._phase_solver = PhaseLpSolver(_TOL, self.time_limit)
        nx = self.n_x
        Hc = U.clip_point(hint)
        ib = hint_point(self.model, meas.lower, meas.upper, Hc, U.lower, U.upper, self.eps_u, self.eps_x)[-1]
        s_lo, s_hi = symbolic_chain(self.model, meas.lower, meas.upper, U.lower, U.upper, self.eps_u, self.eps_x, Hc,
                                    Hc, variable=False, depth=SYMBOLIC_DEPTH).box[-1]
        if not np.any(ib[2] - ib[1] > SYMBOLIC_GAIN * (s_hi - s_lo)):
            return None
        for k, shrink in enumerate(SYMBOLIC_SHRINK):
            lo, hi, _, _ = control_regions(U, self.eps_u, hint, d * shrink)
            Hc = np.clip(hint, lo, hi)
            ch = region_chain(self.model, meas.lower, meas.upper, lo, hi, U.lower, U.upper, self.eps_u, self.eps_x,
                              SYMBOLIC_DEPTH)
            lp = symbolic_lp(ch, lo, hi, self._xs_lo, self._xs_hi, self._og_lo, self._og_hi, refs, self.weights, Hc)
            if lp is None:
                continue
            out = self._phase_solver.solve(lp)
            if out.status != "optimal" or not np.all(np.isfinite(out.z)):
                continue
            nv = lp.n_v
            v = out.z[:nv]
            (m_lo, c_lo), (m_hi, c_hi) = lp.box0
            z = np.concatenate([v, m_lo @ v + c_lo, m_hi @ v + c_hi])  # u, then B_1's endpoints (the LP's box)
            cols = {"u": np.arange(nv).reshape(self.horizon, self.n_u), "x_lo": nv + np.arange(nx)[None],
                    "x_hi": nv + nx + np.arange(nx)[None]}
            r = self._certified(t0, z, types.SimpleNamespace(cols=cols), out, meas, x_refs, None, 0, 0)
            if r.ok:
                what = "the trust region" if k == 0 else f"{shrink:g} of the trust region"
                return dataclasses.replace(r, message=f"optimal for the symbolic LP in {what} around the hint")
        return None

    def filter(self, y, eps_y, u_nominal, prior: Box | None = None) -> GuardResult:
        """The certified control whose first entry u_k is closest to ``u_nominal`` (weighted l1, weights
        ``u_weights``), with the same certificate as ``solve``.  With a horizon N the later controls only
        keep the predicted boxes feasible (no objective on them: any certified tail is accepted).

        A finite ``u_nominal`` of any size is clipped into U before the MILP sees it (the l1 distance to a point
        outside the box U is a constant plus the distance to its clip, so the optimal control is the same;
        ``objective`` is still the distance to ``u_nominal`` as given); a non-finite one is a ValueError.
        prior: as in ``solve``."""
        t0 = time.perf_counter()
        meas = self._measure(y, eps_y, prior, "guard.filter")
        un = as_vector(u_nominal, "guard.filter: u_nominal", self.n_u)
        return self._in_c(self._run(t0, meas, np.zeros((self.horizon, self.n_x)), un), "filter", y, eps_y, un,
                          prior=prior)

    def _in_c(self, res: GuardResult, method: str, *args, **kw) -> GuardResult:
        """With an invariant set C and N > 1: when no N-step plan stays in C, the horizon-1 guard with C, which is
        feasible from every state of C (README, "Safe for good"); its result (one control) is returned."""
        if res.ok or self.invariant is None or self.horizon == 1 or res.status == GuardStatus.ERROR:
            return res
        if self._one_step is None:
            a, kw1 = self._one_step_args
            self._one_step = SafetyGuard(*a, **kw1, horizon=1)
        one = getattr(self._one_step, method)(*args, **kw)
        return one if one.ok else res

    def recertify(self, y, eps_y, controls, prior: Box | None = None) -> GuardResult:
        """Certify a given control sequence (1 to ``horizon`` controls) from this measurement: every predicted
        box by the same float64 certificate as ``solve``, no MILP.  Status "optimal" with those controls and
        boxes when all pass, else "uncertified" naming the step.

        ``prior``: a box known to hold the true state (the last step's certified box B_1); the measured box is
        intersected with it (``MeasuredSet``; a prior that is not a Box of the state's dimension is a
        ValueError, one the measurement misses gives "uncertified").  The shifted tail of the last plan then
        passes whenever interval propagation is monotone in its input box (the new input box lies inside B_1,
        so each new box lies inside the corresponding old one, which passed): a certified continuation for
        N - 1 steps after any solved step."""
        t0 = time.perf_counter()
        meas = self._measure(y, eps_y, prior, "guard.recertify")
        try:
            U = np.asarray(controls)
            U = np.atleast_2d(U.astype(np.float64)) if U.dtype.kind in "fiu" else None
        except (TypeError, ValueError):
            U = None
        if U is None:
            raise ValueError(f"guard.recertify: controls must be 1 to {self.horizon} rows of {self.n_u} real numbers, "
                             f"got {controls!r:.80}")
        if U.ndim != 2 or U.shape[1] != self.n_u or not 1 <= len(U) <= self.horizon or not np.all(np.isfinite(U)):
            raise ValueError(f"guard.recertify: controls must be 1 to {self.horizon} finite rows of {self.n_u}, "
                             f"got shape {U.shape}")
        U = self.control_box.clip_point(U)
        if meas.empty:
            return self._fail("uncertified", f"guard.recertify: {meas.reason}", t0)
        certs = self._certify(meas, U)
        if not certs[-1].ok:
            return self._fail("uncertified", f"the given controls fail at step {len(certs)} of {len(U)}: "
                              f"{certs[-1].reason}", t0, cert=certs[-1])
        total = (time.perf_counter() - t0) * 1e3
        boxes = [c.box for c in certs]
        return GuardResult(status=GuardStatus.OPTIMAL, u=U[0], box=boxes[0], build_ms=self.build_ms, solve_ms=total,
                           overhead_ms=total, certificate=certs[0], controls=U, pred_boxes=boxes,
                           message="re-certified given controls")

    def _certify(self, meas: MeasuredSet, controls, symbolic: bool = True) -> list:
        """The certificates of B_1..B_N from the input set at ``controls`` (``certificate.certify_measured``;
        ``symbolic=False``: the interval chain alone)."""
        return certify_measured(self.model, self.state_box, self.control_box, self.eps_x, self.eps_u, self.obs_lo,
                                self.obs_hi, meas, controls, self.cert_margin, symbolic=symbolic)

    def _solver_for(self, filtering: bool):
        if filtering and self._filter_backend is None:
            self._filter_backend = self._cvxpy_backend(self._filter_spec())
        return self._filter_backend if filtering else self._backend

    def _run(self, t0, meas: MeasuredSet, x_refs, u_nom, hint=None, regions=None, fix=False) -> GuardResult:
        if meas.empty:
            return self._fail("infeasible", meas.reason, t0)
        n_obs = 0
        try:
            if self._vertex is not None and regions is None:
                res = self._vertex_step(t0, meas, x_refs, u_nom)
                if res is not None:
                    return res
            step, n_obs, msg = self._build_step(meas.lower, meas.upper, x_refs, u_nom,
                                                None if regions is None else regions[2:])
            if step is None:
                return self._fail("infeasible", msg, t0)
            spec = self._spec if u_nom is None else self._filter_spec()
            data = self._assemble(spec, step)
            if regions is not None:
                U = self.control_box
                data = restrict_controls(data, regions[0], regions[1], U.lower, U.upper, self.eps_u)
                if fix:
                    point = hint_point(self.model, meas.lower, meas.upper, np.clip(hint, regions[0], regions[1]),
                                       U.lower, U.upper, self.eps_u, self.eps_x)
                    data = fix_to_hint(data, step.stages, point)[0]
            n_bin = data.n_free_binaries()
            if regions is not None and self.region_binaries_max is not None and n_bin > self.region_binaries_max:
                return self._fail("timeout", f"the trust region's MILP keeps {n_bin} free binaries (more than "
                                  f"region_binaries_max = {self.region_binaries_max}): declined unsolved", t0, n_bin,
                                  0.0, n_obs)
            start = None if hint is None or not self.mip_start else (data.cols["u"].reshape(-1), hint.reshape(-1))
            solver = self._solver_for(u_nom is not None)
            out = solver.solve(data) if start is None else solver.solve(data, hint=start)
        except Exception as exc:  # never raise mid-run on solver or modelling trouble
            return self._fail("error", f"guard MILP failed: {describe_exception(exc)}", t0, n_obs=n_obs)
        if out.status != "optimal":
            return self._fail(out.status, out.message, t0, n_bin, out.solver_ms, n_obs)
        z = out.z
        if z is None or not np.all(np.isfinite(z)):
            return self._fail("error", "HiGHS returned a non-finite solution", t0, n_bin, out.solver_ms, n_obs)
        return self._certified(t0, z, data, out, meas, x_refs, u_nom, n_bin, n_obs)

    def _certified(self, t0, z, data, out, meas, x_refs, u_nom, n_bin, n_obs) -> GuardResult:
        """The certificate on the MILP's controls (clipped into U); only passing controls are returned."""
        lo, hi = z[data.cols["x_lo"][0]], z[data.cols["x_hi"][0]]
        milp_box = Box(np.minimum(lo, hi), np.maximum(lo, hi))
        controls = self.control_box.clip_point(z[data.cols["u"]])
        certs = self._certify(meas, controls)
        bad = certs[-1]
        if not bad.ok:
            i = len(certs) - 1
            where = "" if self.horizon == 1 else f" at predicted step {i + 1} of {self.horizon}"
            return self._fail("uncertified", f"certificate rejected the MILP's control{where}: {bad.reason}", t0,
                              n_bin, out.solver_ms, n_obs, milp_box, out.objective, bad)
        return self._optimal(t0, controls, certs, milp_box, out.objective, out.solver_ms, x_refs, u_nom, n_bin, n_obs)

    def _vertex_step(self, t0, meas, x_refs, u_nom) -> GuardResult | None:
        """Horizon 1 by vertex enumeration (``vertex``): the certified optimum, or None (the MILP decides,
        also every infeasible step).  Its inputs are those ``_build_step`` gives the MILP: the step's
        pre-bounds, the prefiltered obstacles grown, X shrunk, the reference clipped into X."""
        # plain pre-bounds over the measured box x U (no cells: the solver cuts its own regions, ``vertex``)
        U = self.control_box
        pre, r_lo, r_hi = self._reach.bounds(meas.lower, meas.upper, (U.lower, U.upper))
        if (np.maximum(self._xs_lo, r_lo) > np.minimum(self._xs_hi, r_hi)).any():
            return None
        cand = self._reach.candidates(r_lo, r_hi)
        n_obs = int(cand.size)
        t1 = time.perf_counter()
        v = self._vertex.solve(meas.lower, meas.upper, pre, self.state_box.clip_point(x_refs[0]), self._xs_lo,
                               self._xs_hi, self._og_lo[cand], self._og_hi[cand], self.weights,
                               None if u_nom is None else self.control_box.clip_point(u_nom), self.u_weights)
        solver_ms = (time.perf_counter() - t1) * 1e3
        if v is None:
            return None
        controls = self.control_box.clip_point(v.u[None])
        certs = self._certify(meas, controls)
        if not certs[-1].ok:  # not expected (the MILP's margins); the MILP then has the last word
            return None
        return self._optimal(t0, controls, certs, Box(v.lo, np.maximum(v.lo, v.hi)), v.objective, solver_ms, x_refs,
                             u_nom, 0, n_obs, f"optimal by vertex enumeration ({v.n_regions} regions, "
                             f"{v.n_points} points)")

    def _optimal(self, t0, controls, certs, milp_box, milp_obj, solver_ms, x_refs, u_nom, n_bin, n_obs,
                 message="") -> GuardResult:
        """The result of certified ``controls`` (``certs``: their certificates, all passing)."""
        boxes = [c.box for c in certs]
        if u_nom is None:
            obj = float(sum(np.dot(self.weights, np.maximum(np.abs(b.lower - xr), np.abs(b.upper - xr)))
                            for b, xr in zip(boxes, x_refs, strict=True)))
        else:
            obj = float(np.dot(self.u_weights, np.abs(controls[0] - u_nom)))
        total = (time.perf_counter() - t0) * 1e3
        return GuardResult(status=GuardStatus.OPTIMAL, u=controls[0], box=boxes[0], milp_box=milp_box, objective=obj,
                           n_binaries=n_bin, build_ms=self.build_ms, solve_ms=total,
                           overhead_ms=total - solver_ms, solver_ms=solver_ms, message=message,
                           milp_objective=milp_obj, n_obstacles=n_obs, certificate=certs[0],
                           controls=controls, pred_boxes=boxes)
