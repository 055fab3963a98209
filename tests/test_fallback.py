"""The shifted-tail fallback (recursive feasibility for N - 1 steps): after a solved step with horizon N, the
last plan's remaining controls, re-certified from any new measurement intersected with the certified box,
always pass -- checked by sampling true states, new measurements and the continuation's true trajectories."""
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from test_guard_helpers import make_guard, random_problem

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _true_step(p, x, u, rng):
    w_u = rng.uniform(-p["eps_u"], p["eps_u"], size=x.shape[:-1] + (u.size,))
    applied = np.clip(u + w_u, p["U"].lower, p["U"].upper)
    return p["model"].step(x, applied) + rng.uniform(-p["eps_x"], p["eps_x"], size=x.shape)


@settings(max_examples=25, **SETTINGS)
@given(seed=st.integers(0, 10**6), horizon=st.sampled_from([2, 3]), hidden=st.sampled_from([(4,), (5, 3)]))
def test_shifted_tail_always_recertifies_and_holds(seed, horizon, hidden):
    p = random_problem(seed, 2, hidden, 2)
    g = make_guard(p, horizon=horizon)
    r = g.solve(p["y"], p["eps_y"], p["x_ref"])
    assume(r.ok)  # the claim is about the step after a solved one (about 97 % of these random problems)
    rng = np.random.default_rng(seed)
    lo = np.maximum(p["X"].lower, p["y"] - p["eps_y"])
    hi = np.minimum(p["X"].upper, p["y"] + p["eps_y"])
    x1 = _true_step(p, rng.uniform(lo, hi, size=(200, 2)), r.u, rng)
    assert np.all(r.box.contains(x1))
    for x in x1[:20]:   # a new measurement of each true state, anywhere its noise bound allows
        y1 = x + rng.uniform(-p["eps_y"], p["eps_y"])
        kept = g.recertify(y1, p["eps_y"], r.controls[1:], prior=r.box)
        assert kept.ok, kept.message                      # the claim: a certified continuation exists
        for b_new, b_old in zip(kept.pred_boxes, r.pred_boxes[1:]):
            assert b_old.contains_box(b_new)              # inside the old plan's boxes (monotone propagation)
        xs = np.repeat(x[None], 100, axis=0)
        for u, b in zip(kept.controls, kept.pred_boxes):  # and the continuation's true states stay in its boxes
            xs = _true_step(p, xs, u, rng)
            assert np.all(b.contains(xs))


def test_recertify_rejects_what_fails_and_bad_input():
    for seed in range(50):   # the first random problem with a solution
        p = random_problem(seed, 2, (4,), 0)
        g = make_guard(p, horizon=2)
        r = g.solve(p["y"], p["eps_y"], p["x_ref"])
        if r.ok:
            break
    assert r.ok
    far = p["X"].upper + 10.0          # a measurement outside X: no box, no certificate
    assert g.recertify(far, p["eps_y"], r.controls[1:]).status == "uncertified"
    with pytest.raises(ValueError, match="recertify"):
        g.recertify(p["y"], p["eps_y"], np.zeros((3, 2)))   # longer than the horizon
