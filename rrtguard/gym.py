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
(True when ``on_infeasible`` supplied the action), ``controls`` (the certified plan u_k..u_{k+N-1} whose first
entry is applied, None when there is none) and ``tail`` (True when that plan is the shifted tail of the last
one).  Shifted tail: with a horizon N > 1, when the MILP finds no certified control the remaining controls of
the last applied plan are re-certified from this measurement cut by the last certified box
(``SafetyGuard.recertify``, as the closed loop does) and applied when they pass -- certified continuations
for N - 1 steps after any solved step.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["SafetyFilterWrapper", "InfeasibleAction"]


class InfeasibleAction(RuntimeError):
    """The guard found no certified control for this step (``on_infeasible="raise"``); ``result`` holds the
    guard's ``GuardResult``, ``u_nominal`` the policy's action."""

    def __init__(self, message: str, result=None, u_nominal=None):
        super().__init__(message)
        self.result, self.u_nominal = result, u_nominal


class SafetyFilterWrapper(gym.Wrapper):
    """Filter every action of ``env`` through ``guard.filter(y, eps_y, u_nominal)`` (see the module docstring).

    eps_y: the measurement bound, a vector (n_x,) or a callable obs -> vector.
    state_of: obs -> the measured state y (n_x,); default the observation.
    on_infeasible: what to do when no certified control exists: ``"raise"`` (``InfeasibleAction``),
    ``"nominal"`` (apply u_nominal unfiltered, flagged in info: the guard's guarantee is lost for that
    step) or a callable (obs, u_nominal, result) -> action.
    atol: u_safe counts as an intervention when it differs from u_nominal by more than this (l_inf).
    use_prior: intersect the measured box [y - eps_y, y + eps_y] with the last certified box, which also holds
    the true state (as the closed loop's localizer does with its prior); without it a policy that pushes
    toward an obstacle rides the certified box's edge, and the next measurement, up to 2 eps_y beyond it,
    can leave no certified control.  An empty intersection (a bound was violated) falls back to the measurement.
    """

    def __init__(self, env: gym.Env, guard, eps_y, state_of: Callable[[Any], np.ndarray] | None = None,
                 on_infeasible="raise", atol: float = 1e-7, use_prior: bool = True):
        super().__init__(env)
        if not hasattr(guard, "filter"):
            raise ValueError(f"SafetyFilterWrapper: guard must have a filter(y, eps_y, u_nominal) method "
                             f"(rrtguard SafetyGuard), got {type(guard).__name__}")
        if not (on_infeasible in ("raise", "nominal") or callable(on_infeasible)):
            raise ValueError(f"SafetyFilterWrapper: on_infeasible must be 'raise', 'nominal' or a callable "
                             f"(obs, u_nominal, result) -> action, got {on_infeasible!r}")
        if state_of is not None and not callable(state_of):
            raise ValueError("SafetyFilterWrapper: state_of must be a callable obs -> state")
        self.guard, self.eps_y, self.on_infeasible, self.atol = guard, eps_y, on_infeasible, float(atol)
        self.state_of = state_of or (lambda obs: obs)
        self._obs = None
        self.use_prior, self._prior = bool(use_prior), None
        self._tail = None   # the remaining controls of the last applied plan (the shifted-tail fallback)

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self._obs, self._prior, self._tail = obs, None, None
        return obs, info

    def _eps(self, obs) -> np.ndarray:
        return np.asarray(self.eps_y(obs) if callable(self.eps_y) else self.eps_y, dtype=np.float64)

    def _measurement(self, obs) -> tuple[np.ndarray, np.ndarray]:
        """(y, eps_y), narrowed to the last certified box when ``use_prior``."""
        y, ey = np.asarray(self.state_of(obs), dtype=np.float64), self._eps(obs)
        if self._prior is None:
            return y, ey
        lo, hi = np.maximum(y - ey, self._prior.lower), np.minimum(y + ey, self._prior.upper)
        if np.any(lo > hi):
            return y, ey
        c = (lo + hi) / 2
        return c, np.nextafter((hi - lo) / 2, np.inf) + 2 * np.spacing(np.abs(c))   # room for c's rounding

    def filter(self, u_nominal) -> tuple[np.ndarray, dict]:
        """(the action to apply, the info record) for the current observation."""
        if self._obs is None:
            raise gym.error.ResetNeeded("SafetyFilterWrapper: call reset() before step()")
        obs = self._obs
        u_nom = np.asarray(u_nominal, dtype=np.float64).reshape(-1)
        t0 = time.perf_counter()
        y, ey = self._measurement(obs)
        res = self.guard.filter(y, ey, u_nom)
        tail = False
        if (not res.ok and str(res.status) in ("infeasible", "uncertified") and self._tail is not None
                and len(self._tail) and hasattr(self.guard, "recertify")):
            kept = self.guard.recertify(np.asarray(self.state_of(obs), dtype=np.float64), self._eps(obs),
                                        self._tail, self._prior)
            res, tail = (kept, True) if kept.ok else (res, False)
        ms = (time.perf_counter() - t0) * 1e3
        fallback = not res.ok
        if res.ok:
            u = np.asarray(res.u, dtype=np.float64)
        elif self.on_infeasible == "raise":
            raise InfeasibleAction(f"rrtguard: no certified control ({res.status}: {res.message})", res, u_nom)
        elif self.on_infeasible == "nominal":
            u = u_nom
        else:
            u = np.asarray(self.on_infeasible(obs, u_nom, res), dtype=np.float64)
        box = res.box
        self._prior = box if (self.use_prior and not fallback) else None
        plan = getattr(res, "controls", None) if res.ok else None
        self._tail = None if plan is None else np.asarray(plan)[1:]
        info = {"status": str(res.status), "u_nominal": u_nom, "u_safe": u, "fallback": fallback,
                "intervened": bool(fallback or np.max(np.abs(u - u_nom), initial=0.0) > self.atol),
                "box_lower": None if box is None else box.lower, "box_upper": None if box is None else box.upper,
                "ms": ms, "controls": None if plan is None else np.asarray(plan), "tail": tail}
        return u, info

    def step(self, action):
        u, rec = self.filter(action)
        obs, reward, terminated, truncated, info = self.env.step(u)
        self._obs = obs
        info = dict(info)
        info["rrtguard"] = rec
        return obs, reward, terminated, truncated, info
