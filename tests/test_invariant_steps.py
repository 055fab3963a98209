"""k-step recurrent sets (issue 23, lever 2): the theorem by sampling, with the certificate alone (no guard).

The system: a 1-D double integrator with the 4-state system's numbers (|a| <= 1 m/s^2, |v| <= 1.2 m/s, dt 0.1 s,
eps_x 0.005, eps_y 0.02), X = [0, 6] m x [-1.2, 1.2] m/s, a post in the middle at low speed.  One step moves less
than a cell and its box is wider than the cell, so the one-step recursion erodes to nothing; returning within
k = 10 steps keeps most of X.  The true system is the net plus |w_x| <= eps_x; measurements y = x + w_y, |w_y| <=
eps_y (anywhere in the bound, corners included); applied control u~ + w_u, |w_u| <= eps_u, clipped into U.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from invariant_rollouts import rollouts

from rrtguard.boxes import Box
from rrtguard.control.invariant import InvariantSet
from rrtguard.control.invariant_certify import Checker, stack_obstacles
from rrtguard.model import ReluMLP, double_integrator_net

X = Box([0.0, -1.2], [6.0, 1.2])
U = Box([-1.0], [1.0])
POST = Box([2.8, -0.2], [3.2, 0.2])
EPS_X, EPS_U, EPS_Y = np.full(2, 0.005), np.full(1, 0.02), np.full(2, 0.02)
NET = double_integrator_net(dt=0.1, v_max=1.2)
SEP = 2e-6


def compute(steps, cells=(24, 20), levels=0, net=NET, obstacles=(POST,), **kw):
    return InvariantSet.compute(net, X, U, EPS_X, EPS_U, EPS_Y, list(obstacles), cells=cells, controls=3,
                                steps=steps, levels=levels, separation=SEP, progress=False, **kw)


@pytest.fixture(scope="module")
def C10() -> InvariantSet:
    return compute(10)


def test_one_step_erodes_to_nothing_and_ten_steps_keep_most(C10):
    assert compute(1).n_cells == 0
    assert C10.volume_fraction > 0.75
    assert C10.steps > 1 and C10.steps <= 10
    assert C10.contains([1.0, 0.0]) and not C10.contains([3.0, 0.0])       # at rest in the room; on the post
    assert not C10.contains([5.9, 1.1])                                     # no room left to brake
    with pytest.raises(ValueError, match="returns into C within"):          # not an obstacle set for every step
        C10.guard_obstacles("g", NET, X, U, EPS_X, EPS_U)


def test_every_cell_passes_the_projects_certificate(C10):
    """From each cell's measured-box hull its witness chain passes ``certify_chain`` at margin s, and the last box
    keeps more than s from every box of X minus C (the cells of C tile with the complement boxes)."""
    ylo, yhi = C10.start_hulls()   # Y^(c), cut by C (hulls "in C")
    check = Checker(NET, X, U, EPS_X, EPS_U, [POST], SEP)   # certify_chain at margin s
    comp = C10.complement_boxes()
    c_lo, c_hi = stack_obstacles(comp, 2)
    ids = np.flatnonzero(C10.alive)
    assert ids.size > 100
    for i in ids:
        w = C10.witness_sequence(i)
        certs = check.chain(ylo[:, i], yhi[:, i], w)
        assert len(certs) == len(w) and all(c.ok for c in certs), (i, certs[-1].reason)
        last = certs[-1].box
        gap = np.max(np.maximum(c_lo - last.upper, last.lower - c_hi), axis=1)
        assert np.all(gap > SEP), i


def _rollouts(C, net, obstacles, rng, n_starts, n_steps, nominal, mode):
    return rollouts(C, net, X, U, EPS_X, EPS_U, EPS_Y, obstacles, rng, n_starts, n_steps, nominal, mode)


@pytest.mark.parametrize("mode", ["uniform", "corners"])
def test_the_k_step_theorem_by_sampling(C10, mode):
    """States in C, measurements anywhere within eps_y: the witness / tail policy, with an adversarial nominal
    control (full speed toward the nearer face of X), never runs out of certified controls, every true state stays
    safe and inside its certified box, and it is back in C within k steps, for 60 x 150 steps."""
    rng = np.random.default_rng(0 if mode == "uniform" else 1)
    push = lambda x, rng: np.array([1.0 if x[0] > 3.0 else -1.0]) if rng.random() < 0.8 else rng.uniform(-1, 1, 1)
    out = _rollouts(C10, NET, [POST], rng, 60, 150, push, mode)
    assert out["none"] == 0 and out["unsafe"] == 0 and out["outside_box"] == 0 and out["late"] == 0, out
    assert out["witness"] > 0 and out["tail"] > 0          # the multi-step machinery was exercised
    assert out["nominal"] > 0                              # and the policy's own action got through where safe


def test_without_C_the_same_policy_leaves_X():
    """The contrast: the adversarial nominal control applied unfiltered leaves X."""
    rng = np.random.default_rng(0)
    x, left = np.array([1.0, 0.0]), False
    for _ in range(200):
        x = NET.step(x, np.array([-1.0])) + rng.uniform(-EPS_X, EPS_X)
        left |= not X.contains(x)
    assert left


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), wall=st.floats(1.5, 4.5), speed=st.floats(0.6, 1.2),
       steps=st.integers(4, 12), levels=st.integers(0, 1), hull=st.sampled_from(["measured", "in C"]))
def test_the_theorem_on_random_nets_and_posts(seed, wall, speed, steps, levels, hull):
    """A random net: the double integrator's exact net with two random extra ReLU neurons whose output weights are
    small (the model is then not a double integrator any more), a post at a random place, random k, either hull;
    when C is not empty, rollouts of the theorem's policy from random states of C stay safe and return within k
    steps (with hulls "in C" from starts whose first measured box lies in C)."""
    rng = np.random.default_rng(seed)
    base = double_integrator_net(dt=0.1, v_max=speed)
    (W1, b1), mid, (W3, b3) = base.layers
    extra_in, extra_b = rng.normal(size=(2, 3)), rng.normal(size=2)
    W1x, b1x = np.vstack([W1, extra_in]), np.r_[b1, extra_b]
    W2, b2 = mid
    W2x = np.block([[W2, np.zeros((2, 2))], [np.zeros((2, 2)), np.eye(2)]])
    b2x = np.r_[b2, 0.0, 0.0]
    W3x = np.hstack([W3, 0.002 * rng.normal(size=(2, 2))])
    net = ReluMLP([(W1x, b1x), (W2x, b2x), (W3x, b3)], name="random di")
    post = Box([wall, -0.2], [wall + 0.3, 0.2])
    C = InvariantSet.compute(net, X, U, EPS_X, EPS_U, EPS_Y, [post], cells=(16, 12), controls=3, steps=steps,
                             levels=levels, separation=SEP, progress=False, hull=hull)
    assert C.verify(net, U, EPS_X, EPS_U, [post]) == []
    if C.n_cells == 0:
        return
    out = rollouts(C, net, X, U, EPS_X, EPS_U, EPS_Y, [post], rng, 10, 60, None, "corners",
                   first_in_c=hull == "in C")
    assert out["none"] == 0 and out["unsafe"] == 0 and out["outside_box"] == 0 and out["late"] == 0, out


def test_witnesses_for_a_measured_box_all_certify(C10):
    """The look-up's promise: from a measured box of a state of C (any measurement within eps_y), every witness it
    returns passes the certificate -- boxes safe, the last in C -- and the first is the cell that overlaps most."""
    from rrtguard.control.invariant_policy import WitnessPolicy
    from rrtguard.measurement import MeasuredSet

    pol = WitnessPolicy(C10, NET, X, U, EPS_X, EPS_U, [POST])
    rng = np.random.default_rng(3)
    lo, hi = C10.cells.bounds()
    ids = np.flatnonzero(C10.alive)
    n_checked = 0
    for _ in range(150):
        k = ids[rng.integers(ids.size)]
        x = rng.uniform(lo[k], hi[k])
        m = MeasuredSet(x + rng.choice([-1.0, 1.0], 2) * EPS_Y * rng.uniform(0.5, 1, 2), EPS_Y, X)
        ws = C10.witnesses_for(m.lower, m.upper)
        assert ws and all(1 <= len(w) <= C10.steps for w in ws)
        for w in ws:
            assert pol.certify(m.lower, m.upper, w) is not None
            n_checked += 1
    assert n_checked > 150
    assert C10.witnesses_for([5.9, 1.1], [5.95, 1.15]) == []    # outside C: nothing to look up


def test_many_obstacles_take_the_prefilter_and_give_the_same_set():
    """Six pieces tiling the post (the prefilter for more than four obstacles) give the set of the one post."""
    pieces = [Box([2.8 + 0.4 * i / 3, -0.2 + 0.2 * j], [2.8 + 0.4 * (i + 1) / 3, 0.2 * j])
              for i in range(3) for j in range(2)]
    A, B = compute(10), compute(10, obstacles=pieces)
    assert np.array_equal(A.alive, B.alive) and A.n_cells > 0
