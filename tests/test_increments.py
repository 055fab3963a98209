"""Nets that pass the state through (rrtguard.control.increments, issue 23 lever 7): the structure is detected from
the weights, the table's boxes hold every sampled next state, and the certificate uses them only at the table's
controls, never loosening a box."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rrtguard.boxes import Box
from rrtguard.control.certificate import certify_box
from rrtguard.control.increments import IncrementTable, cached_table, pass_through
from rrtguard.control.invariant_compute import control_grid
from rrtguard.control.invariant_image import Images
from rrtguard.control.problem import GuardProblem
from rrtguard.learning import load_shipped_car_model
from rrtguard.learning.car_model import car_domain
from rrtguard.learning.car_pwl import car_pwl_net
from rrtguard.model import ReluMLP, robot_net
from rrtguard.systems import CarKinematics

X, U = car_domain(eps_u=(0.0, 0.0))
EPS_U = np.array([0.01, np.deg2rad(0.5)])
GRID = control_grid(U, [3, 3])
NETS = {"8-4": load_shipped_car_model(), "pwl": car_pwl_net(CarKinematics(), 0.4, 0.3, 1.0)}


def _layers(net):
    return [(W.copy(), b.copy()) for W, b in net.layers]


@pytest.mark.parametrize("name", list(NETS))
def test_the_car_nets_pass_position_and_heading_through(name):
    P, T, inc = pass_through(NETS[name], X)
    assert P == (0, 1, 2) and T == (0, 1)
    rng = np.random.default_rng(0)
    x, u = X.sample(rng, 2000), U.sample(rng, 2000)
    np.testing.assert_allclose(inc.step(x, u), NETS[name].step(x, u) - x, atol=1e-12)
    # h ignores px, py
    y = x.copy()
    y[:, :2] = X.sample(rng, 2000)[:, :2]
    np.testing.assert_allclose(inc.step(y, u), inc.step(x, u), atol=1e-12)


def test_structure_is_detected_never_assumed():
    assert pass_through(robot_net(), Box([-50.0, -50.0], [50.0, 50.0])) is None   # ReLU(-x + 50): not a copy
    L = _layers(NETS["pwl"])
    n1 = L[0][0].shape[0] - 5
    L[1][0][0, n1] = 0.1                   # a learned neuron now reads px's copy: px is passed, not translated
    P, T, _ = pass_through(ReluMLP(L), X)
    assert 0 in P and T == (1,)
    assert IncrementTable.build(ReluMLP(L), X, U, EPS_U, GRID) is None   # two dims left: no table
    L = _layers(NETS["pwl"])
    L[0][1][n1 + 1] = 40.0                 # ReLU(py + 40) is not the identity for py in [-50, 50]
    P, T, _ = pass_through(ReluMLP(L), X)
    assert 1 not in P and 1 not in T


@settings(max_examples=25, deadline=None)
@given(st.sampled_from(list(NETS)), st.floats(-np.pi, np.pi - 0.01), st.floats(0.0, 0.5), st.floats(-48.0, 40.0),
       st.floats(0.0, 8.0), st.integers(0, len(GRID) - 1), st.integers(0, 2**31 - 1))
def test_table_boxes_hold_every_sampled_next_state(name, t0, tw, p0, pw, a, seed):
    net = NETS[name]
    table = IncrementTable.build(net, X, U, EPS_U, GRID, bins=64)
    lo = np.array([p0, p0 - 1.0, t0])
    hi = np.array([p0 + pw, p0 - 1.0 + pw, min(t0 + tw, np.pi)])
    tl, th = table.image(lo[:, None], hi[:, None], np.array([a]))
    rng = np.random.default_rng(seed)
    x = rng.uniform(lo, hi, (4000, 3))
    x[:8] = [[(lo, hi)[(k >> i) & 1][i] for i in range(3)] for k in range(8)]   # the corners
    uu = np.clip(GRID[a] + rng.uniform(-1, 1, (4000, 2)) * EPS_U, U.lower, U.upper)
    y = net.step(x, uu)
    assert np.all(y >= tl[:, 0] - 1e-12) and np.all(y <= th[:, 0] + 1e-12)   # y: the net in float


def test_images_use_the_table_and_the_certificate_agrees():
    """The search's boxes (Images) and the certificate's at a table control are the same; at another control the
    certificate's box is the plain one, bit for bit."""
    net = NETS["pwl"]
    ex = np.array([0.02, 0.02, 0.003])
    img = Images(net, X, U, ex, EPS_U)
    img.use_grid(GRID)
    assert img.table is not None
    table = cached_table(net, X, U, EPS_U, GRID)
    assert table is img.table
    plain = GuardProblem.build(net, X, U, ex, EPS_U)
    prob = plain.with_increments(table)
    lo, hi = np.array([0.0, 0.0, 2.9]), np.array([1.5, 1.5, 3.1])
    il, ih = img.image(lo[:, None], hi[:, None], np.array([4]))
    c = certify_box(prob, lo, hi, GRID[4])
    np.testing.assert_array_equal(c.box.lower, il[:, 0])
    np.testing.assert_array_equal(c.box.upper, ih[:, 0])
    p = certify_box(plain, lo, hi, GRID[4])
    assert np.all(c.box.lower >= p.box.lower) and np.all(c.box.upper <= p.box.upper)
    grow = lambda b: np.sum(b.width[:2] - (hi - lo)[:2])   # noqa: E731  (how much wider than the state box)
    assert grow(c.box) < 0.5 * grow(p.box)
    off = GRID[4] + np.array([0.1, 0.0])
    q, r = certify_box(prob, lo, hi, off), certify_box(plain, lo, hi, off)
    np.testing.assert_array_equal(q.box.lower, r.box.lower)
    np.testing.assert_array_equal(q.box.upper, r.box.upper)


def test_an_exact_net_keeps_its_interval_boxes():
    """The double integrator's net is exact under intervals; its table would only add the bins' overhang, so it is
    not used (the structure is still found)."""
    from rrtguard.model import double_integrator_net
    Xd, Ud = Box([0.0, -1.2], [4.0, 1.2]), Box([-1.0], [1.0])
    net = double_integrator_net()
    assert pass_through(net, Xd)[:2] == ((0,), (0,))
    assert IncrementTable.build(net, Xd, Ud, np.array([0.02]), control_grid(Ud, [9])) is None
    img = Images(net, Xd, Ud, np.array([0.002, 0.002]), np.array([0.02]))
    img.use_grid(control_grid(Ud, [9]))
    assert img.table is None
