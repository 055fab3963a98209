"""Periodic dims online (issue 23, lever 3): the certificate's periodic chain and the wrapped measured set are sound
modulo the period -- sampled true next states inside the certified box, boxes across the seam included -- and a
measured set never loses a state the prior and the measurement both allow."""
from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from rrtguard.boxes import Box
from rrtguard.control.certificate import certify_chain
from rrtguard.control.problem import GuardProblem
from rrtguard.learning.car_pwl import car_pwl_net
from rrtguard.measurement import MeasuredSet
from rrtguard.periodic import contains_mod, crosses_seam, near, normalize, worst_distance, wrap_point
from rrtguard.systems import CarKinematics

CAR = CarKinematics()
NET = car_pwl_net(CAR)
X = Box([-20.0, -20.0, -np.pi], [20.0, 20.0, np.pi])
U = Box([2.0, -0.6], [5.0, 0.6])
EPS_X = np.array([0.0036, 0.0037, 0.0009])
EPS_U = np.array([0.01, 0.0087])
PER = (2,)


def _problem(periodic=PER):
    return GuardProblem.build(NET, X, U, EPS_X, EPS_U, margin=0.0, cert_margin=1e-9, periodic=periodic)


@settings(max_examples=40, deadline=None)
@given(theta=st.floats(2.6, 3.6), width=st.floats(0.0, 0.5), u=st.tuples(st.floats(2, 5), st.floats(-0.6, 0.6)),
       steps=st.integers(1, 4), seed=st.integers(0, 2**31))
def test_the_periodic_chain_holds_every_sampled_state_across_the_seam(theta, width, u, steps, seed):
    """A box around theta (past pi: it wraps) through 1-4 steps: every sampled true next state of the net (with w_u
    and w_x, corners included) lies in its certified box modulo 2 pi, though the box runs past the seam."""
    rng = np.random.default_rng(seed)
    lo = np.array([1.0, -2.0, theta - width])
    hi = np.array([1.6, -1.5, theta + width])
    controls = np.tile(np.array(u), (steps, 1))
    certs = certify_chain(_problem(), lo, hi, controls)
    assert len(certs) == steps and all(c.ok for c in certs)
    x = rng.uniform(lo, hi, size=(300, 3))
    x[:8, 2] = [lo[2], hi[2]] * 4   # the ends of the heading
    for c in certs:
        w_u = rng.choice([-1.0, 1.0], size=(len(x), 2)) * EPS_U
        x = wrap_point(x, X, PER)   # the net is defined on X: the true system is periodic in the heading
        x = NET.step(x, U.clip_point(controls[0] + w_u)) + rng.uniform(-1, 1, size=(len(x), 3)) * EPS_X
        assert all(contains_mod(c.box, p, X, PER) for p in x)


def test_a_box_across_the_seam_is_cut_not_refused():
    """The same box is refused where the heading does not wrap (it leaves X), and certified where it does."""
    lo, hi = np.array([0.0, 0.0, 3.0]), np.array([0.5, 0.5, 3.3])
    assert not certify_chain(_problem(()), lo, hi, [[3.0, 0.3]])[0].ok
    cert = certify_chain(_problem(), lo, hi, [[3.0, 0.3]])[0]
    assert cert.ok and crosses_seam(cert.box.lower, cert.box.upper, X, PER)
    assert -np.pi <= cert.box.lower[2] < np.pi


@settings(max_examples=300, deadline=None)
@example(theta=2.0, ey=4.0, pw=3.0, off=0.0, off2=1.0, k=0)   # together wider than a period: no cut, or t is lost
@given(theta=st.floats(-10, 10), ey=st.floats(0.0, 4.0), pw=st.floats(0.0, 4.0), off=st.floats(-1, 1),
       off2=st.floats(-1, 1), k=st.integers(-1, 1))
def test_the_wrapped_measured_set_keeps_every_state_both_allow(theta, ey, pw, off, off2, k):
    """The true heading t (any real), a measurement within eps_y of some copy of it, a prior holding another copy:
    the set holds t modulo 2 pi -- also when the two are wider together than a period (no cut then)."""
    t = float(theta)
    y = np.array([0.0, 0.0, t + off * ey + 2 * np.pi * k])
    c = t + off2 * pw * 0.5 - 2 * np.pi * k
    prior = Box([-1.0, -1.0, c - pw / 2 - 1e-12], [1.0, 1.0, c + pw / 2 + 1e-12])
    assert prior.lower[2] <= t - 2 * np.pi * k <= prior.upper[2]
    m = MeasuredSet(y, [0.1, 0.1, ey], X, prior, periodic=PER)
    assert not m.empty, m.reason
    assert contains_mod(m.box, [0.0, 0.0, t], X, PER)
    assert -np.pi <= m.lower[2] < np.pi or m.upper[2] - m.lower[2] >= 2 * np.pi - 1e-9


def test_a_prior_on_the_other_side_of_the_seam_still_meets_the_measurement():
    """A prior certified just past pi and a measurement just past -pi are the same headings: the set is their
    intersection, not a breach; one on the far side of the circle is a breach."""
    prior = Box([0.0, 0.0, 3.10], [1.0, 1.0, 3.20])           # runs past pi
    m = MeasuredSet([0.5, 0.5, 3.15 - 2 * np.pi], [0.1, 0.1, 0.02], X, prior, periodic=PER)
    assert not m.empty and m.lower[2] >= 3.10 - 1e-12 and m.upper[2] <= 3.17 + 1e-12
    far = MeasuredSet([0.5, 0.5, 0.0], [0.1, 0.1, 0.02], X, prior, periodic=PER)
    assert far.empty and far.missed_prior
    flat = MeasuredSet([0.5, 0.5, 3.15 - 2 * np.pi], [0.1, 0.1, 0.02], X, prior)   # the heading not wrapped: a breach
    assert flat.empty


def test_normalize_and_wrap():
    lo, hi = normalize(np.array([0.0, 0.0, 4.0]), np.array([0.0, 0.0, 4.5]), X, PER)
    assert np.isclose(lo[2], 4.0 - 2 * np.pi) and np.isclose(hi[2], 4.5 - 2 * np.pi) and lo[2] <= 4.0 - 2 * np.pi
    lo, hi = normalize(np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 6.0]), X, PER)   # wider than the circle
    assert lo[2] == -np.pi and hi[2] == np.pi
    assert np.isclose(wrap_point([0.0, 0.0, 3 * np.pi + 0.1], X, PER)[2], -np.pi + 0.1)


@settings(max_examples=200, deadline=None)
@given(lo=st.floats(-10.0, 10.0), width=st.floats(0.0, 7.0), ref=st.floats(-20.0, 20.0))
def test_the_worst_distance_round_the_circle_is_the_sampled_maximum(lo, width, ref):
    """``worst_distance``: the largest circular distance from ref to a point of [lo, lo + width] (sampled densely;
    the sample's maximum is at most the answer and within one sample step of it); ``near`` is a copy within half a
    period."""
    P = 2 * np.pi
    pts = np.linspace(lo, lo + width, 4001)
    circ = np.abs(np.mod(pts - ref + np.pi, P) - np.pi)
    w = worst_distance(lo, lo + width, ref, P)
    assert circ.max() <= w + 1e-9 and w <= circ.max() + width / 4000 + 1e-9
    r = near(ref, lo, P)
    assert abs(r - lo) <= np.pi + 1e-9 and np.isclose(np.mod(r - ref + 1.0, P), 1.0)



def test_the_objective_measures_a_heading_round_the_circle():
    """A certified box across the seam (its heading 3.1 to 3.2, past pi) and a reference at -3.1: the heading's term
    is 0.083 (from 3.1 to 2 pi - 3.1), not the 6.3 the plain difference gives; a dim that does not wrap is unchanged."""
    from rrtguard.control.tier import Clock, Query, objective

    meas = MeasuredSet([0.0, 0.0, 3.15], [0.1, 0.1, 0.05], X, periodic=PER)
    q = Query(meas=meas, x_refs=np.array([[0.0, 0.0, -3.1]]), clock=Clock(0.0, None))
    box = Box([-0.2, -0.2, 3.1], [0.2, 0.2, 3.2])
    wraps = objective(_problem(), q, np.zeros((1, 2)), [box])
    plain = objective(_problem(periodic=()), q, np.zeros((1, 2)), [box])
    assert np.isclose(wraps, 0.4 + (2 * np.pi - 3.1) - 3.1) and np.isclose(plain, 0.4 + 6.3)
