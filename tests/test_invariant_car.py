"""The car's k-step set with the increment table (issue 23): the hand-built car net passes the state through, the
search and the certificate use the table's boxes, and the theorem holds by sampling on the true kinematic car.

A 40 m square with a 4 m post, the heading wrapped; the car cannot stop (v >= 2 m/s) and turns on a 7.3 m radius
at full lock, so it must circle for ever inside C."""
from __future__ import annotations

import numpy as np
import pytest
from invariant_rollouts import rollouts

import rrtguard.control.increments as increments
from rrtguard.boxes import Box
from rrtguard.control.guard import SafetyGuard
from rrtguard.control.invariant import InvariantSet
from rrtguard.control.invariant_image import Images
from rrtguard.learning.car_pwl import car_pwl_net
from rrtguard.periodic import contains_mod, crosses_seam, wrap_point
from rrtguard.systems import CarKinematics

CAR = CarKinematics()
NET = car_pwl_net(CAR)
X = Box([-20.0, -20.0, -np.pi], [20.0, 20.0, np.pi])
U = Box([2.0, -0.6], [5.0, 0.6])
EPS_X = np.array([0.0036, 0.0037, 0.0009])   # above the net's rigorous bound (0.0035, 0.0036, 0.0009)
EPS_U = np.array([0.01, np.deg2rad(0.5)])
EPS_Y = np.array([0.02, 0.02, 0.002])
POST = Box([-2.0, -2.0, -np.pi], [2.0, 2.0, np.pi])


@pytest.fixture(scope="module")
def C():
    old = increments.DEFAULT_BINS
    increments.DEFAULT_BINS = 256      # a coarser table: the test's set in half a minute
    try:
        yield InvariantSet.compute(NET, X, U, EPS_X, EPS_U, EPS_Y, [POST], cells=(24, 24, 24), controls=3, steps=10,
                                   periodic=(2,), progress=False)
    finally:
        increments.DEFAULT_BINS = old


def wrap(x):
    return wrap_point(x, X, (2,))


def test_the_set_uses_the_table_and_holds_half_the_square(C):
    img = Images(NET, X, U, EPS_X, EPS_U, (2,))
    img.use_grid(C.controls)
    assert img.table is not None and img.table.T == (0, 1)
    assert C.volume_fraction > 0.4
    assert C.contains([-15.0, 0.0, np.pi / 2]) and not C.contains([0.0, 0.0, 0.0])
    assert C.verify(NET, U, EPS_X, EPS_U, [POST]) == []


@pytest.mark.parametrize("mode", ["uniform", "corners"])
def test_the_theorem_on_the_true_car(C, mode):
    """States sampled in C, measurements anywhere within eps_y, the true kinematic car (its gap to the net is within
    eps_x): never out of certified controls, never unsafe, inside every certified box, back in C within k steps,
    for 300 steps (60 m, several laps)."""
    rng = np.random.default_rng(3 if mode == "uniform" else 4)
    truth = lambda x, u, wx: CAR.step(x, u)   # noqa: E731
    out = rollouts(C, NET, X, U, EPS_X, EPS_U, EPS_Y, [POST], rng, 6, 300, mode=mode, truth=truth, wrap=wrap)
    assert out["none"] == 0 and out["unsafe"] == 0 and out["outside_box"] == 0 and out["late"] == 0, out
    assert out["steps"] == 6 * 300 and out["witness"] > 0


def _guard_rollouts(C, guard, rng, n_starts, n_steps, only=None):
    """The guard's own loop on the true car from states of C: measurements anywhere within eps_y, the last certified
    box as prior, the last plan's tail as hint, a random nominal control; the true heading taken modulo 2 pi."""
    c_lo, c_hi = C.cells.bounds()
    ids = np.flatnonzero(C.alive)
    out = {"steps": 0, "none": 0, "unsafe": 0, "outside_box": 0, "late": 0, "seam": 0}
    for _ in range(n_starts):
        k = ids[rng.integers(ids.size)]
        x, prior, tail, since_c = rng.uniform(c_lo[k], c_hi[k]), None, None, 0
        for _ in range(n_steps):
            y = x + rng.uniform(-1, 1, 3) * EPS_Y
            r = guard.filter(y, EPS_Y, U.clip_point(rng.uniform(U.lower, U.upper)), prior,
                             hint=None if tail is None or not len(tail) else tail, only=only)
            out["steps"] += 1
            if not r.ok:
                out["none"] += 1
                break
            x_old, x = x, wrap(CAR.step(x, U.clip_point(r.u + rng.uniform(-1, 1, 2) * EPS_U)))
            out["seam"] += int(abs(x[2] - x_old[2]) > np.pi)   # the true heading went through +-pi
            out["outside_box"] += int(not contains_mod(r.box, x, X, (2,)))
            out["unsafe"] += int(not X.contains(x) or POST.contains(x))
            since_c = 0 if C.contains(x) else since_c + 1
            out["late"] += int(since_c > C.steps)
            prior, tail = r.box, r.controls[1:]
    return out


def test_the_guard_wraps_the_heading_of_a_set_that_does(C):
    """Online, with the set's heading wrapped: the guard's measured box, its certificate and its fallbacks (the shifted
    tail, C's witnesses) cross theta = pi, so the car circles for good; the same counts as the theorem's policy.
    (The cheap rungs alone: they are the ones a step across the seam has; the solving rungs at the last test.)"""
    from rrtguard.control.tiers.fallback import TAIL, WITNESS

    guard = SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST], invariant=C)
    assert guard.problem.periodic == (2,)
    out = _guard_rollouts(C, guard, np.random.default_rng(5), 4, 300, only=[TAIL, WITNESS])
    assert out["none"] == 0 and out["unsafe"] == 0 and out["outside_box"] == 0 and out["late"] == 0, out
    assert out["seam"] >= 4, out   # the runs did cross the seam, again and again


def test_the_full_ladder_near_the_seam(C):
    """The solving rungs too (a deadline cuts the MILP; its candidates go through the same periodic certificate):
    a run from a state heading west, beside the seam."""
    guard = SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST], invariant=C, deadline=0.05)
    out = _guard_rollouts(C, guard, np.random.default_rng(6), 1, 60)
    assert out["none"] == 0 and out["unsafe"] == 0 and out["outside_box"] == 0 and out["late"] == 0, out


def test_the_grid_rung_is_the_brute_force_best_across_the_seam(C):
    """The grid rung on the wrapped set, from states of C heading about +-pi (measured boxes across the seam among
    them) toward random references and filtering random controls: its lower bounds (the circular distance in the
    heading) hold and its answer is the brute-force best."""
    from test_grid_tier import brute_force_check

    from rrtguard.control.tiers.grid import GRID

    guard = SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST], invariant=C)
    rng = np.random.default_rng(8)
    ys = []
    while len(ys) < 30:
        near = 0.0015 if len(ys) < 10 else 0.3   # the first ten measured boxes cross the seam
        x = np.r_[rng.uniform(X.lower[:2], X.upper[:2]), np.pi + rng.uniform(-near, near)]
        if C.contains(wrap(x)):
            ys.append(wrap(x + rng.uniform(-1, 1, 3) * EPS_Y))
    refs = [np.r_[rng.uniform(X.lower[:2], X.upper[:2]), rng.uniform(-np.pi, np.pi)] for _ in ys]
    brute_force_check(guard, [guard.query(y, EPS_Y, r) for y, r in zip(ys, refs, strict=True)],
                      lambda q: guard.solve(q.meas.y, EPS_Y, q.x_refs[0], only=[GRID]))
    u_noms = [rng.uniform(U.lower, U.upper) for _ in ys]
    brute_force_check(guard, [guard.query(y, EPS_Y, u_nominal=u, where="guard.filter") for y, u in zip(ys, u_noms,
                                                                                                        strict=True)],
                      lambda q: guard.filter(q.meas.y, EPS_Y, q.u_nom, only=[GRID]))
    seam = [crosses_seam(m.lower, m.upper, X, (2,)) for m in (guard.query(y, EPS_Y, refs[0]).meas for y in ys)]
    assert sum(seam) >= 5, seam


def test_a_reference_across_the_seam_is_near_not_a_turn_away(C):
    """The car heading just below pi, its reference just past it (written -pi + 0.03), both in C: the step's
    objective counts the heading error round the circle (0.08 rad, not 2 pi - 0.08) and the guard steers the short
    way (never right, toward smaller headings), with its full ladder and with the grid alone."""
    from rrtguard.control.tiers.grid import GRID

    guard = SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST], invariant=C)
    rng = np.random.default_rng(9)
    found = 0
    while found < 5:
        x = np.r_[rng.uniform(X.lower[:2], X.upper[:2]), np.pi - 0.05]
        ref = np.r_[x[:2] + [-1.0, 0.0], -np.pi + 0.03]
        if not (C.contains(x) and C.contains(wrap(ref))):
            continue
        found += 1
        for only in (None, [GRID]):
            r = guard.solve(x, EPS_Y, ref, only=only)
            assert r.ok and r.u[1] >= 0, (r.tier, r.u)   # not right, the long way round (-0.6)
            assert r.objective < 4.0, r.objective   # the heading's term is about 0.1, not 6.2


class _CarEnv:
    """A Gymnasium env of the true kinematic car in the square, its heading kept in [-pi, pi); the observation is
    the state plus noise within eps_y."""

    def __new__(cls, C, seed):
        import gymnasium as gym

        class Env(gym.Env):
            observation_space = gym.spaces.Box(-np.inf, np.inf, (3,))
            action_space = gym.spaces.Box(U.lower.astype(np.float32), U.upper.astype(np.float32))

            def reset(self, *, seed=None, options=None):
                super().reset(seed=seed)
                c_lo, c_hi = C.cells.bounds()
                ids = np.flatnonzero(C.alive)
                k = ids[self.np_random.integers(ids.size)]
                self.x = self.np_random.uniform(c_lo[k], c_hi[k])
                return self._obs(), {}

            def _obs(self):
                return self.x + self.np_random.uniform(-1, 1, 3) * EPS_Y

            def step(self, u):
                w = self.np_random.uniform(-1, 1, 2) * EPS_U
                x_old, self.x = self.x, wrap(CAR.step(self.x, U.clip_point(np.asarray(u, float) + w)))
                self.crossed = abs(self.x[2] - x_old[2]) > np.pi
                unsafe = not X.contains(self.x) or POST.contains(self.x)
                return self._obs(), 0.0, False, False, {"unsafe": unsafe}

        return Env()


def test_the_gymnasium_wrapper_with_a_wrapping_set_sees_no_breach_at_the_seam(C):
    """The wrapper's breach check wraps as the guard does: a policy that turns left at random speeds (the heading
    through +-pi lap after lap), no step counted as a breach, none unsafe, every step certified (the cheap rungs:
    those a step across the seam has)."""
    from rrtguard.control.tiers.fallback import TAIL, WITNESS
    from rrtguard.control.tiers.grid import GRID
    from rrtguard.gym import SafetyFilterWrapper

    guard = SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST], invariant=C)
    guard.ladder.tiers = [t for t in guard.ladder.tiers if t.name in (GRID, TAIL, WITNESS)]
    env = SafetyFilterWrapper(_CarEnv(C, 0), guard, EPS_Y, on_infeasible="nominal")
    rng = np.random.default_rng(7)
    env.reset(seed=7)
    crossed = 0
    for _ in range(400):
        _, _, _, _, info = env.step([rng.uniform(2.0, 5.0), 0.6])
        assert info["rrtguard"]["status"] == "optimal" and not info["unsafe"], info["rrtguard"]
        crossed += int(env.unwrapped.crossed)
    assert env.breaches == 0 and crossed >= 2
    # a prior that runs past pi and a state just past -pi are the same heading: no breach; the far side is one
    x = np.array([-15.0, 0.0, 3.15 - 2 * np.pi])
    env.unwrapped.x = x
    for theta, breach in ((3.15 - 2 * np.pi, False), (0.0, True)):
        env._prior, env._tail = Box([-15.2, -0.2, 3.12], [-14.8, 0.2, 3.17]), None
        env.unwrapped.x = np.array([-15.0, 0.0, theta])
        env._obs = env.unwrapped._obs()
        _, rec = env.filter([3.0, 0.0])
        assert rec["breach"] is breach, (theta, rec)
