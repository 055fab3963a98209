"""The guard's ladder: which rungs a step tries, in which order, built in one place; and the runner.

``GuardOptions`` holds every choice; ``build_ladder(problem, options)`` turns it into the list of ``Tier`` s (the
only place that decides which tier runs when); ``Ladder.run(query)`` tries them in order and applies the float64
certificate to every candidate: the first that passes is the step's answer, which the certificate has the last
word on.  The rungs, cheapest first:

1. the trust region around the hint (the last plan shifted; horizons, or any call with a hint and a trust
   width): the phase LP, the symbolic LP (N > 1, where the interval chain blows up), the MILP with the hint's
   binaries fixed, the region's MILP (``tiers.phase_lp``, ``tiers.symbolic_lp``, ``tiers.region``);
2. the shifted tail, re-certified as it is (``tail="early"``, the closed loop's place; ``tiers.fallback``);
3. the same region tiers around the reference path's own controls (a query's ``nominal``), around the horizon-1
   guard rolled out along the model (``rollout``), and both regions ``wide`` times wider;
4. the exact rungs: at horizon 1 the vertex enumeration (``tiers.vertex``) then the full MILP
   (``tiers.milp``); at N > 1 the full N-step MILP, or with ``short`` the horizon-1 rungs instead (their control
   is certified for one step, its plan has one box: the full N-step MILP, seconds at N = 10, adds nothing
   there, since its first step is a horizon-1 plan) -- the full MILP then only on a cold step, one with no hint
   and no reference controls to centre a region on; with an invariant set at N > 1 the horizon-1 rungs also
   follow the N-step MILP (from every state of C they are feasible);
5. with an invariant set C, its grid controls scored (``tiers.grid``: the one-step plans that end in C, toward
   the reference; no solver, so they run past the deadline; at N = 1 their best also competes with an answer the
   deadline cut short, and the lower objective is applied); without a set, at N = 1, a grid of U scored the same
   way (one safe step); the shifted tail where ``tail="last"`` (the default:
   a fallback when the exact rungs find nothing), then the invariant set's witness, or a safe polytope's linear
   witness (``tiers.fallback``; with a polytope P its faces are rows of every MILP and a check of the
   certificate, so a rung that ignores them proposes, the certificate refuses, and the next rung goes on).  With
   a k-step set C (``InvariantSet.steps`` > 1) C is a terminal constraint: only a plan's last box must lie in C
   (the tiers' last stage, the certificate), a witness is a sequence of up to k controls, and the shifted tail --
   the committed rest of a plan or witness, at any horizon, whatever ``tail`` says -- is what carries the state
   back into C (README, "Safe for good").

Time: ``deadline`` (seconds per step, None: none) is the runner's.  Each solving rung gets the time left (HiGHS its
time limit; an incumbent the deadline stops is certified and applied, marked); once the deadline has passed the
runner skips to the cheap rungs (grid controls, tail, witness), which need no solver; the solving rungs stop early
enough to leave them the certificates they compute (``Tier.certificates``, timed as the last steps' certificates),
so the step's wall time stays within the deadline plus a certificate's time.  At N = 1 the solving rungs rest
while the deadline keeps cutting them for nothing (``Ladder.run``: the grid answers first; every ``PROBE``-th step
tries them again).  The trust regions' rungs stop at
``REGION_SHARE`` of the deadline, so the exact rungs after them (at N > 1 the horizon-1 guard) always get the rest.
A step the deadline cut is marked (``GuardResult.deadline``); an exact rung that finished still gives the step's
verdict ("infeasible" is then honest).  A periodic problem whose measured box crosses the seam runs the cheap rungs
only (``guard``). Exceptions are bugs: a rung that raises ends the step as ``error`` at once, nothing applied.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
import time
from dataclasses import dataclass

import numpy as np

from ..limits import check_horizon
from ..periodic import crosses_seam
from .backends import DEFAULT_TIME_LIMIT, SolverOptions, backend_class, make_backend
from .certificate import certify_plan
from .formulation import ENCODINGS
from .milp_step import StepMilp
from .polytope import PolytopeSet
from .problem import GuardProblem
from .result import GuardResult, GuardStatus, describe_exception
from .tier import Candidate, Clock, DeadlineReached, Failure, Query, Tier, objective
from .tiers.fallback import PolytopeWitnessTier, ShiftedTailTier, WitnessTier
from .tiers.grid import GridTier, grid_controls
from .tiers.milp import FullMilpTier
from .tiers.phase_lp import PhaseLpTier
from .tiers.region import WIDE, FixedMilpTier, RegionMilpTier, RegionSpec
from .tiers.symbolic_lp import SymbolicLpTier
from .tiers.vertex import VertexTier
from .trust import LOOP_TRUST

__all__ = ["GuardOptions", "Ladder", "build_ladder", "LOOP_DEADLINE"]

#: the closed loop's deadline per step when the map names no control period (seconds)
LOOP_DEADLINE = 0.05
#: the trust regions' rungs stop at this fraction of the step's deadline: the rest is the exact rungs' (at N > 1
#: the horizon-1 guard, a millisecond or two), so a step whose regions run long still gets a certified control
REGION_SHARE = 0.7
#: resting (``Ladder.run``): after this many steps in a row on which the deadline cut the solving rungs for nothing,
#: the cheap rungs answer first, and every ``PROBE``-th step runs the whole ladder again
FUTILE, PROBE = 8, 16


@dataclass(frozen=True)
class GuardOptions:
    """Every choice of the guard's ladder (module docstring); validated by ``check``.

    encoding: ``fast``, ``tight`` or ``paper`` (``formulation``); backend: the full MILP's (a name in
    ``backends.backend_names()``); region_backend / lp_backend: the trust region's MILPs / LPs; time_limit:
    seconds per solver call (None: no limit; a call it stops gives no control); deadline: seconds per step (the
    runner's; None: none); prefilter, n_slots, u_splits: the MILP's obstacle prefilter, a fixed layout's slots,
    the cells of U for deeper nets' pre-bounds (``reach``); vertex: the horizon-1 vertex rung; trust: the trust
    region's half width as a fraction of U's width (one, or one per control dimension; None: no regions unless a
    call gives one); trust_lp / symbolic_lp: the region's LP rungs; region_binaries_max: decline a region MILP with
    more free binaries; mip_start: the hint as the full MILP's start; tail: where the shifted-tail rung stands,
    "early" (right after the region around the hint: the closed loop), "last" (after the exact rungs: a fallback
    when they find nothing) or "off"; rollout: the
    region around the horizon-1 guard rolled out; wide: the wide regions' factor (None: none); short: at N > 1,
    the horizon-1 rungs instead of the full N-step MILP; search: the backend's named search preset; compact: the
    MILP's layout, stable neurons substituted out per step (True) or one fixed layout (False; a ``fixed_layout``
    backend needs it), None: as the backend needs (both give the same optima: tests/test_guard.py)."""

    encoding: str = "fast"
    backend: str = "highs"
    region_backend: str = "bnb"
    lp_backend: str = "highs"
    time_limit: float | None = DEFAULT_TIME_LIMIT
    deadline: float | None = None
    prefilter: bool = True
    n_slots: int | None = None
    u_splits: int = 8
    vertex: bool = True
    trust: object = None
    trust_lp: bool = True
    symbolic_lp: bool = True
    region_binaries_max: int | None = None
    mip_start: bool = False
    tail: str = "last"
    rollout: bool = False
    wide: float | None = None
    short: bool = False
    search: str = "ours"
    compact: bool | None = None

    @classmethod
    def for_loop(cls, horizon: int, **kw) -> GuardOptions:
        """The closed loop's ladder (the Gymnasium wrapper's too): at N > 1 the trust region around the last plan
        (``trust.LOOP_TRUST``), the shifted tail, the rollout and the wide regions, the horizon-1 rungs last;
        at N = 1 the defaults.  ``kw`` overrides."""
        base = dict(trust=LOOP_TRUST, tail="early", rollout=True, wide=WIDE, short=True) if horizon > 1 else {}
        return cls(**{**base, **kw})

    def check(self, where: str = "SafetyGuard") -> GuardOptions:
        """These options, validated (a ValueError naming the option)."""
        if self.encoding not in ENCODINGS:
            raise ValueError(f"{where}: encoding must be one of {ENCODINGS}, got {self.encoding!r}")
        for name in ("backend", "region_backend", "lp_backend"):
            backend_class(getattr(self, name), f"{where}: {name}")
        for name in ("time_limit", "deadline"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, numbers.Real) or not (v > 0)
                                  or not math.isfinite(v)):
                raise ValueError(f"{where}: {name} must be a positive number of seconds, got {v!r}")
        if not (isinstance(self.u_splits, int) and not isinstance(self.u_splits, bool) and self.u_splits >= 1):
            raise ValueError(f"{where}: u_splits must be a positive integer, got {self.u_splits!r}")
        if self.tail not in ("early", "last", "off"):
            raise ValueError(f"{where}: tail must be 'early', 'last' or 'off', got {self.tail!r}")
        if self.wide is not None and not (isinstance(self.wide, numbers.Real) and self.wide >= 1):
            raise ValueError(f"{where}: wide must be a factor >= 1, got {self.wide!r}")
        return self

    def solver_options(self, time_limit: float | None = None) -> SolverOptions:
        return SolverOptions(time_limit=self.time_limit if time_limit is None else time_limit, search=self.search)


def build_ladder(problem: GuardProblem, options: GuardOptions, horizon: int, invariant=None,
                 one_step: Ladder | None = None) -> list[Tier]:
    """The rungs of a guard on ``problem`` at ``horizon`` (module docstring), in order.  ``one_step``: the
    horizon-1 ladder of the same problem (N > 1: its rungs end a ``short`` ladder, and it rolls out the hint)."""
    o = options
    fixed = backend_class(o.backend).capabilities.fixed_layout
    compact = (not fixed) if o.compact is None else o.compact
    if compact and fixed:
        raise ValueError(f"SafetyGuard: compact: the {o.backend} backend needs one fixed layout (compact=False)")
    step = StepMilp(problem, horizon, o.encoding, compact=compact, n_slots=o.n_slots, u_splits=o.u_splits,
                    prefilter=o.prefilter)
    lp = make_backend(o.lp_backend, o.solver_options(), where="lp_backend")
    region_milp = make_backend(o.region_backend, o.solver_options(), where="region_backend")

    def region_tiers(spec: RegionSpec) -> list[Tier]:
        tiers: list[Tier] = []
        if o.trust_lp:
            tiers.append(PhaseLpTier(spec, lp))
            if o.symbolic_lp and horizon > 1:
                tiers.append(SymbolicLpTier(spec, lp))
            tiers.append(FixedMilpTier(spec, region_milp, o.region_binaries_max))
        tiers.append(RegionMilpTier(spec, region_milp, o.region_binaries_max))
        for t in tiers:
            t.rung, t.share = "region", REGION_SHARE
        return tiers

    hint = RegionSpec("hint", "hint", lambda p, q: q.hint, step)
    nominal = RegionSpec("nominal", "reference controls", lambda p, q: q.nominal, step)
    tiers: list[Tier] = region_tiers(hint)
    k_step = invariant is not None and invariant.steps > 1
    if o.tail == "early" and (horizon > 1 or k_step):
        tiers.append(ShiftedTailTier(horizon))
    tiers += region_tiers(nominal)
    if o.rollout and horizon > 1 and one_step is not None:
        tiers += region_tiers(RegionSpec("rollout", "horizon-1 rollout", _rollout(one_step), step))
    if o.wide is not None:
        for c in (hint, nominal):
            tiers += region_tiers(RegionSpec(c.name, c.label, c.centre, step, scale=o.wide))
    tiers += _exact_rungs(problem, o, step, horizon, fixed, invariant, one_step)
    scored, witness = _set_rungs(problem, invariant, horizon)
    tiers += scored
    if (o.tail == "last" and horizon > 1) or (k_step and o.tail != "early"):
        tiers.append(ShiftedTailTier(horizon))   # k-step C: the committed rest of a witness, at any horizon
    return tiers + witness


def _set_rungs(problem, invariant, horizon: int) -> tuple[list, list]:
    """The set's rungs: (before the shifted tail, after it) -- an ``InvariantSet``'s grid controls (one step into C,
    scored) and its witnesses; a safe polytope's linear witness; without a set, at horizon 1, a grid of U scored the
    same way (one safe step: where the deadline cuts the MILP of a large net, the step still has a control toward
    its reference)."""
    if invariant is None:
        return ([GridTier(grid_controls(np.zeros((0, problem.n_u)), problem.control_box), in_set=False)]
                if horizon == 1 else []), []
    if isinstance(invariant, PolytopeSet):
        return [], [PolytopeWitnessTier(invariant)]
    return [GridTier(grid_controls(invariant.controls, problem.control_box))], [WitnessTier(invariant)]


def _exact_rungs(problem, o: GuardOptions, step, horizon, fixed, invariant, one_step) -> list[Tier]:
    """Rung 4 of the module docstring: at horizon 1 the vertex enumeration and the full MILP; at N > 1 the full
    N-step MILP (with ``short`` only on a cold step, no hint and no reference controls) and, with ``short`` or an
    invariant set, the horizon-1 ladder's exact rungs."""
    if horizon == 1:
        exact: list[Tier] = []
        if o.vertex and o.encoding != "paper" and not fixed:
            exact.append(VertexTier(problem, step.reach))
        exact.append(FullMilpTier(problem, step, o.backend, o.solver_options(), mip_start=o.mip_start))
    else:
        exact = [FullMilpTier(problem, step, o.backend, o.solver_options(), mip_start=o.mip_start,
                              cold_only=o.short, name="cold-start MILP" if o.short else "MILP")]
        if (o.short or invariant is not None) and one_step is not None:
            exact += [_Alias(t, f"horizon-1 {t.name}") for t in one_step.tiers if t.name in ("vertex", "MILP")]
    for t in exact:
        t.rung = "exact"
    return exact


def _applies(tier: Tier, only, full: bool, seam: bool, held) -> bool:
    """Whether ``tier`` runs this step: among ``only``'s names, a region's rung when not ``full``, no solving rung
    on a measured box across the seam (their boxes live in X as it is; the cheap rungs certify through the periodic
    chain), and once a cut answer is held only the rungs that compete with it."""
    if (only is not None and tier.name not in only) or (not full and getattr(tier, "rung", "") != "region"):
        return False
    if seam and not tier.cheap:
        return False
    return held is None or tier.competes


class _Alias(Tier):
    """A rung of the horizon-1 ladder inside a longer one, under its own name (the same object: one cache)."""

    def __init__(self, tier: Tier, name: str):
        self.inner, self.name, self.horizon, self.cheap = tier, name, tier.horizon, tier.cheap

    def try_step(self, problem, q):
        return self.inner.try_step(problem, q)


def _rollout(one: Ladder):
    """The centre of the rollout region: the horizon-1 guard applied greedily along the model's nominal trajectory
    from the measurement toward each step's target (each control one-step safe from the box around that nominal
    state, not a plan: the region around it is what gets certified), or None when not even the first step has a
    control."""
    from ..measurement import MeasuredSet

    def centre(problem: GuardProblem, q: Query):
        x, H = np.asarray(q.meas.y, dtype=np.float64), []
        # the inner ladder's own clock, ending where the calling rung's share does: sharing the step's clock, its
        # rungs (share 1) ran to the whole deadline and the exact rungs after the regions found no time left
        outer = q.clock
        clock = Clock(outer.t0, None if outer.deadline is None else outer.share * outer.deadline)
        for target in q.x_refs:
            sub = Query(meas=MeasuredSet(x, q.meas.eps_y, problem.state_box, where="rollout"), x_refs=target[None],
                        clock=clock)
            r = one.run(sub)
            outer.cut |= clock.cut
            if not r.ok:
                break
            H.append(np.asarray(r.u, dtype=np.float64))
            x = problem.model.step(x, H[-1])
        if not H:
            return None
        H = np.array(H)
        return np.vstack([H, np.repeat(H[-1:], len(q.x_refs) - len(H), axis=0)])

    return centre


class Ladder:
    """The runner (module docstring): ``tiers`` of one guard on ``problem`` at ``horizon``."""

    def __init__(self, problem: GuardProblem, tiers: list[Tier], horizon: int, build_ms: float = 0.0):
        self.problem, self.tiers, self.horizon, self.build_ms = problem, tiers, check_horizon(horizon), build_ms
        self._cert_s = 5e-4   # a running estimate of one certificate's seconds (the deadline's reserve)
        # a horizon-1 rung that competes with a cut answer (the objectives then compare one box with one box)
        self._competitor = self.horizon == 1 and any(t.competes for t in tiers)
        # the cheap rungs that compute certificates themselves (the set's grid): the deadline keeps their time back
        self._certifying = [t for t in tiers if t.cheap and t.certificates]
        self._cheap = {t.name for t in tiers if t.cheap}
        self._futile, self._steps = 0, 0   # steps in a row the deadline cut the solving rungs for nothing; steps run

    def tier(self, name: str) -> Tier:
        """The rung called ``name`` (ValueError listing the names otherwise)."""
        for t in self.tiers:
            if t.name == name:
                return t
        raise ValueError(f"no rung {name!r}; this ladder has {[t.name for t in self.tiers]}")

    def run(self, q: Query, *, only=None, full: bool = True) -> GuardResult:
        """The first certified candidate of the rungs in order (``only``: these rung names only; ``full`` False:
        the trust regions' rungs only), or the step's failure.

        Resting (horizon 1 with a competing cheap rung, the set's grid): after ``FUTILE`` steps in a row on which the
        deadline cut the solving rungs and a cheap rung's answer was applied, a step runs the cheap rungs first and
        applies their answer, except every ``PROBE``-th step, which runs the whole ladder (a solving rung that answers
        there ends the rest); a step the cheap rungs cannot answer runs the whole ladder in the time left."""
        if q.meas.empty:
            return self._fail(q, Failure("infeasible", q.meas.reason))
        self._steps += 1
        if (self._competitor and self._futile >= FUTILE and self._steps % PROBE and only is None and full):
            r = self._run(q, only, full, rest=True)
            if r.ok:
                # marked as cut: the deadline decided which rungs ran
                return dataclasses.replace(r, deadline=True, message=f"{r.message} (the solving rungs rest: the "
                                           f"deadline cut them without an answer on {self._futile} steps in a row)")
        r = self._run(q, only, full)
        if self._competitor and only is None and full and r.ok:
            if r.tier not in self._cheap:
                self._futile = 0   # a solving rung answered
            elif q.clock.cut:
                self._futile += 1  # they ran into the deadline and a cheap rung answered (not: a step across the seam)
        return r

    def _run(self, q: Query, only, full: bool, rest: bool = False) -> GuardResult:
        # kept back from the solving rungs: the answer's certificates and the cheap rungs' own
        q.clock.reserve = (2 + sum(t.certificates for t in self._certifying)) * self._cert_s
        last: Failure | None = None
        decided: Failure | None = None
        skipped = []
        p = self.problem
        seam = bool(p.periodic) and crosses_seam(q.meas.lower, q.meas.upper, p.state_box, p.periodic)
        held = None   # a solving rung's answer the deadline cut short: a competing rung may still beat it
        for tier in self.tiers:
            if not _applies(tier, only, full, seam or rest, held):
                continue
            q.clock.share = tier.share
            left = None if tier.cheap else q.clock.left()
            if left is not None and left <= 0:   # past the rung's share of the deadline: cheap rungs still run
                q.clock.cut = True
                skipped.append(tier.name)
                continue
            try:
                result, fail = self._climb(tier, q)
            except DeadlineReached:
                q.clock.cut = True
                skipped.append(tier.name)
                continue
            except Exception as exc:  # a bug in a rung: the step's error, never an honest "infeasible"
                return self._fail(q, Failure("error", f"the guard's {tier.name} rung failed: "
                                             f"{describe_exception(exc)}"))
            if result is not None:
                held, done = self._weigh(tier, result, held)
                if done is not None:
                    return done
                continue
            # a fallback's failure (a tail or witness that does not pass) never hides why the solving rungs failed
            if fail is not None and (last is None or not tier.cheap):
                last = fail
                if getattr(tier, "rung", "") == "exact" and fail.status != "timeout":
                    decided = fail   # an exact rung finished: its verdict stands, whatever the deadline cut before
        if held is not None:
            return held
        return self._fail(q, decided or self._verdict(q, last, skipped, seam and not rest))

    def _weigh(self, tier: Tier, result: GuardResult, held: GuardResult | None):
        """(the answer to hold, the step's answer or None) after ``tier`` certified ``result``: against a held answer
        the lower objective (the same objective on certified boxes, one step each); an answer the deadline cut short
        (not the rung's optimum) is held while a competing rung may follow (``Tier.competes``, horizon 1)."""
        if held is not None:
            return None, (result if result.objective < held.objective else held)
        if self._competitor and result.deadline and not result.exact and not tier.cheap:
            return result, None
        return None, result

    def _climb(self, tier: Tier, q: Query):
        """(the first certified result of the rung's attempts, None), or (None, its last failure or None)."""
        attempts, fail = tier.try_step(self.problem, q), None
        try:
            for att in attempts:
                if isinstance(att, Failure):
                    fail = att
                    continue
                result, fail = self._certify(q, tier, att)
                if result is not None:
                    return result, None
            return None, fail
        finally:
            if hasattr(attempts, "close"):
                attempts.close()

    @staticmethod
    def _verdict(q: Query, last: Failure | None, skipped: list, seam: bool = False) -> Failure:
        """Why the step has no certified control: the deadline when it cut the ladder (unless a rung failed as a
        bug), else the last solving rung's failure (across the seam: that only the cheap rungs applied)."""
        if seam and last is None:
            last = Failure("infeasible", "the measured box crosses the periodic seam, where only the rungs without a "
                           "solver apply (the set's grid controls, the shifted tail, its witnesses), and none gave a "
                           "control")
        if q.clock.cut and (last is None or last.status != "error"):
            what = f"; rungs cut or skipped: {', '.join(dict.fromkeys(skipped))}" if skipped else ""
            return Failure("timeout", f"the step's deadline of {q.clock.deadline * 1e3:g} ms came before any "
                           f"certified control{what}" + (f" (last: {last.message})" if last else ""))
        return last or Failure("infeasible", "no rung of the guard's ladder applies to this step")

    def _certify(self, q: Query, tier: Tier, c: Candidate):
        """(the optimal result, None) when the certificate passes ``c``, else (None, its uncertified failure)."""
        p = self.problem
        meas = q.meas if c.meas is None else c.meas
        controls = p.control_box.clip_point(np.atleast_2d(np.asarray(c.controls, dtype=np.float64)))
        t1 = time.perf_counter()
        certs = certify_plan(p, meas, controls)
        self._cert_s = 0.8 * self._cert_s + 0.2 * (time.perf_counter() - t1)
        bad = certs[-1]
        if not bad.ok:
            i = len(certs) - 1
            where = "" if len(controls) == 1 else f" at predicted step {i + 1} of {len(controls)}"
            return None, Failure("uncertified", f"certificate rejected the {tier.name}'s control{where}: {bad.reason}",
                                 c.solver_ms, c.n_binaries, c.n_obstacles, c.milp_box, c.milp_objective, bad)
        boxes = [cert.box for cert in certs]
        obj = objective(p, q, controls, boxes) if c.scored else float("nan")
        total = q.clock.elapsed_ms()
        return GuardResult(status=GuardStatus.OPTIMAL, u=controls[0], box=boxes[0], milp_box=c.milp_box,
                           objective=obj, n_binaries=c.n_binaries, build_ms=self.build_ms, solve_ms=total,
                           overhead_ms=total - c.solver_ms, solver_ms=c.solver_ms, message=c.message,
                           milp_objective=c.milp_objective, n_obstacles=c.n_obstacles, certificate=certs[0],
                           controls=controls, pred_boxes=boxes, tier=tier.name,
                           exact=bool(c.exact and len(controls) == self.horizon), deadline=bool(q.clock.cut or c.cut),
                           gap=c.gap), None

    def _fail(self, q: Query, f) -> GuardResult:
        total = q.clock.elapsed_ms()
        cert = f.certificate
        # no box for a failed step (a rejected box is not certified; it stays in ``certificate``)
        return GuardResult(status=GuardStatus(f.status), milp_box=f.milp_box, n_binaries=f.n_binaries,
                           build_ms=self.build_ms, solve_ms=total, overhead_ms=total - f.solver_ms,
                           solver_ms=f.solver_ms, message=f.message, milp_objective=f.milp_objective,
                           n_obstacles=f.n_obstacles, certificate=cert, deadline=bool(q.clock.cut))
