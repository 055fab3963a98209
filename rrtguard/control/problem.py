"""``GuardProblem``: the data of eq. (mip) that does not change from step to step, built and checked once.

The model f~, the state box X, the control box U, the bounds eps_x and eps_u, the obstacles (boxes of the full
state space), the objective's weights, and the two margins of the soundness argument (``certificate``): the
solver margin m_s (the MILP and every tier solve against X shrunk and the obstacles grown by m_s) and the
certificate's margin (default m_s / 100).  One argument order everywhere (model, X, U, eps_x, eps_u, obstacles,
margins); every tier, the certificate and the invariant set take this object instead of the loose values.
Derived once: the obstacles stacked and grown, X shrunk, both indexed (``obstacles.ObstacleIndex``: a step's
queries cost what the boxes near it cost, not what the map holds), and the interval bounds over X x U (the
paper's pre-bounds, Sec. 3.2, which also size the default margin).  Plain numpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from ..boxes import Box, as_vector, check_eps_x
from ..model import ReluMLP
from ..periodic import stack_copies, widened
from .obstacles import ObstacleIndex

__all__ = ["GuardProblem", "check_model_inputs", "stack_obstacles", "TOL"]

#: primal / dual / integrality feasibility tolerance of every solver (the certificate's margin argument)
TOL = 1e-9


def check_model_inputs(model, state_box, control_box, eps_x, eps_u, where: str) -> tuple[np.ndarray, np.ndarray]:
    """The checks every consumer of (model, X, U, eps_x, eps_u) makes first -- a ReluMLP, two Boxes, the net's
    input and output sizes, eps_x and eps_u as non-negative vectors of the right length -- as (eps_x, eps_u);
    a ValueError starting with ``where`` names the argument."""
    if not isinstance(model, ReluMLP):
        raise ValueError(f"{where}: model must be a ReluMLP, got {type(model).__name__}")
    for name, b in (("state_box", state_box), ("control_box", control_box)):
        if not isinstance(b, Box):
            raise ValueError(f"{where}: {name} must be a Box, got {type(b).__name__}")
    n_x, n_u = state_box.dim, control_box.dim
    model.check_io(n_x, n_u, f"{where}: model")
    return (as_vector(eps_x, f"{where}: eps_x", n_x, nonneg=True),
            as_vector(eps_u, f"{where}: eps_u", n_u, nonneg=True))


def stack_obstacles(obstacles, n_x: int) -> tuple[np.ndarray, np.ndarray]:
    """(lowers, uppers) as (N, n_x) arrays; ValueError on a dimension mismatch."""
    obs = list(obstacles)
    for i, o in enumerate(obs):
        if not isinstance(o, Box):
            raise ValueError(f"obstacles[{i}]: expected a Box, got {type(o).__name__}")
        if o.dim != n_x:
            raise ValueError(f"obstacles[{i}]: has {o.dim} dimensions, the state has {n_x} "
                             f"(obstacles are boxes of the full state space)")
    if not obs:
        return np.zeros((0, n_x)), np.zeros((0, n_x))
    return np.stack([o.lower for o in obs]), np.stack([o.upper for o in obs])


@dataclass(frozen=True, eq=False)
class GuardProblem:
    """Eq. (mip)'s fixed data (module docstring); build it with ``GuardProblem.build``."""

    model: ReluMLP
    state_box: Box
    control_box: Box
    eps_x: np.ndarray
    eps_u: np.ndarray
    obstacles: tuple
    weights: np.ndarray          # per state dimension (eq. mip_objective)
    u_weights: np.ndarray        # per control dimension (``filter``'s l1 distance to the nominal control)
    solver_margin: float
    cert_margin: float
    obs_lo: np.ndarray           # the obstacles as given, stacked (N, n_x): what the certificate checks
    obs_hi: np.ndarray
    og_lo: np.ndarray            # grown by the solver margin: what the tiers avoid
    og_hi: np.ndarray
    xs_lo: np.ndarray            # X shrunk by the solver margin
    xs_hi: np.ndarray
    index: ObstacleIndex         # of the obstacles as given (the certificate)
    grown_index: ObstacleIndex   # of the grown obstacles (prefilter, symbolic LP)
    global_pre: list             # interval pre-bounds over X x U, [(L, H)] per layer (the paper's, Sec. 3.2)
    # the terminal set's complement: boxes only a plan's *last* certified box must miss (X minus a k-step
    # invariant set C, ``invariant``); stacked as given (the certificate) and grown (the last stage's MILP)
    terminal: tuple = ()
    term_lo: np.ndarray | None = None
    term_hi: np.ndarray | None = None
    tg_lo: np.ndarray | None = None
    tg_hi: np.ndarray | None = None
    term_index: ObstacleIndex | None = None
    term_grown_index: ObstacleIndex | None = None
    # a safe polytope every certified box must lie in, (H, h): {x : H x <= h} (a ``PolytopeSet``'s P); the tiers'
    # MILP keeps each box's faces the solver margin inside, the certificate demands its own margin
    faces: tuple | None = None
    # certified boxes of a pass-through net at a set's grid controls (``increments.IncrementTable``): the
    # certificate intersects them in for those controls
    increments: object | None = None
    # state dims that wrap (a heading; ``rrtguard.periodic``): the certificate then cuts a box at the seam and checks
    # its parts against ``wide`` (the tiers still solve inside X as it is, which never crosses the seam)
    periodic: tuple = ()

    @cached_property
    def wide(self) -> GuardProblem:
        """The certificate's problem for the parts of a periodic box: X widened a period either way in the periodic
        dims, the obstacles and terminal boxes repeated a period either way, the same margins and table."""
        X, per = self.state_box, self.periodic
        o_lo, o_hi = stack_copies(self.obs_lo, self.obs_hi, per, X.width)
        t_lo, t_hi = stack_copies(self.term_lo, self.term_hi, per, X.width)
        return GuardProblem.build(self.model, widened(X, per), self.control_box, self.eps_x, self.eps_u,
                                  [Box(a, b) for a, b in zip(o_lo, o_hi, strict=True)], weights=self.weights,
                                  u_weights=self.u_weights, margin=self.solver_margin, cert_margin=self.cert_margin,
                                  terminal=[Box(a, b) for a, b in zip(t_lo, t_hi, strict=True)],
                                  increments=self.increments, where="SafetyGuard: periodic")

    @property
    def n_x(self) -> int:
        return self.state_box.dim

    @property
    def n_u(self) -> int:
        return self.control_box.dim

    @classmethod
    def build(cls, model: ReluMLP, state_box: Box, control_box: Box, eps_x, eps_u, obstacles=(), *, weights=None,
              u_weights=None, margin: float | None = None, cert_margin: float | None = None,
              terminal=(), faces=None, increments=None, periodic=(), where: str = "SafetyGuard") -> GuardProblem:
        """Validate the inputs (a ValueError starting with ``where`` names the argument) and derive the rest."""
        ex, eu = check_model_inputs(model, state_box, control_box, eps_x, eps_u, where)
        check_eps_x(ex, state_box, f"{where}: eps_x")
        n_x, n_u = state_box.dim, control_box.dim
        w = np.ones(n_x) if weights is None else as_vector(weights, f"{where}: weights", n_x, nonneg=True)
        uw = np.ones(n_u) if u_weights is None else as_vector(u_weights, f"{where}: u_weights", n_u, nonneg=True)
        obstacles = tuple(obstacles)
        obs_lo, obs_hi = stack_obstacles(obstacles, n_x)
        zlo = np.concatenate([state_box.lower, control_box.lower])
        zhi = np.concatenate([state_box.upper, control_box.upper])
        glob = model.interval_bounds(zlo, zhi, outward=True)
        m_s = float(margin) if margin is not None else _default_margin(model, zlo, zhi, glob.pre)
        m_c = float(cert_margin) if cert_margin is not None else m_s / 100
        for nm, v in (("margin", m_s), ("cert_margin", m_c)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{where}: {nm} must be finite and >= 0, got {v}")
        xs_lo, xs_hi = state_box.lower + m_s, state_box.upper - m_s
        if np.any(xs_lo > xs_hi):
            raise ValueError(f"{where}: state_box is thinner than twice the solver margin {m_s:g}")
        og_lo, og_hi = obs_lo - m_s, obs_hi + m_s
        terminal = tuple(terminal)
        t_lo, t_hi = stack_obstacles(terminal, n_x)
        if faces is not None:
            H, h = (np.asarray(a, dtype=np.float64) for a in faces)
            if H.ndim != 2 or H.shape[1] != n_x or h.shape != (H.shape[0],) or not (np.isfinite(H).all()
                                                                                   and np.isfinite(h).all()):
                raise ValueError(f"{where}: faces must be (H, h) with H of shape (m, {n_x}) and h of (m,), finite")
            faces = (H, h)
        return cls(model=model, state_box=state_box, control_box=control_box, eps_x=ex, eps_u=eu,
                   obstacles=obstacles, weights=w, u_weights=uw, solver_margin=m_s, cert_margin=m_c, obs_lo=obs_lo,
                   obs_hi=obs_hi, og_lo=og_lo, og_hi=og_hi, xs_lo=xs_lo, xs_hi=xs_hi,
                   index=ObstacleIndex(obs_lo, obs_hi), grown_index=ObstacleIndex(og_lo, og_hi), global_pre=glob.pre,
                   terminal=terminal, term_lo=t_lo, term_hi=t_hi, tg_lo=t_lo - m_s, tg_hi=t_hi + m_s,
                   term_index=ObstacleIndex(t_lo, t_hi), term_grown_index=ObstacleIndex(t_lo - m_s, t_hi + m_s),
                   faces=faces, increments=increments, periodic=_periodic_dims(periodic, n_x, where))

    def with_obstacles(self, extra, where: str = "SafetyGuard") -> GuardProblem:
        """The same problem (same margins) with more obstacles (an invariant set's complement)."""
        return GuardProblem.build(self.model, self.state_box, self.control_box, self.eps_x, self.eps_u,
                                  self.obstacles + tuple(extra), weights=self.weights, u_weights=self.u_weights,
                                  margin=self.solver_margin, cert_margin=self.cert_margin, terminal=self.terminal,
                                  faces=self.faces, increments=self.increments, periodic=self.periodic,
                                  where=where)

    def with_terminal(self, boxes, where: str = "SafetyGuard") -> GuardProblem:
        """The same problem with boxes only a plan's last box must miss (X minus a k-step set C)."""
        return GuardProblem.build(self.model, self.state_box, self.control_box, self.eps_x, self.eps_u,
                                  self.obstacles, weights=self.weights, u_weights=self.u_weights,
                                  margin=self.solver_margin, cert_margin=self.cert_margin,
                                  terminal=self.terminal + tuple(boxes), faces=self.faces, increments=self.increments,
                                  periodic=self.periodic, where=where)

    def with_faces(self, H, h, where: str = "SafetyGuard") -> GuardProblem:
        """The same problem with a safe polytope {x : H x <= h} every certified box must lie in."""
        return GuardProblem.build(self.model, self.state_box, self.control_box, self.eps_x, self.eps_u,
                                  self.obstacles, weights=self.weights, u_weights=self.u_weights,
                                  margin=self.solver_margin, cert_margin=self.cert_margin, terminal=self.terminal,
                                  faces=(H, h), increments=self.increments, periodic=self.periodic,
                                  where=where)

    def with_increments(self, table) -> GuardProblem:
        """The same problem with an ``IncrementTable`` (or None) the certificate uses at its controls (nothing derived
        depends on it but ``wide``, which is built anew on first use)."""
        return replace(self, increments=table)

    def with_periodic(self, dims) -> GuardProblem:
        """The same problem with these state dims wrapping (``periodic``; X's range there is one period)."""
        return replace(self, periodic=_periodic_dims(dims, self.n_x, "SafetyGuard"))

    def with_u_weights(self, u_weights, where: str = "SafetyGuard") -> GuardProblem:
        return GuardProblem.build(self.model, self.state_box, self.control_box, self.eps_x, self.eps_u,
                                  self.obstacles, weights=self.weights, u_weights=u_weights,
                                  margin=self.solver_margin, cert_margin=self.cert_margin, terminal=self.terminal,
                                  faces=self.faces, increments=self.increments, periodic=self.periodic,
                                  where=where)

    def control_input(self, u) -> tuple[np.ndarray, np.ndarray]:
        """[max(U_lo, u - eps_u), min(U_hi, u + eps_u)] (eq. mip_input_u) for controls u (..., n_u), in plain
        float64 (the certificate rounds its own outward)."""
        U = self.control_box
        return np.maximum(U.lower, u - self.eps_u), np.minimum(U.upper, u + self.eps_u)

    def candidates(self, r_lo, r_hi) -> np.ndarray:
        """Indices of the grown obstacles that meet [r_lo, r_hi] (closed)."""
        return self.grown_index.near(r_lo, r_hi)

    def terminal_candidates(self, r_lo, r_hi) -> tuple[np.ndarray, np.ndarray]:
        """The grown terminal boxes that meet [r_lo, r_hi] (closed), as (lowers, uppers): what a plan's last
        stage must miss besides the obstacles."""
        if not self.terminal:
            return self.tg_lo, self.tg_hi
        i = self.term_grown_index.near(r_lo, r_hi)
        return self.tg_lo[i], self.tg_hi[i]


def _periodic_dims(dims, n_x: int, where: str) -> tuple:
    """Distinct state dims in 0..n_x - 1, sorted (a ValueError starting with ``where`` otherwise)."""
    try:
        out = tuple(sorted(int(d) for d in dims))
    except (TypeError, ValueError):
        out = None
    if out is None or any(not 0 <= d < n_x for d in out) or len(set(out)) != len(out):
        raise ValueError(f"{where}: periodic: expected distinct state dimensions in 0..{n_x - 1}, got {dims!r}")
    return out


def _default_margin(model: ReluMLP, zlo, zhi, pre) -> float:
    """m_s = max(1e-6 scale, 10 tau (1 + M_max)(layers + 1) prod max(1, ||W||_inf)) (``certificate``)."""
    scale = max(1.0, float(np.max(np.abs(np.r_[zlo, zhi]))))
    m_max = max(float(np.max(np.abs(np.r_[lo, hi]))) for lo, hi in pre)
    amp = 1.0
    for W, _ in model.layers:
        amp *= max(1.0, float(np.max(np.abs(W).sum(axis=1))))
    return max(1e-6 * scale, 10 * TOL * (1 + max(m_max, scale)) * (len(model.layers) + 1) * amp)
