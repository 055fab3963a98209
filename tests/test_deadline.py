"""The step's deadline (issue 24; ``control/ladder.py``): a tiny deadline on steps that take seconds returns in
time with a certified control or an honest timeout; with an invariant set a cut step applies C's witness, and the
true next state stays in C (sampled); a deadline with time to spare changes no answer.

Wall time: the ladder's clock is wall time, so a test of it is timed.  To stay meaningful on a loaded machine
the overshoot is measured in the process's own CPU time (time the scheduler took the process away counts for
nothing), against a slack of a certificate plus 3 ms for the pieces of work a clock check cannot split."""
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_guard_helpers import make_guard, random_problem, sample_trajectories

from rrtguard.boxes import Box
from rrtguard.control.certificate import certify_plan
from rrtguard.control.guard import SafetyGuard
from rrtguard.control.invariant import InvariantSet
from rrtguard.control.tiers.fallback import WITNESS
from rrtguard.control.tiers.grid import GRID
from rrtguard.measurement import MeasuredSet
from rrtguard.model import double_integrator_net

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])
SLACK = 0.003


def _timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    r = fn()
    return r, time.perf_counter() - w0, time.process_time() - c0


@settings(max_examples=20, **SETTINGS)
@given(seed=st.integers(0, 10**6), d=st.sampled_from([1e-3, 5e-3, 2e-2]), N=st.sampled_from([1, 3]),
       filtering=st.booleans())
def test_a_tiny_deadline_returns_in_time_certified_or_says_timeout(seed, d, N, filtering):
    """A 16-16 net (its full MILP at N = 3 takes seconds): within the deadline plus a certificate's time, the
    answer is a control the independent certificate passes (its sampled trajectories inside its boxes) or status
    timeout, marked as cut by the deadline."""
    p = random_problem(seed, 2, (16, 16), 2)
    u_nom = np.random.default_rng(seed).uniform(-1, 1, 2)
    for attempt in range(2):   # an overshoot must happen twice on a fresh guard to count (a busy machine's noise)
        g = make_guard(p, horizon=N, deadline=d)
        r, wall, cpu = _timed(lambda g=g: g.filter(p["y"], p["eps_y"], u_nom) if filtering else
                              g.solve(p["y"], p["eps_y"], p["x_ref"]))
        _, cert_s, _ = _timed(lambda g=g: certify_plan(g.problem, MeasuredSet(p["y"], p["eps_y"], p["X"]),
                                                       np.zeros((N, 2))))
        if min(wall, cpu) <= d + cert_s + SLACK:
            break
        assert attempt == 0, (wall, cpu, d, r.tier, r.message)
    if r.ok:
        certs = certify_plan(g.problem, MeasuredSet(p["y"], p["eps_y"], p["X"]), r.controls)
        assert len(certs) == len(r.controls) and certs[-1].ok
        for b, xs in zip(r.pred_boxes, sample_trajectories(p, r.controls, np.random.default_rng(seed)),
                         strict=True):
            assert np.all(b.contains(xs)) and all(b.is_disjoint(o) for o in p["obstacles"])
    else:
        assert r.status in ("timeout", "infeasible") and r.u is None
        if r.status == "timeout":
            assert r.deadline and "deadline" in r.message


@settings(max_examples=25, **SETTINGS)
@given(seed=st.integers(0, 10**6), N=st.sampled_from([1, 2]), hidden=st.sampled_from([(4,), (4, 3)]),
       n_obs=st.integers(0, 3))
def test_a_deadline_with_time_to_spare_changes_nothing(seed, N, hidden, n_obs):
    """The same status, controls and objective with a 60 s deadline as without one, marked exact alike."""
    p = random_problem(seed, 2, hidden, n_obs)
    a = make_guard(p, horizon=N).solve(p["y"], p["eps_y"], p["x_ref"])
    b = make_guard(p, horizon=N, deadline=60.0).solve(p["y"], p["eps_y"], p["x_ref"])
    assert a.status == b.status and a.exact == b.exact and not b.deadline
    if a.ok:
        assert np.array_equal(a.controls, b.controls) and a.objective == b.objective


# -- with an invariant set: the witness rung after the deadline -------------------------------------------------
X = Box([0.0, -1.2], [4.0, 1.2])
U = Box([-1.0], [1.0])
POST = Box([1.8, -0.3], [2.2, 0.3])
EPS_X, EPS_U, EPS_Y = np.array([0.002, 0.002]), np.array([0.02]), np.array([0.005, 0.01])
NET = double_integrator_net()


@pytest.fixture(scope="module")
def C() -> InvariantSet:
    return InvariantSet.compute(NET, X, U, EPS_X, EPS_U, EPS_Y, [POST], cells=(64, 32), controls=9, progress=False)


@pytest.mark.parametrize("N", [1, 3])
def test_a_cut_step_with_an_invariant_set_applies_the_witness_and_stays_in_c(C, N):
    """A deadline no solving rung fits in: the step applies a rung without a solver -- the set's grid controls (a
    one-step plan into C, scored) or a witness of C -- certified from the measured box, and from states in C, under
    every sampled measurement, actuator and model error, the true next state lies in C."""
    g = SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST], invariant=C, horizon=N, deadline=1e-9)
    rng = np.random.default_rng(0)
    cells = C.cell_boxes()
    n = 0
    for k in rng.choice(len(cells), 40, replace=False):
        x = cells[k].sample(rng, 1)[0]
        y = x + rng.uniform(-EPS_Y, EPS_Y)
        r = g.solve(y, EPS_Y, X.center)
        assert r.ok and r.tier in (GRID, WITNESS) and r.deadline, (r.status, r.message)
        meas = MeasuredSet(y, EPS_Y, X)
        assert certify_plan(g.problem, meas, r.controls)[-1].ok
        for _ in range(25):
            x0 = rng.uniform(meas.lower, meas.upper)
            u = U.clip_point(r.u + rng.uniform(-EPS_U, EPS_U))
            x1 = NET.step(x0, u) + rng.uniform(-EPS_X, EPS_X)
            assert r.box.contains(x1) and C.contains(x1) and not POST.contains(x1)
        n += 1
    assert n == 40
