"""Adaptive cells (issue 23, lever 1): start coarse, split the cells at C's boundary; against a fine uniform grid.

The 1-D double integrator of tests/test_invariant.py (X = [0, 4] m x [-1.2, 1.2] m/s, |a| <= 1, a post at low
speed).  With hulls "measured" the recursion is monotone: the adaptive set is a union of leaves each of whose fine
cells has its leaf's witness, so it is a post-fixed point of the fine grid's recursion and lies inside the fine set;
it should also miss little of it.  With hulls "in C" (the default) a chain starts from a box that shrinks with C, so
the recursion is no longer monotone and its fixed point is not the greatest; it still holds the greatest fixed point
of the "measured" recursion (each of its witnesses works from the smaller box), which the last test checks.
"""
from __future__ import annotations

import numpy as np
import pytest
from invariant_rollouts import rollouts

from rrtguard.boxes import Box
from rrtguard.control.invariant import InvariantSet
from rrtguard.model import double_integrator_net

X = Box([0.0, -1.2], [4.0, 1.2])
U = Box([-1.0], [1.0])
POST = Box([1.8, -0.3], [2.2, 0.3])
EPS_X, EPS_U, EPS_Y = np.array([0.002, 0.002]), np.array([0.02]), np.array([0.005, 0.01])
NET = double_integrator_net()
FINE = (64, 32)


def compute(cells, levels, steps, hull="measured"):
    return InvariantSet.compute(NET, X, U, EPS_X, EPS_U, EPS_Y, [POST], cells=cells, controls=9, steps=steps,
                                levels=levels, separation=8e-6, progress=False, hull=hull)


def on_fine(A, F):
    """A's membership of each fine cell of F (cell centres: the grids are nested)."""
    c = [(e[:-1] + e[1:]) / 2 for e in F.edges]
    pts = np.stack(np.meshgrid(*c, indexing="ij"), -1).reshape(-1, F.dim)
    return A.contains(pts).reshape(F.mask.shape)


@pytest.fixture(scope="module")
def sets():
    return {k: (compute(FINE, 0, k), compute((16, 8), 2, k)) for k in (1, 5)}


@pytest.mark.parametrize("steps", [1, 5])
def test_adaptive_matches_the_fine_uniform_grid(sets, steps):
    F, A = sets[steps]
    assert A.cells.shape == F.mask.shape        # two levels from 16 x 8 reach the fine grid's 64 x 32
    a = on_fine(A, F)
    assert F.n_cells > 0.5 * F.mask.size
    assert np.all(~a | F.mask)                  # inside the fine set (a post-fixed point of its recursion)
    assert (F.mask & ~a).sum() <= 0.01 * F.n_cells   # and missing at most 1 % of its cells
    assert A.verify(NET, U, EPS_X, EPS_U, [POST]) == []


def test_adaptive_cost_grows_with_the_boundary(sets):
    """k = 5: the coarse set is not empty, so only the cells next to it are split; far fewer leaves than fine
    cells.  (k = 1 empties the coarse grid, so every cell is split: no saving, and the test says so.)"""
    F, A = sets[5]
    assert A.n_leaves < F.mask.size / 3
    F1, A1 = sets[1]
    assert A1.n_leaves > 0.9 * F1.mask.size


def test_the_theorem_by_sampling_on_adaptive_cells(sets):
    _, A = sets[5]
    assert A.steps > 1 and len(set(A.cells.level.tolist())) == 3
    rng = np.random.default_rng(4)
    push = lambda x, rng: np.array([1.0 if x[1] > 0 else -1.0]) if rng.random() < 0.7 else rng.uniform(-1, 1, 1)
    for mode in ("uniform", "corners"):
        out = rollouts(A, NET, X, U, EPS_X, EPS_U, EPS_Y, [POST], rng, 40, 150, push, mode)
        assert out["none"] == 0 and out["unsafe"] == 0 and out["outside_box"] == 0 and out["late"] == 0, out
        assert out["witness"] > 0


def test_save_load_keeps_an_adaptive_set(sets, tmp_path):
    _, A = sets[5]
    A.save(tmp_path / "a.npz")
    B = InvariantSet.load(tmp_path / "a.npz")
    pts = X.sample(np.random.default_rng(0), 3000)
    assert np.array_equal(A.contains(pts), B.contains(pts))
    assert B.digest() == A.digest() and B.steps == A.steps
    assert B.verify(NET, U, EPS_X, EPS_U, [POST]) == []
    y = np.array([0.5, 0.0])
    assert [w.tolist() for w in A.witnesses_for(y - EPS_Y, y + EPS_Y)] == \
        [w.tolist() for w in B.witnesses_for(y - EPS_Y, y + EPS_Y)]


@pytest.mark.parametrize("steps", [1, 5])
@pytest.mark.parametrize("levels", [0, 2])
def test_hulls_in_c_hold_the_measured_set(sets, steps, levels):
    """Hulls "in C" on the same cells: a set that passes its re-check and holds the "measured" one, cell for
    cell (uniform grid) or fine cell for fine cell (adaptive); and larger at one step, where the measured hull's
    2 eps_y sticking out of C erodes most."""
    F, A = sets[steps]
    M = F if levels == 0 else A
    Cc = compute(FINE if levels == 0 else (16, 8), levels, steps, hull="in C")
    assert Cc.hull == "in C" and Cc.verify(NET, U, EPS_X, EPS_U, [POST]) == []
    assert np.all(~on_fine(M, F) | on_fine(Cc, F))
    assert Cc.volume >= M.volume
    if steps == 1 and levels == 0:
        assert Cc.n_cells > M.n_cells
