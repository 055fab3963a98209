"""The control-invariant safe set (issue 16) on a 1-D double integrator with real inertia and walls.

x = (p, v), u = a in [-1, 1] m/s^2, dt = 0.1 s, v saturating at 1 m/s (``double_integrator_net``, exact), walls at
p = 0 and p = 4 (the edges of X) and a post in the middle of the floor at low speed.  The true system is the net
plus a disturbance |w_x| <= eps_x; measurements y = x + w_y, |w_y| <= eps_y; applied control u~ + w_u clipped to U.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rrtguard.boxes import Box
from rrtguard.control.guard import SafetyGuard
from rrtguard.control.invariant import InvariantSet, _free_volume
from rrtguard.model import ReluMLP, double_integrator_net

X = Box([0.0, -1.2], [4.0, 1.2])
U = Box([-1.0], [1.0])
POST = Box([1.8, -0.3], [2.2, 0.3])     # a post the slow states must keep clear of
EPS_X, EPS_U, EPS_Y = np.array([0.002, 0.002]), np.array([0.02]), np.array([0.005, 0.01])
NET = double_integrator_net()


@pytest.fixture(scope="module")
def C() -> InvariantSet:
    return InvariantSet.compute(NET, X, U, EPS_X, EPS_U, EPS_Y, [POST], cells=(64, 32), controls=9, progress=False)


@pytest.fixture(scope="module")
def guard(C) -> SafetyGuard:
    return SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST], invariant=C)


@pytest.fixture(scope="module")
def guard3(C) -> SafetyGuard:
    return SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST], invariant=C, horizon=3)


def true_step(x, u, rng):
    u_app = U.clip_point(u + rng.uniform(-EPS_U, EPS_U))
    return NET.step(x, u_app) + rng.uniform(-EPS_X, EPS_X)


def test_the_set_is_a_proper_nonempty_subset_of_the_free_cells(C):
    free = ~np.array([POST.intersect(b) is not None for b in
                      [Box(lo, hi) for lo, hi in zip(*_cells(C), strict=True)]])
    assert 0 < C.n_cells < free.sum()          # the fast states by the walls are gone, the rest stays
    assert not C.contains([3.9, 1.0]) and not C.contains([0.1, -1.0])   # no room left to brake
    assert C.contains([2.0, 0.8]) and C.contains([0.5, 0.0])
    assert not C.contains([2.0, 0.0])          # on the post
    assert 0.5 < C.volume_fraction < 1.0


def _cells(C):
    from rrtguard.control.invariant import _cell_bounds

    return _cell_bounds(C.edges, C.mask.shape)


def test_every_cell_passes_the_float64_certificate_and_a_broken_set_fails(C):
    assert C.verify(NET, U, EPS_X, EPS_U, [POST]) == []
    lo, hi = _cells(C)
    flat = C.mask.reshape(-1)
    # put back a removed fast cell next to the right wall, with a braking witness: it cannot be invariant
    k = int(np.flatnonzero(~flat & (lo[:, 0] > 3.5) & (lo[:, 1] > 0.6))[0])
    mask, wit = flat.copy(), C.witness.copy()
    mask[k], wit[k] = True, [-1.0]
    broken = InvariantSet(C.state_box, C.edges, mask.reshape(C.mask.shape), wit, C.separation, C.fp, C.eps_y,
                          C.free_volume)
    assert k in broken.verify(NET, U, EPS_X, EPS_U, [POST])
    # every free cell, unfiltered, is not invariant either
    everything = InvariantSet(C.state_box, C.edges, np.ones_like(C.mask), np.zeros((flat.size, 1)), C.separation,
                              C.fp, C.eps_y, C.free_volume)
    assert len(everything.verify(NET, U, EPS_X, EPS_U, [POST])) > 0


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cell=st.integers(0, 10**6), frac=st.tuples(st.floats(0, 1), st.floats(0, 1)),
       wy=st.tuples(st.floats(-1, 1), st.floats(-1, 1)), u_nom=st.floats(-1, 1), prior=st.booleans(),
       seed=st.integers(0, 2**31 - 1), horizon=st.sampled_from([1, 1, 3]))
def test_from_every_state_of_C_the_guard_keeps_the_next_state_in_C(C, guard, guard3, cell, frac, wy, u_nom, prior,
                                                                    seed, horizon):
    """At horizon 1 by the theorem; at horizon 3 every predicted box must lie in C, and when no such plan exists the
    guard falls back on its horizon-1 problem with C."""
    g = guard if horizon == 1 else guard3
    lo, hi = _cells(C)
    ks = np.flatnonzero(C.mask.reshape(-1))
    k = ks[cell % ks.size]
    x = lo[k] + np.array(frac) * (hi[k] - lo[k])
    rng = np.random.default_rng(seed)
    for _ in range(3):   # three steps: each one again from a state of C
        assert C.contains(x)
        y, ey = x + np.array(wy) * EPS_Y, EPS_Y
        if prior:   # a box known to hold x (as the wrapper's last certified box): the measured box shrinks
            p_lo = x - rng.uniform(0, 2 * EPS_Y)
            p_hi = x + rng.uniform(0, 2 * EPS_Y)
            m_lo, m_hi = np.maximum(y - ey, p_lo), np.minimum(y + ey, p_hi)
            y, ey = (m_lo + m_hi) / 2, np.nextafter((m_hi - m_lo) / 2, np.inf) + 2 * np.spacing(np.abs(y))
        res = g.filter(y, ey, [u_nom])
        assert res.ok, res.message
        assert all(C.contains(b.lower) and C.contains(b.upper) for b in res.pred_boxes)
        nxt = np.array([true_step(x, res.u, rng) for _ in range(8)])
        assert np.all(C.contains(nxt))
        assert np.all(res.box.contains(nxt))
        x = nxt[0]


def test_an_exit_seeking_policy_stays_in_C_for_2000_steps(C, guard):
    gym = pytest.importorskip("gymnasium")
    from rrtguard.gym import SafetyFilterWrapper

    class Rail(gym.Env):
        def __init__(self):
            self.observation_space = gym.spaces.Box(X.lower, X.upper, dtype=np.float64)
            self.action_space = gym.spaces.Box(U.lower, U.upper, dtype=np.float64)

        def reset(self, seed=None, options=None):
            super().reset(seed=seed)
            self.x = np.array([1.0, 0.0])
            return self.x + self.np_random.uniform(-EPS_Y, EPS_Y), {}

        def step(self, u):
            self.x = true_step(self.x, np.asarray(u, float), self.np_random)
            return self.x + self.np_random.uniform(-EPS_Y, EPS_Y), 0.0, False, False, {}

    env = SafetyFilterWrapper(Rail(), guard, EPS_Y)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(3)
    target = 4.0
    for t in range(2000):
        if t % 200 == 0:
            target = 4.0 - target                      # full speed at one wall, then at the other
        u_nom = np.array([1.0 if target > obs[0] else -1.0]) if rng.random() > 0.1 else rng.uniform(-1, 1, 1)
        obs, _, _, _, info = env.step(u_nom)
        assert not info["rrtguard"]["fallback"], info["rrtguard"]["status"]
        assert C.contains(env.unwrapped.x), (t, env.unwrapped.x)


def test_without_C_the_same_policy_runs_out_of_certified_controls():
    """The contrast: the plain horizon-1 guard lets the policy reach speed next to the wall."""
    g = SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST])
    rng = np.random.default_rng(0)
    x, infeasible = np.array([1.0, 0.0]), 0
    for _ in range(100):
        res = g.filter(x + rng.uniform(-EPS_Y, EPS_Y), EPS_Y, [1.0])
        if not res.ok:
            infeasible += 1
            break
        x = true_step(x, res.u, rng)
    assert infeasible == 1


def test_save_load_and_refuse_another_model(C, tmp_path):
    path = tmp_path / "c.npz"
    C.save(path)
    D = InvariantSet.load(path)
    assert np.array_equal(D.mask, C.mask) and D.fp == C.fp and D.separation == C.separation
    pts = X.sample(np.random.default_rng(1), 500)
    assert np.array_equal(D.contains(pts), C.contains(pts))
    assert D.verify(NET, U, EPS_X, EPS_U, [POST]) == []
    other = ReluMLP([(W * 1.01, b) for W, b in NET.layers])
    with pytest.raises(ValueError, match="another model"):
        SafetyGuard(other, X, U, EPS_X, EPS_U, invariant=D)
    with pytest.raises(ValueError, match="another eps x"):
        SafetyGuard(NET, X, U, EPS_X * 2, EPS_U, invariant=D)
    with pytest.raises(ValueError, match="another state box"):
        SafetyGuard(NET, Box([0.0, -1.2], [4.5, 1.2]), U, EPS_X, EPS_U, invariant=D)
    with pytest.raises(ValueError, match="nope.npz: invariant file not found"):
        InvariantSet.load(tmp_path / "nope.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="bad.npz: not a valid invariant file"):
        InvariantSet.load(tmp_path / "bad.npz")


def test_complement_boxes_tile_X_minus_C(C):
    comp = C.complement_boxes()
    assert len(comp) < (~C.mask).sum()         # merged
    vol = sum(float(np.prod(b.width)) for b in comp)
    assert vol == pytest.approx(float(np.prod(X.width)) - C.volume)
    pts = X.sample(np.random.default_rng(2), 4000)
    in_comp = np.any([b.contains(pts) for b in comp], axis=0)
    interior = np.all([np.any([(pts > b.lower).all(1) & (pts < b.upper).all(1) for b in comp], axis=0)], axis=0)
    assert np.all(C.contains(pts) | in_comp)
    assert not np.any(C.contains(pts) & interior)


def test_free_volume_is_exact_with_overlaps():
    Xb = Box([0.0, 0.0], [4.0, 2.0])
    a, b = Box([1.0, 0.0], [2.0, 1.0]), Box([1.5, 0.5], [3.0, 3.0])   # overlap 0.25, b sticks out of X
    lo, hi = np.stack([a.lower, b.lower]), np.stack([a.upper, b.upper])
    assert _free_volume(Xb, lo, hi) == pytest.approx(8.0 - (1.0 + 1.5 * 1.5 - 0.25))


def test_bad_input_is_a_value_error():
    with pytest.raises(ValueError, match="eps_y"):
        InvariantSet.compute(NET, X, U, EPS_X, EPS_U, [-0.1, 0.0], progress=False)
    with pytest.raises(ValueError, match="cells"):
        InvariantSet.compute(NET, X, U, EPS_X, EPS_U, EPS_Y, cells=0, progress=False)
    with pytest.raises(ValueError, match="model"):
        InvariantSet.compute(NET, Box([0.0], [1.0]), U, [0.0], EPS_U, [0.0], progress=False)
    with pytest.raises(ValueError, match="max_iter"):
        InvariantSet.compute(NET, X, U, EPS_X, EPS_U, EPS_Y, max_iter=0, progress=False)
    with pytest.raises(ValueError, match="invariant must be an InvariantSet"):
        SafetyGuard(NET, X, U, EPS_X, EPS_U, invariant="c.npz")
