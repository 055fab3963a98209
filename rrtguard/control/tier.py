"""The protocol every rung of the guard's ladder implements, and what passes between the rungs and the runner.

A step is one ``Query``: the input set (the measured box cap X cap the prior), the references (``solve``) or
the nominal control (``filter``), the hints (the last plan shifted, the reference path's controls) and the
clock.  A ``Tier`` turns it into attempts:

    tier.try_step(problem, query) -> iterator of Candidate | Failure

lazily, cheapest first (the runner stops the iterator as soon as one candidate is certified).  A ``Candidate``
holds controls and how they were found; it is *not* trusted: the runner (``ladder``) certifies it with the
float64 certificate, which has the last word.  A ``Failure`` says why a tier found nothing (infeasible, a time
limit, a solver's error); a tier that does not apply (no hint to centre a region on, a horizon it does not
handle) yields nothing.  An exception in a tier is a bug: the runner reports the step as ``error`` at once.

The clock (``Clock``): a tier that works in pieces calls ``query.clock.check()`` between them (it raises
``DeadlineReached``, which the runner catches) and gives its solver ``query.clock.left()`` seconds; tiers marked
``cheap`` (no solver: re-certifying the shifted tail, looking up an invariant set's witness) still run after the
deadline, so a cut step applies the best certified control there is.
"""
from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from ..boxes import Box
from ..measurement import MeasuredSet
from ..periodic import worst_distance
from .problem import GuardProblem

__all__ = ["Query", "Candidate", "Failure", "Tier", "Clock", "DeadlineReached", "objective"]


class DeadlineReached(Exception):
    """Raised by ``Clock.check`` inside a tier: the step's deadline has passed (caught by the runner)."""


class Clock:
    """The step's clock: ``left()`` seconds until the deadline (None: no deadline), ``check()`` raises
    ``DeadlineReached`` once it has passed.  ``reserve``: seconds kept back for the certificate and the cheap
    tiers after the solving tiers stop."""

    __slots__ = ("t0", "deadline", "reserve", "cut", "share")

    def __init__(self, t0: float, deadline: float | None, reserve: float = 0.0):
        self.t0, self.deadline, self.reserve, self.cut = t0, deadline, reserve, False
        self.share = 1.0   # the fraction of the deadline the running rung may use (``Tier.share``)

    def left(self) -> float | None:
        if self.deadline is None:
            return None
        return self.share * self.deadline - self.reserve - (time.perf_counter() - self.t0)

    def check(self) -> None:
        left = self.left()
        if left is not None and left <= 0:
            self.cut = True
            raise DeadlineReached

    def solver_limit(self) -> float | None:
        """Seconds a solver call may take now (None: no deadline); ``check`` first, so it is positive."""
        self.check()
        return self.left()

    def elapsed_ms(self) -> float:
        return (time.perf_counter() - self.t0) * 1e3


@dataclass
class Query:
    """One step's question to the ladder (module docstring).  ``x_refs``: (N, n_x), as given (tiers clip them
    into X); ``u_nom``: the filter's nominal control (None for ``solve``); ``hint``: the trust region's centre,
    (N, n_u) clipped into U and padded by repeating its last row; ``tail``: the hint's rows as given (clipped),
    what the shifted-tail tier re-certifies; ``nominal``: a second centre (N, n_u); ``trust``: the regions' half
    widths per control dimension (None: no regions); ``scratch``: per-step state tiers share (regions, verdicts);
    ``u_clip``: ``u_nom`` clipped into U (what the rungs aim at: the same optimum, ``SafetyGuard.filter``)."""

    meas: MeasuredSet
    x_refs: np.ndarray
    clock: Clock
    u_nom: np.ndarray | None = None
    u_clip: np.ndarray | None = None
    hint: np.ndarray | None = None
    tail: np.ndarray | None = None
    nominal: np.ndarray | None = None
    trust: np.ndarray | None = None
    scratch: dict = field(default_factory=dict)

    @property
    def filtering(self) -> bool:
        return self.u_nom is not None


@dataclass
class Candidate:
    """Controls a tier proposes (1 to N rows), certified by the runner from ``meas`` (default the query's input
    set).  ``milp_box``: the box the tier's own model gives B_1; ``milp_objective``: its objective; ``exact``: the
    optimum of the guard's problem (eq. (mip) at the guard's horizon), not a restriction, an incumbent or a
    fallback; ``scored``: measure the objective on the certified boxes (False for the shifted tail, which keeps no
    objective); ``gap``: the relative gap of an incumbent the deadline stopped; ``cut``: the deadline stopped
    the solver that found it."""

    controls: np.ndarray
    message: str
    milp_box: Box | None = None
    milp_objective: float = float("nan")
    solver_ms: float = 0.0
    n_binaries: int = 0
    n_obstacles: int = 0
    exact: bool = False
    scored: bool = True
    gap: float | None = None
    cut: bool = False
    meas: MeasuredSet | None = None


@dataclass
class Failure:
    """Why a tier found no control: ``status`` (a ``GuardStatus`` value: infeasible, timeout, error, uncertified),
    the message, what it cost, and for a rejected candidate the certificate that rejected it."""

    status: str
    message: str
    solver_ms: float = 0.0
    n_binaries: int = 0
    n_obstacles: int = 0
    milp_box: Box | None = None
    milp_objective: float = float("nan")
    certificate: object = None


class Tier:
    """A rung of the ladder (module docstring).  ``name``: how results name it; ``cheap``: runs even after the
    deadline (no solver, certificate-sized work); ``horizon``: the number of controls it plans (1 for the
    horizon-1 rungs of a longer guard: their control is certified for one step); ``share``: the fraction of the
    step's deadline by which it must be done (the trust regions leave the rest to the exact rungs); ``competes``:
    its best candidate is weighed against a solving rung's answer that the deadline cut short (``ladder``);
    ``certificates``: how many certificates a cheap rung computes itself, read each step (the deadline keeps their
    time back; the grid rung says what its recent steps needed)."""

    name: str = ""
    cheap: bool = False
    horizon: int = 1
    share: float = 1.0
    competes: bool = False
    certificates: int = 0

    def try_step(self, problem: GuardProblem, query: Query) -> Iterator[Candidate | Failure]:
        raise NotImplementedError


def objective(problem: GuardProblem, q: Query, controls, boxes) -> float:
    """The step's objective on certified boxes: ``solve``'s weighted worst-case l1 distance of each box to its
    reference, summed over the horizon's boxes (eq. mip_objective; a k-step witness may hold more boxes than
    references; in a periodic dim the distance round the circle, ``periodic.worst_distance``), or ``filter``'s
    weighted l1 distance of the first control to the nominal one."""
    if q.u_nom is not None:
        return float(np.dot(problem.u_weights, np.abs(np.asarray(controls)[0] - q.u_nom)))
    X = problem.state_box
    total = 0.0
    for b, xr in zip(boxes[:len(q.x_refs)], q.x_refs[:len(boxes)], strict=True):
        d = np.maximum(np.abs(b.lower - xr), np.abs(b.upper - xr))
        for j in problem.periodic:   # a heading: the distance round the circle (a box across the seam is not far)
            d[j] = worst_distance(b.lower[j], b.upper[j], xr[j], X.width[j])
        total += float(np.dot(problem.weights, d))
    return total
