"""Hulls "in C" (issue 23, lever 6): a witness chain starts from the hull of Y^(c) cap C instead of Y^(c).

A prior inside C cuts the guard's measured box to C, so at C's boundary the 2 eps_y by which Y^(c) sticks out of C
need not be carried.  The cut hull must hold every point of Y^(c) that lies in C (brute force on random cells, also
adaptive ones); the set keeps the theorem by sampling when the run's first measured box lies in C; a file that
drops or relabels the hull is refused or fails its re-check."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from invariant_rollouts import rollouts
from test_invariant_files import rewrite

from rrtguard.boxes import Box
from rrtguard.control.invariant import InvariantSet
from rrtguard.control.invariant_cells import Cells, Counter
from rrtguard.control.invariant_compute import cut_hulls, measured_hulls
from rrtguard.model import double_integrator_net

X = Box([0.0, -1.2], [4.0, 1.2])
U = Box([-1.0], [1.0])
POST = Box([1.8, -0.3], [2.2, 0.3])
EPS_X, EPS_U = np.array([0.002, 0.002]), np.array([0.02])
EPS_Y = np.array([0.02, 0.06])   # 2 eps_y in speed exceeds what a step of braking removes (0.1)
NET = double_integrator_net()


def compute(hull, steps=10):
    return InvariantSet.compute(NET, X, U, EPS_X, EPS_U, EPS_Y, [POST], cells=(32, 16), controls=9, steps=steps,
                                separation=8e-6, progress=False, hull=hull)


@pytest.fixture(scope="module")
def sets():
    return {h: compute(h) for h in ("measured", "in C")}


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), split=st.booleans(), periodic=st.booleans())
def test_a_cut_hull_holds_every_point_of_the_measured_hull_in_c(seed, split, periodic):
    rng = np.random.default_rng(seed)
    Xb = Box([0.0, -1.0], [2.0, 1.0])
    cells = Cells(Xb, (6, 5), periodic=(1,) if periodic else ())
    if split:
        cells, _ = cells.split(rng.random(len(cells)) < 0.3)
    alive = rng.random(len(cells)) < 0.7
    eps_y = rng.uniform(0.0, 0.15, 2)
    ylo, yhi = measured_hulls(cells, eps_y)
    ids = np.flatnonzero(alive)
    hlo, hhi = cut_hulls(cells, Counter(cells.paint(~alive), cells.periodic), ylo[:, ids], yhi[:, ids], ids)
    assert np.all(hlo >= ylo[:, ids]) and np.all(hhi <= yhi[:, ids])
    c_lo, c_hi = cells.bounds()
    for r, i in enumerate(ids):
        pts = rng.uniform(ylo[:, i], yhi[:, i], (300, 2))
        in_c = np.zeros(len(pts), bool)
        for j in np.flatnonzero(alive):   # closed cells of C (a periodic dim modulo its period)
            q = pts.copy()
            if periodic:
                q[:, 1] = Xb.lower[1] + np.mod(q[:, 1] - Xb.lower[1], Xb.width[1])
            in_c |= np.all((q >= c_lo[j]) & (q <= c_hi[j]), axis=1)
        p = pts[in_c]
        assert np.all((p >= hlo[:, r]) & (p <= hhi[:, r])), (i, r)


def test_in_c_holds_the_measured_set_and_more(sets):
    M, Cc = sets["measured"], sets["in C"]
    assert Cc.hull == "in C" and Cc.verify(NET, U, EPS_X, EPS_U, [POST]) == []
    assert np.all(~M.mask | Cc.mask) and Cc.n_cells > M.n_cells


@pytest.mark.parametrize("mode", ["uniform", "corners"])
def test_the_theorem_by_sampling_with_the_first_measured_box_in_c(sets, mode):
    """States in C whose first measured box lies in C (the hull's extra assumption); then measurements anywhere
    within eps_y, model error and actuator disturbance: a certified control at every step, every true state safe and
    inside its certified box, back in C within k steps."""
    C = sets["in C"]
    out = rollouts(C, NET, X, U, EPS_X, EPS_U, EPS_Y, [POST], np.random.default_rng(7), 60, 150, mode=mode,
                   first_in_c=True)
    assert out["none"] == 0 and out["unsafe"] == 0 and out["outside_box"] == 0 and out["late"] == 0, out
    assert out["steps"] == 60 * 150


def test_the_hull_is_part_of_the_file(sets, tmp_path):
    """Saved and loaded with its hull; a forger who drops the field (and recomputes the digests) gets a set that
    reads as "measured" and fails its re-check; without recomputing, the digests refuse it."""
    Cc = sets["in C"]
    Cc.save(tmp_path / "c.npz")
    D = InvariantSet.load(tmp_path / "c.npz")
    assert D.hull == "in C" and D.digest() == Cc.digest() and D.verify(NET, U, EPS_X, EPS_U, [POST]) == []
    with np.load(tmp_path / "c.npz") as z:
        a = {k: z[k] for k in z.files if k != "hull"}
    np.savez(tmp_path / "dropped.npz", **a)
    with pytest.raises(ValueError, match="field digest"):
        InvariantSet.load(tmp_path / "dropped.npz")
    a["digests"] = np.array([s for s in a["digests"].tolist() if not s.startswith("hull=")])
    from rrtguard.control import invariant_file as invf
    per, whole = invf._digests(a)
    a["digest"] = np.array(whole)
    np.savez(tmp_path / "forged.npz", **a)
    F = InvariantSet.load(tmp_path / "forged.npz")
    assert F.hull == "measured" and len(F.verify(NET, U, EPS_X, EPS_U, [POST])) > 0
    bad = rewrite(tmp_path / "c.npz", tmp_path / "bad.npz", digests=True, hull=np.array("inside"))
    with pytest.raises(ValueError, match="field hull"):
        InvariantSet.load(bad)
