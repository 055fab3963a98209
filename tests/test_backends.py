"""The backend registry (``control/backends``): the built-in backends and their capabilities, a new backend that
is one class registering itself, clear errors for unknown or missing ones, and SCIP (the second MIP solver)
against HiGHS on random guard steps: the same status and optimum."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_guard_helpers import make_guard, random_problem

from rrtguard.control.backends import Backend, Capabilities, backend_class, backend_names, make_backend, register
from rrtguard.control.backends.highs import HighsBackend

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])
HAVE_SCIP = backend_class("highs").is_installed() and "scip" in backend_names(installed=True)


def test_builtin_backends_and_capabilities():
    names = backend_names()
    assert {"highs", "bnb", "cvxpy", "scip"} <= set(names)
    assert backend_class("highs").capabilities.incremental and backend_class("highs").capabilities.incumbent
    assert backend_class("cvxpy").capabilities.fixed_layout and not backend_class("bnb").capabilities.fixed_layout
    with pytest.raises(ValueError, match=r"backend must be one of \("):
        backend_class("gurobi")
    with pytest.raises(ValueError, match="SafetyGuard: backend must be one of"):
        make_guard(random_problem(1), backend="gurobi")


def test_a_new_backend_is_one_registered_class():
    """A backend defined outside the package (here: HiGHS behind a counter) registers itself and serves a guard's
    MILP rung; its answers are the built-in backend's."""
    calls = []

    @register
    class Counting(Backend):
        name = "counting-test"
        capabilities = Capabilities(mip=True, lp=True)
        requires = "highspy"

        def __init__(self, options=None, template=None):
            super().__init__(options)
            self.inner = HighsBackend(options)

        def solve(self, milp, hint=None, time_limit=None):
            calls.append(milp.n_col)
            return self.inner.solve(milp, hint, time_limit)

    assert "counting-test" in backend_names() and isinstance(make_backend("counting-test"), Counting)
    p = random_problem(3, 2, (4, 3), 2)
    a = make_guard(p, backend="counting-test", vertex=False).solve(p["y"], p["eps_y"], p["x_ref"])
    b = make_guard(p, vertex=False).solve(p["y"], p["eps_y"], p["x_ref"])
    assert calls and a.status == b.status and (not a.ok or abs(a.objective - b.objective) < 1e-9)


def test_a_backend_whose_solver_is_missing_says_which_package():
    @register
    class Missing(Backend):
        name = "missing-test"
        requires = "no_such_solver_package"

    with pytest.raises(ValueError, match="needs the package 'no_such_solver_package'"):
        make_guard(random_problem(1), backend="missing-test")


@pytest.mark.skipif(not HAVE_SCIP, reason="pyscipopt is not installed (pip install 'rrtguard[scip]')")
@settings(max_examples=25, **SETTINGS)
@given(seed=st.integers(0, 10**6), hidden=st.sampled_from([(3,), (4, 3)]), n_obs=st.integers(0, 3),
       N=st.sampled_from([1, 2]), filtering=st.booleans())
def test_scip_agrees_with_highs(seed, hidden, n_obs, N, filtering):
    """The full MILP through SCIP and through HiGHS: the same status and optimum (to 1e-6 relative), both
    certified."""
    p = random_problem(seed, 2, hidden, n_obs)
    u_nom = np.random.default_rng(seed).uniform(-1, 1, 2)
    out = []
    for backend in ("highs", "scip"):
        g = make_guard(p, horizon=N, backend=backend, vertex=False)
        out.append(g.filter(p["y"], p["eps_y"], u_nom) if filtering else g.solve(p["y"], p["eps_y"], p["x_ref"]))
    h, s = out
    assert h.status == s.status, (h.message, s.message)
    if h.ok:
        assert abs(h.objective - s.objective) <= 1e-6 * max(1.0, abs(h.objective)), (h.objective, s.objective)
        assert s.certificate.ok and s.tier == "MILP"


@pytest.mark.skipif(not HAVE_SCIP, reason="pyscipopt is not installed (pip install 'rrtguard[scip]')")
@settings(max_examples=15, **SETTINGS)
@given(seed=st.integers(0, 10**6), n_obs=st.integers(0, 3))
def test_the_trust_regions_lps_and_milps_through_scip(seed, n_obs):
    """The rungs are solver-neutral: the phase / symbolic LPs (lp_backend) and the region's MILPs (region_backend)
    through SCIP give HiGHS's status and objective around the same hint."""
    p = random_problem(seed, 2, (4, 3), n_obs)
    hint = np.random.default_rng(seed).uniform(-1, 1, (2, 2))
    out = [make_guard(p, horizon=2, lp_backend=b, region_backend=b).solve(p["y"], p["eps_y"], p["x_ref"], hint=hint,
                                                                          trust=0.2, full=False)
           for b in ("highs", "scip")]
    h, s = out
    assert h.status == s.status, (h.message, s.message)
    if h.ok:
        assert abs(h.objective - s.objective) <= 1e-6 * max(1.0, abs(h.objective)) and s.tier == h.tier


def test_a_time_limit_is_per_call_not_a_total_over_the_backends_life():
    """HiGHS 1.16 measures an LP's time_limit on the object's clock, which runs across every run() and is never
    reset: a backend that passed the call's limit as is stopped every LP at once after that much LP time in total
    (under a 100 ms deadline the unicycle's phase LPs all timed out after a few steps).  The same LP (a horizon-3
    step MILP relaxed) under a limit of a few solves' time, again and again until together they ran past three
    limits: optimal every time, the same objective; and a MILP's limit still stops that MILP (HiGHS times a MIP
    from its own start)."""
    import dataclasses
    import time

    from rrtguard.control.backends import SolverOptions

    p = random_problem(7, 2, (16, 16), 0)
    g = make_guard(p, horizon=3)
    milp = g.ladder.tier("MILP").step
    meas = g.query(p["y"], p["eps_y"], p["x_ref"]).meas
    data = milp.assemble(milp.step_data(meas.lower, meas.upper, np.tile(p["x_ref"], (3, 1)), None)[0], False)
    lp = dataclasses.replace(data, integer=np.zeros_like(data.integer))
    b = make_backend("highs", SolverOptions(time_limit=None))
    first, one = b.solve(lp), 0.0
    assert first.status == "optimal"
    for _ in range(3):                     # the slowest of a few solves: a loaded machine must not fail the test
        t0 = time.perf_counter()
        b.solve(lp)
        one = max(one, time.perf_counter() - t0)
    limit = 4 * one + 0.005
    for n in range(1000):                  # until the solves together ran well past one call's limit
        out = b.solve(lp, time_limit=limit)
        assert out.status == "optimal", out.message
        assert abs(out.objective - first.objective) <= 1e-9 * (1 + abs(first.objective))
        if n >= 40 and b.h.getRunTime() > 3 * limit:
            break
    assert b.h.getRunTime() > 3 * limit
    t0 = time.perf_counter()
    out = b.solve(data, time_limit=0.02)   # this MILP takes far longer than 20 ms
    assert out.status == "timeout" and time.perf_counter() - t0 < 0.5
