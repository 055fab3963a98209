"""The invariant search's obstacle test (``Images.safe``): grouped by nearby boxes and nearby obstacles, it must give
the all-pairs test's answer on every box (the certificate's test with margin s), periodic dims included."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rrtguard.boxes import Box
from rrtguard.control.invariant_image import Images
from rrtguard.model import ReluMLP
from rrtguard.periodic import copies as _copies


def _all_pairs(lo, hi, obs_lo, obs_hi, periodic, period, s):
    """Every box against every obstacle and its periodic copies: the gap along the best axis must exceed s."""
    clear = np.ones(lo.shape[1], bool)
    for o_lo, o_hi in _copies(obs_lo, obs_hi, periodic, period):
        gap = np.max(np.maximum(o_lo[:, None] - hi, lo - o_hi[:, None]), axis=0)
        clear &= gap > s
    return clear


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 4), n_obs=st.integers(1, 60), n_box=st.integers(1, 900),
       periodic=st.booleans(), s=st.sampled_from([0.0, 1e-6, 0.3]))
def test_grouped_obstacle_test_is_the_all_pairs_test(seed, n, n_obs, n_box, periodic, s):
    rng = np.random.default_rng(seed)
    X = Box(-np.ones(n) * 10, np.ones(n) * 10)
    net = ReluMLP([(rng.normal(size=(4, n + 1)), rng.normal(size=4)), (rng.normal(size=(n, 4)), np.zeros(n))])
    per = (n - 1,) if periodic else ()
    img = Images(net, X, Box([-1.0], [1.0]), np.zeros(n), np.zeros(1), periodic=per)
    obs_lo = rng.uniform(-11, 9, (n_obs, n))
    obs_hi = obs_lo + rng.uniform(0, 4, (n_obs, n))
    lo = rng.uniform(-12, 10, (n, n_box))
    hi = lo + rng.uniform(0, 5, (n, n_box)) * (rng.random((n, n_box)) < 0.9)   # some boxes are points
    # boxes that touch an obstacle's face exactly, and ones exactly s away: where > and >= differ
    k = min(n_box, n_obs)
    lo[0, :k], hi[0, :k] = obs_hi[:k, 0] + s * (rng.random(k) < 0.5), obs_hi[:k, 0] + 1.0
    expect = _all_pairs(lo, hi, obs_lo, obs_hi, per, X.width, s)
    got = img.safe(lo, hi, obs_lo, obs_hi, s)
    inside = np.ones(n_box, bool)
    for d in range(n):
        if d not in per:
            inside &= (lo[d] >= X.lower[d] + s) & (hi[d] <= X.upper[d] - s)
    assert np.array_equal(got, inside & expect)
    assert np.array_equal(img._clear(lo, hi, obs_lo, obs_hi, s), expect)


def test_obstacle_copies_follow_a_changed_obstacle_set():
    """The copies are cached per obstacle set: another set (or the same arrays edited) is not answered from cache."""
    X = Box([0.0, 0.0], [10.0, 10.0])
    net = ReluMLP([(np.ones((2, 3)), np.zeros(2)), (np.eye(2), np.zeros(2))])
    img = Images(net, X, Box([-1.0], [1.0]), np.zeros(2), np.zeros(1))
    box_lo, box_hi = np.array([[4.0], [4.0]]), np.array([[5.0], [5.0]])
    obs_lo, obs_hi = np.array([[0.0, 0.0]]), np.array([[1.0, 1.0]])
    assert img.safe(box_lo, box_hi, obs_lo, obs_hi, 0.0)[0]
    obs_hi[0] = [4.5, 4.5]   # edited in place: now it meets the box
    assert not img.safe(box_lo, box_hi, obs_lo, obs_hi, 0.0)[0]
