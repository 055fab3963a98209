"""The safety guard: per step, the horizon-one MILP of the paper's eq. (mip), then the certificate.

``SafetyGuard(model, state_box, control_box, eps_x, eps_u, obstacles, encoding, weights)`` is built once;
``guard.solve(y, eps_y, x_ref)`` returns a ``GuardResult``.  Per step the guard

1. forms the measured state box [max(x_lo, y - eps_y), min(x_hi, y + eps_y)] (eq. mip_input_x),
2. propagates it x all of U through the net (interval arithmetic, outward rounded): the reachable box R
   of every admissible control; its layer bounds are the per-step pre-bounds (Sec. 3.2),
3. keeps only obstacles that meet R (sound: every certified box lies in R, as interval propagation is
   monotone in its input box), found through an STRtree on their (x, y) projections for large maps,
4. assembles the MILP (``formulation.assemble``; X shrunk and obstacles grown by the solver margin;
   for highspy with stable neurons substituted out) and solves it with HiGHS (directly through highspy,
   or through cvxpy Parameters on a fixed layout built once),
5. certifies the returned u~ (clipped into U) independently against all obstacles
   (``certificate.certify``); only a passing control is returned with status "optimal".
"""
from __future__ import annotations

import math
import time
import traceback
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from ..boxes import Box, as_vector
from ..model import ReluMLP
from .certificate import Certificate, certify_arrays, stack_obstacles
from .formulation import ENCODINGS, MilpSpec, StageData, StepData, assemble
from .layout_cache import LayoutCache

__all__ = ["SafetyGuard", "GuardResult", "GuardStatus", "BACKENDS"]

BACKENDS = ("highs", "cvxpy")
_TOL = 1e-9          # HiGHS primal/MIP feasibility and integrality tolerance
_STRTREE_MIN = 64    # below this many obstacles a vectorised scan beats the tree
_MAX_LAYOUTS = 256   # compact layouts kept per guard (``layout_cache``)


class GuardStatus(StrEnum):
    """The outcome of one guard step (a ``str, Enum``: ``status == "optimal"``, f-strings and JSON keep working)."""

    OPTIMAL = "optimal"          # a certified control
    INFEASIBLE = "infeasible"    # no admissible control keeps the box in X and off every obstacle
    UNCERTIFIED = "uncertified"  # the MILP's control failed the independent certificate
    ERROR = "error"              # solver or modelling trouble (time limit, exception); see the message


@dataclass(frozen=True, kw_only=True)
class GuardResult:
    """One guard step's result (immutable; build by keyword)."""

    status: GuardStatus
    u: np.ndarray | None = None          # the certified control u~ (None unless optimal)
    box: Box | None = None               # certified next-state box, recomputed by the certificate
    milp_box: Box | None = None          # the box the MILP reports
    objective: float = float("nan")      # weighted worst-case l1 distance of ``box`` to x_ref (eq. mip_objective)
    n_binaries: int = 0                  # binaries HiGHS could branch on this step
    build_ms: float = 0.0                # one-off build time of the guard
    solve_ms: float = 0.0                # wall time of this solve call
    overhead_ms: float = 0.0             # everything but HiGHS: bounds, prefilter, modelling, certificate
    solver_ms: float = 0.0               # HiGHS
    message: str = ""
    milp_objective: float = float("nan")
    n_obstacles: int = 0                 # obstacles given to the MILP after the prefilter
    certificate: Certificate | None = None

    @property
    def ok(self) -> bool:
        """A certified control is available (status OPTIMAL)."""
        return self.status is GuardStatus.OPTIMAL


def _where(exc: BaseException) -> str:
    """``Type: message (at file:line in function)`` of the innermost frame of an exception."""
    tb = traceback.extract_tb(exc.__traceback__)
    at = f" (at {tb[-1].filename}:{tb[-1].lineno} in {tb[-1].name})" if tb else ""
    return f"{type(exc).__name__}: {exc}{at}"


class SafetyGuard:
    """Certified one-step safety guard for a ReLU model x+ ~ f~(x, u) (eq. mip + certificate).

    encoding: ``fast`` (default), ``tight`` or ``paper`` (see ``formulation``); backend: ``highs``
    (highspy directly, default) or ``cvxpy`` (a DPP problem built once, HiGHS underneath).
    margin: the solver margin (X shrunk, obstacles grown in the MILP); default from the tolerance
    argument in ``certificate``; cert_margin: the separation the certificate demands (default margin/100).
    time_limit: seconds per HiGHS call (None: no limit); a timeout gives status "error".
    u_splits: cells per control dimension for the per-step pre-bounds of deeper nets (see ``_reachable``).
    """

    def __init__(self, model: ReluMLP, state_box: Box, control_box: Box, eps_x, eps_u, obstacles=(),
                 encoding: str = "fast", weights=None, *, backend: str = "highs", time_limit: float | None = None,
                 margin: float | None = None, cert_margin: float | None = None, prefilter: bool = True,
                 n_slots: int | None = None, u_splits: int = 8):
        t0 = time.perf_counter()
        if not isinstance(model, ReluMLP):
            raise ValueError(f"SafetyGuard: model must be a ReluMLP, got {type(model).__name__}")
        for name, b in (("state_box", state_box), ("control_box", control_box)):
            if not isinstance(b, Box):
                raise ValueError(f"SafetyGuard: {name} must be a Box, got {type(b).__name__}")
        n_x, n_u = state_box.dim, control_box.dim
        model.check_io(n_x, n_u, "SafetyGuard: model")
        if encoding not in ENCODINGS:
            raise ValueError(f"SafetyGuard: encoding must be one of {ENCODINGS}, got {encoding!r}")
        if backend not in BACKENDS:
            raise ValueError(f"SafetyGuard: backend must be one of {BACKENDS}, got {backend!r}")
        if time_limit is not None and not (isinstance(time_limit, (int, float)) and time_limit > 0):
            raise ValueError(f"SafetyGuard: time_limit must be a positive number of seconds, got {time_limit!r}")
        self.model, self.state_box, self.control_box = model, state_box, control_box
        self.n_x, self.n_u = n_x, n_u
        self.eps_x = as_vector(eps_x, "SafetyGuard: eps_x", n_x, nonneg=True)
        self.eps_u = as_vector(eps_u, "SafetyGuard: eps_u", n_u, nonneg=True)
        self.weights = (np.ones(n_x) if weights is None else
                        as_vector(weights, "SafetyGuard: weights", n_x, nonneg=True))
        self.obstacles = list(obstacles)
        self.obs_lo, self.obs_hi = stack_obstacles(self.obstacles, n_x)
        self.encoding, self.backend_name, self.time_limit, self.prefilter = encoding, backend, time_limit, prefilter

        # pre-bounds over X x U (the paper's, Sec. 3.2), outward rounded
        self._zlo = np.concatenate([state_box.lower, control_box.lower])
        self._zhi = np.concatenate([state_box.upper, control_box.upper])
        glob = model.interval_bounds(self._zlo, self._zhi, outward=True)
        self._global_pre = glob.pre[:-1]
        self.solver_margin = float(margin) if margin is not None else self._default_margin(glob)
        self.cert_margin = float(cert_margin) if cert_margin is not None else self.solver_margin / 100
        for nm, v in (("margin", self.solver_margin), ("cert_margin", self.cert_margin)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"SafetyGuard: {nm} must be finite and >= 0, got {v}")
        self._xs_lo = state_box.lower + self.solver_margin
        self._xs_hi = state_box.upper - self.solver_margin
        if np.any(self._xs_lo > self._xs_hi):
            raise ValueError(f"SafetyGuard: state_box is thinner than twice the solver margin {self.solver_margin:g}")
        self._og_lo = self.obs_lo - self.solver_margin
        self._og_hi = self.obs_hi + self.solver_margin
        if not (isinstance(u_splits, int) and u_splits >= 1):
            raise ValueError(f"SafetyGuard: u_splits must be a positive integer, got {u_splits!r}")
        self._cells = self._make_cells(u_splits) if n_u <= 3 else None
        self._tree = None
        if prefilter and len(self.obstacles) >= _STRTREE_MIN and n_x >= 2:
            import shapely

            self._tree = shapely.STRtree(shapely.box(self._og_lo[:, 0], self._og_lo[:, 1],
                                                     self._og_hi[:, 0], self._og_hi[:, 1]))
        n_obs = len(self.obstacles)
        self.n_slots = n_obs if not prefilter else (min(n_obs, 8) if n_slots is None else int(n_slots))
        # highspy takes a fresh model each step, so it may drop stable neurons; cvxpy needs a fixed layout
        self._spec = MilpSpec(model, control_box.lower, control_box.upper, self.eps_x, self.eps_u, self.weights,
                              encoding, compact=backend == "highs",
                              fixed_pre=self._global_pre if encoding == "paper" else None)
        self._layouts = LayoutCache(_MAX_LAYOUTS)
        self._backend = None
        self._make_backend(self.n_slots)
        self.build_ms = (time.perf_counter() - t0) * 1e3

    # -- set-up ---------------------------------------------------------------------------------
    def _default_margin(self, glob) -> float:
        """m_s = max(1e-6 scale, 10 tau (1 + M_max)(layers + 1) prod max(1, ||W||_inf)) (see certificate)."""
        scale = max(1.0, float(np.max(np.abs(np.r_[self._zlo, self._zhi]))))
        m_max = max(float(np.max(np.abs(np.r_[lo, hi]))) for lo, hi in glob.pre)
        amp = 1.0
        for W, _ in self.model.layers:
            amp *= max(1.0, float(np.max(np.abs(W).sum(axis=1))))
        return max(1e-6 * scale, 10 * _TOL * (1 + max(m_max, scale)) * (len(self.model.layers) + 1) * amp)

    def _make_backend(self, n_slots: int) -> None:
        """The solver backend; for cvxpy a DPP problem on the fixed layout with ``n_slots`` obstacle slots."""
        self.n_slots = n_slots
        if self.backend_name == "highs":
            from .highs_backend import HighsBackend

            if self._backend is None:
                self._backend = HighsBackend(self.time_limit, _TOL)
        else:
            from .cvxpy_backend import CvxpyBackend

            # the layout does not depend on the numbers: any consistent step builds the template
            c = self.state_box.center
            tmpl = self._step_data(c, c, c, np.zeros(0, dtype=np.int64), n_slots)
            self._backend = CvxpyBackend(assemble(self._spec, tmpl), self.time_limit, _TOL)

    # -- per step -------------------------------------------------------------------------------
    def _reachable(self, a0x, b0x):
        """Per-step pre-bounds and the reachable box R over [measured box] x U (outward rounded).

        With two or more hidden layers U is also cut into a grid of cells, each grown by 2 eps_u so that every
        admissible control box (width <= 2 eps_u, inside U) lies inside one grown cell; interval propagation
        is monotone, so the union of the cells' bounds is valid for every control box, and much tighter
        than one propagation over all of U in the deeper layers (fewer unstable neurons, smaller big-M).
        The intersection with the plain bounds is then valid as well.
        """
        U = self.control_box
        lb = self.model.interval_bounds(np.concatenate([a0x, U.lower]), np.concatenate([b0x, U.upper]), outward=True)
        pre = lb.pre
        if self._cells is not None and self.encoding != "paper":
            c_lo, c_hi = self._cells
            k = c_lo.shape[0]
            cb = self.model.interval_bounds(np.hstack([np.tile(a0x, (k, 1)), c_lo]),
                                            np.hstack([np.tile(b0x, (k, 1)), c_hi]), outward=True)
            pre = [(np.maximum(lo, cl.min(axis=0)), np.minimum(hi, ch.max(axis=0)))
                   for (lo, hi), (cl, ch) in zip(pre, cb.pre, strict=True)]
        lo, hi = pre[-1]
        return pre[:-1], np.nextafter(lo - self.eps_x, -np.inf), np.nextafter(hi + self.eps_x, np.inf)

    def _make_cells(self, splits: int):
        if splits <= 1 or len(self.model.layers) < 3:
            return None  # one hidden layer: interval bounds of an affine layer are already exact
        U = self.control_box
        edges = [np.linspace(U.lower[j], U.upper[j], splits + 1) for j in range(self.n_u)]
        grids = np.meshgrid(*[np.arange(splits)] * self.n_u, indexing="ij")
        idx = np.stack([g.ravel() for g in grids], axis=1)
        lo = np.stack([edges[j][idx[:, j]] for j in range(self.n_u)], axis=1)
        hi = np.stack([edges[j][idx[:, j] + 1] for j in range(self.n_u)], axis=1)
        g = 2 * self.eps_u
        lo = np.maximum(U.lower, np.nextafter(lo - g, -np.inf))
        hi = np.minimum(U.upper, np.nextafter(hi + g, np.inf))
        return lo, hi

    def _candidates(self, r_lo, r_hi) -> np.ndarray:
        """Indices of (margin-grown) obstacles that meet the reachable box [r_lo, r_hi]."""
        if not self.prefilter:
            return np.arange(len(self.obstacles))
        if self._tree is not None:
            import shapely

            idx = np.sort(self._tree.query(shapely.box(r_lo[0], r_lo[1], r_hi[0], r_hi[1])))
        else:
            idx = np.arange(len(self.obstacles))
        if idx.size == 0:
            return idx.astype(np.int64)
        meet = np.all((self._og_lo[idx] <= r_hi) & (self._og_hi[idx] >= r_lo), axis=1)
        return idx[meet]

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
        return StageData(x_ref=np.asarray(x_ref, float), pre=pre, big_lo=big_lo, big_hi=big_hi, obs_lo=obs_lo,
                         obs_hi=obs_hi, active=active, can_lo=obs_lo >= big_lo, can_hi=obs_hi <= big_hi)

    def _step_data(self, a0x, b0x, x_ref, cand, n_slots, pre=None, r=None) -> StepData:
        if pre is None:
            pre, r_lo, r_hi = self._reachable(a0x, b0x)
        else:
            r_lo, r_hi = r
        return StepData(a0x=a0x, b0x=b0x, stages=[self._stage_data(x_ref, cand, n_slots, pre, r_lo, r_hi)])

    def _fail(self, status, msg, t0, n_bin=0, solver_ms=0.0, n_obs=0, milp_box=None, milp_obj=float("nan"),
              cert=None) -> GuardResult:
        total = (time.perf_counter() - t0) * 1e3
        # no box for a failed step (a rejected box is not certified; it stays in ``certificate``)
        return GuardResult(status=GuardStatus(status), milp_box=milp_box, n_binaries=n_bin, build_ms=self.build_ms,
                           solve_ms=total, overhead_ms=total - solver_ms, solver_ms=solver_ms, message=msg,
                           milp_objective=milp_obj, n_obstacles=n_obs, certificate=cert)

    def _measured_box(self, yv, ey):
        """[max(x_lo, y - eps_y), min(x_hi, y + eps_y)] rounded outward (eq. mip_input_x), or an error message."""
        X = self.state_box
        a0x = np.maximum(X.lower, np.nextafter(yv - ey, -np.inf))
        b0x = np.minimum(X.upper, np.nextafter(yv + ey, np.inf))
        if np.any(a0x > b0x):
            j = int(np.argmax(a0x > b0x))
            return None, (f"the measured box [y - eps_y, y + eps_y] misses X in dimension {j} "
                          f"(y[{j}] = {yv[j]}, eps_y[{j}] = {ey[j]})")
        return (a0x, b0x), ""

    def _build_step(self, a0x, b0x, xr):
        """The step's data (reachable boxes, prefiltered obstacles), or None if every reachable box leaves X."""
        pre, r_lo, r_hi = self._reachable(a0x, b0x)
        if self.encoding != "paper" and np.any(np.maximum(self._xs_lo, r_lo) > np.minimum(self._xs_hi, r_hi)):
            return None, 0
        cand = self._candidates(r_lo, r_hi)
        if self.backend_name == "cvxpy":
            if cand.size > self.n_slots:  # grow the fixed-size problem and rebuild it once
                self._make_backend(max(2 * self.n_slots, cand.size))
            n_slots = self.n_slots
        else:
            n_slots = cand.size  # highspy takes a fresh model each step: no empty slots needed
        return self._step_data(a0x, b0x, xr, cand, n_slots, pre, (r_lo, r_hi)), int(cand.size)

    def _assemble(self, spec: MilpSpec, step: StepData):
        """``assemble``, through the per-layout cache for the compact (highspy) layout (``layout_cache``)."""
        return self._layouts.assemble(spec, step)

    def solve(self, y, eps_y, x_ref) -> GuardResult:
        """One guard step; bad input raises ValueError, solver trouble gives status "error" (never raises)."""
        t0 = time.perf_counter()
        yv = as_vector(y, "guard.solve: y (measurement)", self.n_x)
        ey = as_vector(eps_y, "guard.solve: eps_y", self.n_x, nonneg=True)
        xr = as_vector(x_ref, "guard.solve: x_ref", self.n_x)
        meas, msg = self._measured_box(yv, ey)
        if meas is None:
            return self._fail("infeasible", msg, t0)
        try:
            step, n_obs = self._build_step(*meas, xr)
            if step is None:
                return self._fail("infeasible", "every reachable next-state box leaves X", t0)
            data = self._assemble(self._spec, step)
            n_bin = data.n_free_binaries()
            out = self._backend.solve(data)
        except Exception as exc:  # never raise mid-run on solver or modelling trouble
            return self._fail("error", f"guard MILP failed: {_where(exc)}", t0)
        if out.status != "optimal":
            return self._fail(out.status, out.message, t0, n_bin, out.solver_ms, n_obs)
        z = out.z
        if z is None or not np.all(np.isfinite(z)):
            return self._fail("error", "HiGHS returned a non-finite solution", t0, n_bin, out.solver_ms, n_obs)
        return self._certified(t0, z, data, out, yv, ey, xr, n_bin, n_obs)

    def _certified(self, t0, z, data, out, yv, ey, xr, n_bin, n_obs) -> GuardResult:
        """The certificate on the MILP's control (clipped into U); only a passing control is returned."""
        lo, hi = z[data.cols["x_lo"][0]], z[data.cols["x_hi"][0]]
        milp_box = Box(np.minimum(lo, hi), np.maximum(lo, hi))
        u = self.control_box.clip_point(z[data.cols["u"][0]])
        cert = certify_arrays(self.model, self.state_box, self.control_box, self.eps_x, self.eps_u, self.obs_lo,
                              self.obs_hi, yv, ey, u, self.cert_margin)
        if not cert.ok:
            return self._fail("uncertified", f"certificate rejected the MILP's control: {cert.reason}", t0, n_bin,
                              out.solver_ms, n_obs, milp_box, out.objective, cert)
        box = cert.box
        obj = float(np.dot(self.weights, np.maximum(np.abs(box.lower - xr), np.abs(box.upper - xr))))
        total = (time.perf_counter() - t0) * 1e3
        return GuardResult(status=GuardStatus.OPTIMAL, u=u, box=box, milp_box=milp_box, objective=obj,
                           n_binaries=n_bin, build_ms=self.build_ms, solve_ms=total,
                           overhead_ms=total - out.solver_ms, solver_ms=out.solver_ms,
                           milp_objective=out.objective, n_obstacles=n_obs, certificate=cert)
