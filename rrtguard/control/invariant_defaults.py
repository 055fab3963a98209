"""Default grids for ``rrtguard invariant``: cells per state dimension, refinement levels, controls, steps.

A set erodes where a cell is wide against what the system can do about it, so the base grid gives each state
dimension d cells in proportion to width(X)_d / r_d, r_d the largest one-step change of x_d over X x U
(``step_scales.step_reach``: sampled, seeded): a position that moves 0.12 m a step across 12 m gets four times the
cells of a speed that changes 0.1 m/s a step across 2.4 m/s.  The total follows a budget per state dimension
(``BUDGET``), at least ``MIN_CELLS`` per dimension; then ``LEVELS`` refinements split the cells at C's boundary.
Witnesses return within ``STEPS`` = 10 steps from a family over a control grid fine enough that neighbouring grid
controls move the next state by about a cell (3 or 5 per control dimension; 7 for a single control).  Measured on
systems nobody tuned for (README, "Safe for good"); every default can be overridden.  When the cells give nothing
useful the defaults try twice more: twice the cells where the obstacles are (``compute(retry=True)``), then, if the
set is still empty or misses the start, a proven polytope around an equilibrium (``polytope_instead``: the cells of
an unstable equilibrium such as the cart-pole's erode whatever their size).
"""
from __future__ import annotations

import time

import numpy as np

from ..boxes import Box
from ..model import ReluMLP

__all__ = ["default_cells", "default_controls", "default_levels", "obstacle_dims", "polytope_instead", "BUDGET",
           "LEVELS", "STEPS", "MIN_CELLS"]

#: base cells in all, per number of state dimensions.  3-D: the one 3-state system here, the car with its hand-built
#: net, needs cells of about 2.5 steps' motion (4,096 cells and 33,440 gave an empty set, 261,612 gave 0.74 of X in
#: four minutes; README, the car maze), so its budget is 64^3 unrefined
BUDGET = {1: 128, 2: 1024, 3: 262_144, 4: 20_000, 5: 16_384, 6: 15_625}
#: boundary refinements, per number of state dimensions
LEVELS = {1: 3, 2: 2, 3: 0, 4: 1, 5: 0, 6: 0}
STEPS = 10
MIN_CELLS = 8   # per state dimension (4 in 5-D and up): coarser cells eroded whole sets of systems tried


def default_cells(model: ReluMLP, state_box: Box, control_box: Box, budget: int | None = None) -> list[int]:
    """Cells per state dim: proportional to width / one-step reach, at least ``MIN_CELLS`` (fewer in 5-D and up),
    about ``budget`` in all."""
    from ..step_scales import step_reach

    n = state_box.dim
    budget = BUDGET.get(n, 4**n) if budget is None else int(budget)
    least = MIN_CELLS if n <= 4 else 4
    reach = np.asarray(step_reach(model, state_box, control_box), float)
    w = state_box.width
    ratio = np.where(reach > 1e-12 * w, w / np.maximum(reach, 1e-300), np.nan)
    ratio = np.where(np.isfinite(ratio), ratio, np.nanmax(ratio) if np.isfinite(ratio).any() else 1.0)
    geo = float(np.exp(np.mean(np.log(ratio))))
    cells = np.maximum(least, np.round(ratio / geo * budget ** (1.0 / n)))
    for _ in range(50):   # the dims above the minimum give back what the minimum took, until the budget holds
        if np.prod(cells) <= 1.15 * budget:
            break
        big = cells > least
        cells = np.where(big, np.maximum(least, np.round(cells * 0.95)), cells)
    return cells.astype(int).tolist()


def default_controls(model: ReluMLP, state_box: Box, control_box: Box, cells) -> list[int]:
    """Grid controls per control dim: enough that neighbouring grid controls move the next state by at most about
    one cell (how far the control moves the next state, ``step_scales.control_spread``, against the cell widths), odd,
    3 or 5 per dimension (3 from three control dims on); 7 for a single control dimension (the family grows as
    m^2)."""
    from ..step_scales import control_spread

    if control_box.dim == 1:
        return [7]
    auth = np.asarray(control_spread(model, state_box, control_box), float)   # half-width per state dim
    width = state_box.width / np.asarray(cells, float)
    need = int(np.ceil(np.max(2 * auth / width))) + 1
    n = min(5 if control_box.dim == 2 else 3, max(3, need + (1 - need % 2)))   # odd: U's centre is one of them;
    # at most 25 grid controls for two control dims, 27 for three (the family costs m^2)
    return [n] * control_box.dim


def default_levels(n_x: int) -> int:
    return LEVELS.get(n_x, 0)


def useful(C, start=None) -> bool:
    """At least half of X minus the obstacles, with ``start`` (a state, or None) inside."""
    return C.volume_fraction >= 0.5 and (start is None or bool(C.contains(start)))


def choose(model, state_box, control_box, eps_x, eps_u, obstacles, cells=None, controls=None, levels=None,
           cells_given: bool = False) -> tuple[list[int], list[int], int]:
    """(cells, controls, levels) with the defaults filled in (a grid given by ``cells`` is refined only when
    ``levels`` says so)."""
    n = state_box.dim
    cells = cells or default_cells(model, state_box, control_box)
    controls = controls or default_controls(model, state_box, control_box, cells)
    if levels is None:
        levels = 0 if cells_given else default_levels(n)
    return list(cells), list(controls), int(levels)


def obstacle_dims(state_box: Box, obstacles) -> list[int]:
    """The state dims in which some obstacle ends inside X: there a cell-rounded obstacle is wider than the real
    one by up to two cells, and the cells it kills seed the erosion of C."""
    out = set()
    for o in obstacles:
        inside = (o.lower > state_box.lower) | (o.upper < state_box.upper)
        out.update(np.flatnonzero(inside).tolist())
    return sorted(out)


def compute(model, state_box, control_box, eps_x, eps_u, eps_y, obstacles, *, cells, controls, levels,
            steps=None, start=None, periodic=(), separation=None, max_cells=2_000_000, time_limit=600.0,
            progress=True, hull="measured", retry=False):
    """``InvariantSet.compute`` with ``steps`` chosen when None: a control-invariant set (one step) where it is
    useful -- today's horizon-1 guard holds it and it needs no tail online -- else one the state returns into
    within ``STEPS``; the choice is made on the base grid (no refinement: the cheap part).  ``retry``: when the
    set is not useful (``useful``), compute it once more with twice the cells in the obstacles' dims
    (``obstacle_dims``) and keep the better of the two (start inside first, then volume), if time, ``max_cells``
    and memory allow; the set returned then has ``second_try`` (the cells tried, that set's volume fraction or why
    it was not computed, the cells it cut at the time limit, and whether it was kept).  The time limit covers every
    run."""
    from .invariant import InvariantSet

    t0 = time.perf_counter()
    left = lambda: time_limit - (time.perf_counter() - t0)
    run = lambda k, t, lv, cl=cells: InvariantSet.compute(model, state_box, control_box, eps_x, eps_u, eps_y,
                                                          obstacles, cells=cl, controls=controls, steps=k, levels=lv,
                                                          periodic=periodic, separation=separation,
                                                          max_cells=max_cells, progress=progress, time_limit=t,
                                                          hull=hull)
    if steps is not None:
        C, k = run(int(steps), time_limit, levels), int(steps)
    else:
        probe = run(1, time_limit, 0)
        k = 1 if useful(probe, start) else STEPS
        if k == 1 and levels == 0:
            C = probe
        else:
            C = run(k, max(1.0, left()), levels)
    dims = obstacle_dims(state_box, obstacles)
    if retry and dims and not useful(C, start) and left() > 0.1 * time_limit:
        finer = [int(c) * (2 if d in dims else 1) for d, c in enumerate(cells)]
        D, why = None, None
        try:
            D = run(k, left(), levels, finer)
        except ValueError as exc:   # past max_cells or the memory budget: keep the first set
            why = str(exc).removeprefix("InvariantSet.compute: ")
        score = lambda S: (start is None or bool(S.contains(start)), S.volume_fraction)
        tried = {"cells": finer, "volume_fraction": None if D is None else D.volume_fraction,
                 "kept": D is not None and score(D) > score(C), "why": why, "cut": 0 if D is None else D.cut}
        if tried["kept"]:
            C = D
        C.second_try = tried
    C.seconds = time.perf_counter() - t0
    return C


def wants_polytope(C, start=None) -> bool:
    """The defaults' third try is made when the cells' set is empty or misses the map's start."""
    return C.n_cells == 0 or (start is not None and not bool(C.contains(start)))


def polytope_instead(model, state_box: Box, control_box: Box, eps_x, eps_y, eps_u, obstacles, start=None,
                     progress=None):
    """The defaults' third try (``wants_polytope``): a proven polytope around the net's equilibrium nearest the start
    (``polytope_design.design``) that misses every obstacle and holds the start, as (P, ""), or (None, why)."""
    from .polytope_design import design
    from .polytope_verify import obstacle_hits

    try:
        P = design(model, state_box, control_box, eps_x, eps_y, eps_u,
                   x_guess=state_box.center if start is None else start, progress=progress)
    except ValueError as exc:
        return None, str(exc)
    hits = obstacle_hits(P, obstacles)
    if hits:
        return None, f"the polytope around {np.round(P.x0, 4).tolist()} meets obstacle {hits[0]}"
    if start is not None and not P.contains(start):
        return None, f"the polytope around {np.round(P.x0, 4).tolist()} does not hold the start"
    return P, ""
