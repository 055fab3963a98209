"""A Gymnasium wrapper that passes every action through the certified safety filter.

``SafetyFilterWrapper(env, guard, eps_y)`` replaces each action u_nominal of the wrapped policy by
``guard.filter(y, eps_y, u_nominal)``: the certified control closest to u_nominal whose next-state box
(the paper's eq. (mip) constraints with the certificate; with ``SafetyGuard(..., horizon=N)`` every
predicted box B_1..B_N) stays inside X and off every obstacle for all bounded errors.  ``y`` is the
measured state, ``state_of(obs)`` (default: the observation itself).  Needs ``gymnasium`` (the
``rrtguard[gym]`` extra); this is the only module that imports it.

``info["rrtguard"]`` after each step: ``status`` (the guard's), ``u_nominal``, ``u_safe`` (the applied
action), ``intervened`` (u_safe differs from u_nominal, or no certified control existed), ``box_lower`` /
``box_upper`` (the certified box, None when there is none), ``ms`` (filter wall time), ``fallback``
(True when ``on_infeasible`` supplied the action), ``source`` (``"guard"``, ``"nominal"`` or ``"callable"``:
who chose the applied action), ``clipped`` (the "nominal" fallback clipped u_nominal into the action space),
``in_action_space`` (False only when a user callable returned an action outside it: applied as given),
``controls`` (the certified plan u_k..u_{k+N-1} whose first entry is applied, None when there is none),
``tier`` (the guard's rung that answered, ``control.ladder``; "" when none did), ``tail`` (True when that plan
is the shifted tail of the last one), ``exact`` (the control is eq. (mip)'s proven optimum) and ``deadline``
(the step's deadline cut the guard's ladder), ``breach`` (the measurement missed the box certified for this
state: the true system left the model's bounds eps_x, eps_y or eps_u, assumption A1-A3 of the certificate; the
wrapper counts them in ``breaches``; with ``use_prior`` such a step has no certified control and goes to
``on_infeasible``), ``a2_broken`` (the guard keeps to an invariant set C and this step's eps_y is wider than C's
eps_y in some dimension, ``InvariantSet.breaks_a2``: the theorem's assumption A2 is not given, so C's promise of a
certified control at every step does not cover it; counted in ``a2_broken_steps``, always False without C).

Hints: the remaining controls of the last applied plan are handed to ``guard.filter`` as its hint, so the
guard's ladder searches the trust region around them first (when the guard has one) and, with a horizon N > 1,
re-certifies them from this measurement cut by the last certified box when nothing else is certified (its
shifted-tail rung) -- certified continuations for N - 1 steps after any solved step.  ``deadline``: seconds per
step for the guard (default the guard's own).

The applied action is always inside the environment's action space, except when a user callable
``on_infeasible`` returns one outside it (then ``in_action_space`` is False): a certified control lies in the
guard's U, which must lie inside the action space (checked at construction), and the "nominal" fallback clips
u_nominal into the action space.  A huge finite u_nominal is clipped into U by ``guard.filter`` first; a
non-finite one is a ValueError.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from .control.tiers.fallback import TAIL
from .measurement import MeasuredSet

__all__ = ["SafetyFilterWrapper", "InfeasibleAction"]


class InfeasibleAction(RuntimeError):
    """The guard found no certified control for this step (``on_infeasible="raise"``); ``result`` holds the
    guard's ``GuardResult``, ``u_nominal`` the policy's action."""

    def __init__(self, message: str, result=None, u_nominal=None):
        super().__init__(message)
        self.result, self.u_nominal = result, u_nominal


def _real(value, name: str, n: int | None = None, nonneg: bool = False) -> np.ndarray:
    """``value`` as n finite real numbers (``boxes.as_vector``), refusing what a cast would silently change: complex
    numbers (the imaginary part dropped), text ("0.5" read as 0.5), booleans and other objects.  ValueError
    naming ``name``."""
    from .boxes import as_vector

    try:
        kind = np.asarray(value).dtype.kind
    except (TypeError, ValueError):
        kind = "O"
    if kind not in "iuf":
        what = {"c": "complex numbers", "b": "booleans", "U": "text", "S": "bytes"}.get(kind, "objects")
        raise ValueError(f"{name}: holds {what} ({value!r:.60}); expected real numbers")
    return as_vector(value, name, n, nonneg=nonneg)


class SafetyFilterWrapper(gym.Wrapper):
    """Filter every action of ``env`` through ``guard.filter(y, eps_y, u_nominal)`` (see the module docstring).

    eps_y: the measurement bound, a vector (n_x,) or a callable obs -> vector.
    state_of: obs -> the measured state y (n_x,); default the observation.
    on_infeasible: what to do when no certified control exists: ``"raise"`` (``InfeasibleAction``),
    ``"nominal"`` (apply u_nominal unfiltered, flagged in info: the guard's guarantee is lost for that
    step) or a callable (obs, u_nominal, result) -> action.
    atol: u_safe counts as an intervention when it differs from u_nominal by more than this (l_inf).
    use_prior: intersect the measured box [y - eps_y, y + eps_y] with the last certified box, which also holds
    the true state (``guard.filter(..., prior=box)``, ``rrtguard.measurement.MeasuredSet``); without it a
    policy that pushes toward an obstacle rides the certified box's edge, and the next measurement, up to
    2 eps_y beyond it, can leave no certified control.  An empty intersection (a bound was violated) is no
    certified control ("infeasible", then ``on_infeasible``), never a silent fall-back to the measurement.
    """

    def __init__(self, env: gym.Env, guard, eps_y, state_of: Callable[[Any], np.ndarray] | None = None,
                 on_infeasible="raise", atol: float = 1e-7, use_prior: bool = True, deadline: float | None = None):
        super().__init__(env)
        if not hasattr(guard, "filter"):
            raise ValueError(f"SafetyFilterWrapper: guard must have a filter(y, eps_y, u_nominal) method "
                             f"(rrtguard SafetyGuard), got {type(guard).__name__}")
        if not (on_infeasible in ("raise", "nominal") or callable(on_infeasible)):
            raise ValueError(f"SafetyFilterWrapper: on_infeasible must be 'raise', 'nominal' or a callable "
                             f"(obs, u_nominal, result) -> action, got {on_infeasible!r}")
        if state_of is not None and not callable(state_of):
            raise ValueError("SafetyFilterWrapper: state_of must be a callable obs -> state")
        X = getattr(guard, "state_box", None)
        self._n_x = None if X is None else X.dim
        if not callable(eps_y):
            eps_y = _real(eps_y, "SafetyFilterWrapper: eps_y", self._n_x, nonneg=True)
        if isinstance(atol, bool) or not isinstance(atol, (int, float, np.integer, np.floating)) or \
                not (np.isfinite(atol) and atol >= 0):
            raise ValueError(f"SafetyFilterWrapper: atol must be a finite number >= 0, got {atol!r}")
        space = env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise ValueError(f"SafetyFilterWrapper: the environment's action space must be a gymnasium.spaces.Box "
                             f"(continuous actions), got {type(space).__name__}")
        self._a_lo, self._a_hi = (np.asarray(space.low, dtype=np.float64).reshape(-1),
                                  np.asarray(space.high, dtype=np.float64).reshape(-1))
        U = getattr(guard, "control_box", None)
        if U is not None and (U.dim != self._a_lo.size or np.any(U.lower < self._a_lo) or np.any(U.upper > self._a_hi)):
            raise ValueError(f"SafetyFilterWrapper: the guard's control box {U} must lie inside the environment's "
                             f"action space [{self._a_lo.tolist()}, {self._a_hi.tolist()}]")
        self.guard, self.eps_y, self.on_infeasible, self.atol = guard, eps_y, on_infeasible, float(atol)
        self.state_of = state_of or (lambda obs: obs)
        self._obs = None
        self.use_prior, self._prior = bool(use_prior), None
        if deadline is not None and (isinstance(deadline, bool) or not isinstance(deadline, (int, float))
                                     or not 0 < deadline < np.inf):
            raise ValueError(f"SafetyFilterWrapper: deadline must be a positive number of seconds, got {deadline!r}")
        self.deadline = deadline
        self._tail = None   # the remaining controls of the last applied plan (the shifted-tail fallback)
        self.breaches = 0   # measurements that missed the box certified for them (``info["rrtguard"]["breach"]``)
        self.a2_broken_steps = 0   # steps whose eps_y exceeded the guard's invariant set's (``["a2_broken"]``)

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self._obs, self._prior, self._tail = obs, None, None
        return obs, info

    def _eps(self, obs) -> np.ndarray:
        if not callable(self.eps_y):
            return self.eps_y
        return _real(self.eps_y(obs), "SafetyFilterWrapper: eps_y(obs)", self._n_x, nonneg=True)

    def filter(self, u_nominal) -> tuple[np.ndarray, dict]:
        """(the action to apply, the info record) for the current observation."""
        if self._obs is None:
            raise gym.error.ResetNeeded("SafetyFilterWrapper: call reset() before step()")
        obs = self._obs
        X = getattr(self.guard, "state_box", None)
        u_nom = _real(u_nominal, "SafetyFilterWrapper: u_nominal", self._a_lo.size)
        t0 = time.perf_counter()
        y = _real(self.state_of(obs), "SafetyFilterWrapper: state_of(obs), the measured state", self._n_x)
        ey = self._eps(obs)
        kw = {"prior": self._prior} if self._prior is not None else {}
        if self._tail is not None and len(self._tail):
            kw["hint"] = self._tail
        if self.deadline is not None:
            kw["deadline"] = self.deadline
        per = getattr(getattr(self.guard, "problem", None), "periodic", ())   # the dims the guard wraps (its set's)
        breach = (self._prior is not None and X is not None
                  and MeasuredSet(y, ey, X, self._prior, periodic=per).missed_prior)
        self.breaches += int(breach)
        C = getattr(self.guard, "invariant", None)
        a2_broken = C is not None and C.breaks_a2(ey)
        self.a2_broken_steps += int(a2_broken)
        res = self.guard.filter(y, ey, u_nom, **kw)
        tier = str(getattr(res, "tier", ""))
        tail = bool(res.ok and tier == TAIL)
        ms = (time.perf_counter() - t0) * 1e3
        fallback, clipped = not res.ok, False
        if res.ok:
            u, source = np.asarray(res.u, dtype=np.float64), "guard"
        elif self.on_infeasible == "raise":
            raise InfeasibleAction(f"rrtguard: no certified control ({res.status}: {res.message})", res, u_nom)
        elif self.on_infeasible == "nominal":
            u, source = np.clip(u_nom, self._a_lo, self._a_hi), "nominal"
            clipped = bool(np.any(u != u_nom))
        else:
            u, source = np.asarray(self.on_infeasible(obs, u_nom, res), dtype=np.float64), "callable"
        box = res.box
        self._prior = box if (self.use_prior and not fallback) else None
        inside = bool(u.shape == self._a_lo.shape and np.all(u >= self._a_lo) and np.all(u <= self._a_hi))
        plan = getattr(res, "controls", None) if res.ok else None
        self._tail = None if plan is None else np.asarray(plan)[1:]
        info = {"status": str(res.status), "u_nominal": u_nom, "u_safe": u, "fallback": fallback, "source": source,
                "clipped": clipped, "in_action_space": inside,
                "intervened": bool(fallback or np.max(np.abs(u - u_nom), initial=0.0) > self.atol),
                "box_lower": None if box is None else box.lower, "box_upper": None if box is None else box.upper,
                "ms": ms, "controls": None if plan is None else np.asarray(plan), "tail": tail, "tier": tier,
                "exact": bool(getattr(res, "exact", False)), "deadline": bool(getattr(res, "deadline", False)),
                "breach": bool(breach), "a2_broken": bool(a2_broken)}
        return u, info

    def step(self, action):
        u, rec = self.filter(action)
        obs, reward, terminated, truncated, info = self.env.step(u)
        self._obs = obs
        info = dict(info)
        info["rrtguard"] = rec
        return obs, reward, terminated, truncated, info
