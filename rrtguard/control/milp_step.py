"""A step's MILP of eq. (mip) at horizon N: the per-step reach, the prefiltered obstacles, the assembled model.

``StepMilp(problem, horizon, encoding, ...)`` is built once per guard and horizon; per step

1. ``stages`` propagates the measured box x all of U (or x a trust region) through the net, stage after stage
   (interval arithmetic, outward rounded): the reachable boxes R_i and their layer bounds, the per-step
   pre-bounds of Sec. 3.2 (``reach``); R_{i+1} from (R_i cap X shrunk) x U;
2. keeps only the obstacles that meet R_i (sound: every certified box lies in R_i, interval propagation being
   monotone in its input box), through the problem's obstacle index;
3. ``step_data`` fills the ``formulation.StepData`` (references clipped into X, u_nom into U: the same optima),
   and ``assemble`` builds the ``MilpData`` (through the per-layout cache for the compact layout).

The MILP tiers (full MILP, trust region) and the phase LP read these; no solver is imported here.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .formulation import MilpSpec, StageData, StepData, assemble
from .layout_cache import LayoutCache
from .problem import GuardProblem
from .reach import Reach

__all__ = ["StepMilp", "MAX_LAYOUTS"]

MAX_LAYOUTS = 256   # compact layouts kept per guard (``layout_cache``)
_NO_CAND = np.zeros(0, dtype=np.int64)


class StepMilp:
    """Eq. (mip) for one problem at one horizon (module docstring).  ``compact``: stable neurons substituted out
    per step (a fresh model each step: highspy, bnb, SCIP); else one fixed layout with ``n_slots`` obstacle slots
    per stage (cvxpy's parameters)."""

    def __init__(self, problem: GuardProblem, horizon: int, encoding: str, *, compact: bool, n_slots: int | None,
                 u_splits: int, prefilter: bool):
        self.problem, self.horizon, self.encoding, self.compact = problem, int(horizon), encoding, compact
        self.reach = Reach(problem, cells=encoding != "paper", u_splits=u_splits, prefilter=prefilter)
        n_obs = problem.og_lo.shape[0]
        self.n_slots = n_obs if not prefilter else (min(n_obs, 8) if n_slots is None else int(n_slots))
        U = problem.control_box
        self.spec = MilpSpec(problem.model, U.lower, U.upper, problem.eps_x, problem.eps_u, problem.weights, encoding,
                             compact=compact, fixed_pre=problem.global_pre[:-1] if encoding == "paper" else None,
                             horizon=self.horizon,
                             faces=None if problem.faces is None else (problem.faces[0],
                                                                       problem.faces[1] - problem.solver_margin))
        self.filter_spec = dataclasses.replace(self.spec, u_weights=problem.u_weights)
        self.layouts = LayoutCache(MAX_LAYOUTS)

    def spec_for(self, filtering: bool) -> MilpSpec:
        return self.filter_spec if filtering else self.spec

    def stage_data(self, x_ref, cand, n_slots, pre, r_lo, r_hi, extra=None) -> StageData:
        """One predicted box's numbers: pre-bounds, the box it must stay in, ``n_slots`` obstacle slots holding
        the candidate obstacles ``cand`` and then the boxes ``extra`` (lowers, uppers: the last stage's terminal
        boxes), the rest inactive."""
        p = self.problem
        if self.encoding == "paper":
            big_lo, big_hi = p.xs_lo, p.xs_hi
        else:
            big_lo, big_hi = np.maximum(p.xs_lo, r_lo), np.minimum(p.xs_hi, r_hi)
        K = n_slots
        obs_lo = np.tile(big_lo, (K, 1))
        obs_hi = np.tile(big_hi, (K, 1))
        active = np.zeros(K, bool)
        k = cand.size
        obs_lo[:k] = p.og_lo[cand]
        obs_hi[:k] = p.og_hi[cand]
        if extra is not None and extra[0].shape[0]:
            e = extra[0].shape[0]
            obs_lo[k:k + e], obs_hi[k:k + e] = extra
            k += e
        active[:k] = True
        return StageData(x_ref=x_ref, pre=pre, big_lo=big_lo, big_hi=big_hi, obs_lo=obs_lo,
                         obs_hi=obs_hi, active=active, can_lo=obs_lo >= big_lo, can_hi=obs_hi <= big_hi)

    def stages(self, a0x, b0x, u_in=None, check=None):
        """Per stage i: (pre-bounds, R_i, candidate obstacles), R_{i+1} from (R_i cap X shrunk) x U (or x the
        stage's trust region ``u_in``); or an error message when every reachable box of some stage leaves X.
        ``check``: called before each stage (the deadline's ``Clock.check``)."""
        p = self.problem
        out = []
        lo, hi = a0x, b0x
        for i in range(self.horizon):
            if check is not None:
                check()
            pre, r_lo, r_hi = self.reach.bounds(lo, hi, None if u_in is None else (u_in[0][i], u_in[1][i]))
            lo, hi = np.maximum(p.xs_lo, r_lo), np.minimum(p.xs_hi, r_hi)
            # paper: the MILP proves the last stage infeasible itself; an empty box cannot be propagated
            if np.any(lo > hi) and (self.encoding != "paper" or i < self.horizon - 1):
                return None, ("every reachable next-state box leaves X" if i == 0 else
                              f"every reachable box of predicted step {i + 1} leaves X")
            out.append((pre, r_lo, r_hi, self.reach.candidates(r_lo, r_hi)))
        return out, ""

    def step_data(self, a0x, b0x, x_refs, u_nom, u_in=None, n_slots=None, check=None):
        """(the step's data; the number of obstacles in the MILP; "") or (None, 0, why every control is
        infeasible).  ``n_slots``: None for exactly the candidates per stage (a fresh model each step: no empty
        slots), or a callable (the largest number of candidates of a stage) -> the fixed number of slots of a fixed
        layout (which may grow it)."""
        stages, msg = self.stages(a0x, b0x, u_in, check)
        if stages is None:
            return None, 0, msg
        p = self.problem
        # a k-step invariant set: its complement binds only the last predicted box (a terminal constraint)
        extra = [None] * len(stages)
        if p.terminal:
            extra[-1] = p.terminal_candidates(stages[-1][1], stages[-1][2])
        size = [s[3].size + (0 if e is None else e[0].shape[0]) for s, e in zip(stages, extra, strict=True)]
        slots = None if n_slots is None else n_slots(max(size))
        # the MILP sees the references clipped into X and u_nom clipped into U: every feasible box lies in X,
        # and for [l, h] inside X and r >= x_hi, max(|l - r|, |h - r|) = (r - x_hi) + max(|l - x_hi|, |h - x_hi|)
        # (likewise |u - n| = (n - u_hi) + |u - u_hi| for u in U, n >= u_hi): a constant plus the distance to the
        # clipped point, so the optimal controls are the same and a reference of 1e20 puts no 1e20 into the MILP
        x_refs = p.state_box.clip_point(x_refs)
        u_nom = None if u_nom is None else p.control_box.clip_point(u_nom)
        data = [self.stage_data(x_refs[i], cand, size[i] if slots is None else slots, pre, r_lo, r_hi, extra[i])
                for i, (pre, r_lo, r_hi, cand) in enumerate(stages)]
        n_obs = stages[0][3].size if self.horizon == 1 else np.unique(np.concatenate([s[3] for s in stages])).size
        return StepData(a0x=a0x, b0x=b0x, stages=data, u_nom=u_nom), int(n_obs), ""

    def assemble(self, step: StepData, filtering: bool, check=None):
        """``formulation.assemble``, through the per-layout cache for the compact layout (``layout_cache``);
        ``check``: the deadline's ``Clock.check``, between its pieces."""
        return self.layouts.assemble(self.spec_for(filtering), step, check)

    def template(self, n_slots: int, filtering: bool):
        """A ``MilpData`` of the fixed layout with ``n_slots`` obstacle slots per stage (any consistent step:
        the layout does not depend on the numbers), for a ``fixed_layout`` backend."""
        p = self.problem
        c = p.state_box.center
        pre, r_lo, r_hi = self.reach.bounds(c, c)
        stage = self.stage_data(c, _NO_CAND, n_slots, pre, r_lo, r_hi)
        tmpl = StepData(a0x=c, b0x=c, stages=[stage] * self.horizon, u_nom=p.control_box.center)
        return assemble(self.spec_for(filtering), tmpl)
