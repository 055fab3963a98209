"""Steps that break the invariant set's assumption A2 (issue 23): a measurement bound eps_y wider than C's eps_y in
some dimension.  The guard still certifies every step; the closed loop (summary.json, runs.jsonl, the command's
line) and the Gymnasium wrapper count them, each against an independent count of the eps_y actually reported, and
never count a bound equal to C's (read back, or off by float rounding) nor anything without C."""
import json

import numpy as np
import pytest
from conftest import map_text, write_map

from rrtguard.boxes import Box
from rrtguard.cli import main
from rrtguard.control.guard import SafetyGuard
from rrtguard.control.invariant import InvariantSet
from rrtguard.localization import BoxSensor, Measurement
from rrtguard.model import double_integrator_net
from rrtguard.systems import load_scenario, make_platform
from rrtguard.systems.robot import RobotPlatform
from rrtguard.tracking import track


class WiderSensor(BoxSensor):
    """The robot's box sensor, every ``every``-th measurement reporting its bound ``factor`` times wider in the
    second dimension only.  The noise stays within the map's eps_y, so a wider bound is still a true one."""

    def __init__(self, eps_y, factor=1.4, every=3):
        super().__init__(eps_y)
        self.factor, self.every, self.n = factor, every, 0

    def measure(self, x_true, rng, draw, prior=None):
        m = super().measure(x_true, rng, draw, prior)
        self.n += 1
        if self.n % self.every:
            return m
        ey = m.eps_y.copy()
        ey[1] *= self.factor
        return Measurement(m.y, ey, m.info)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """The small room with [guard] invariant: C computed for the map's own eps_y."""
    folder = tmp_path_factory.mktemp("a2")
    text = map_text("small_room.toml").replace("[guard]\n", '[guard]\ninvariant = "c.npz"\n')
    path = write_map(folder, text)
    p = make_platform(load_scenario(path), planner={"time_limit": 30})
    sc = p.scenario
    C = InvariantSet.compute(p.model, sc.state_box, sc.control_box, p.eps_x, p.eps_u, sc.eps_y, p.guard_obstacles,
                             cells=55, controls=5, progress=False)
    C.save(folder / "c.npz")
    return path


def _wider_steps(trace, eps_y) -> int:
    """The applied steps whose reported eps_y exceeds ``eps_y`` somewhere, counted from the trace itself."""
    return sum(bool(np.any(np.asarray(r["eps_y"]) > eps_y)) for r in trace)


def test_breaks_a2_compares_per_dimension_with_a_tiny_relative_cushion(room):
    C = InvariantSet.load(room.parent / "c.npz")
    e = C.eps_y
    assert not C.breaks_a2(e) and not C.breaks_a2(e * (1 + 1e-12)) and not C.breaks_a2(e / 2)
    assert C.breaks_a2(e * [1.0, 1 + 1e-6]) and C.breaks_a2(e * [1.5, 0.5])   # one dimension is enough
    with pytest.raises(ValueError, match="breaks_a2: eps_y"):
        C.breaks_a2(e[:1])


def test_plan_and_track_counts_the_steps_measured_wider_than_C(room, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(RobotPlatform, "make_sensor", classmethod(lambda cls, sc: WiderSensor(sc.eps_y)))
    out = tmp_path / "run"
    assert main(["--quiet", "plan-and-track", str(room), "--out", str(out), "--seed", "1"]) == 0
    cap = capsys.readouterr()
    summary = json.loads((out / "summary.json").read_text())
    trace = json.loads((out / "trace.json").read_text())
    n = _wider_steps(trace, InvariantSet.load(room.parent / "c.npz").eps_y)
    assert 0 < n < len(trace) and summary["a2_broken_steps"] == n
    assert summary["reached_goal"] and summary["collisions"] == 0 and summary["box_escapes"] == 0
    assert f"{n} steps measured wider than C's eps_y" in cap.out
    warn = [line for line in cap.err.splitlines() if "eps_y was exceeded" in line]
    assert len(warn) == 1 and f"on {n} step(s)" in warn[0]


def test_a_bound_equal_to_Cs_and_any_run_without_C_count_nothing(room):
    p = make_platform(load_scenario(room), planner={"time_limit": 30})
    ref = p.plan(seed=1).reference
    C = p.invariant
    # half the steps report C's eps_y exactly, the others 1e-12 wider: float rounding, not a wider sensor
    p.sensor = WiderSensor(p.scenario.eps_y, factor=1 + 1e-12, every=2)
    tr = track(p, ref, seed=1, max_steps=400)
    assert tr.reached_goal and tr.steps > 0 and tr.a2_broken_steps == 0
    assert 0 < _wider_steps(tr.trace_json(), C.eps_y) < tr.steps   # the trace does show the rounded-up bound
    p.sensor = WiderSensor(p.scenario.eps_y)
    tr = track(p, ref, seed=1, max_steps=400, guard=p.make_guard(invariant=None))
    assert _wider_steps(tr.trace_json(), C.eps_y) > 0 and tr.a2_broken_steps == 0   # no C: no A2 to break


def test_the_campaign_records_and_sums_them(room, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(RobotPlatform, "make_sensor", classmethod(lambda cls, sc: WiderSensor(sc.eps_y)))
    out = tmp_path / "c"
    assert main(["--quiet", "campaign", str(room), "--seeds", "2", "--disturbance", "uniform", "--workers", "1",
                 "--out", str(out)]) == 0
    err = capsys.readouterr().err
    runs = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    total = json.loads((out / "campaign.json").read_text())
    assert len(runs) == 2 and all(0 < r["a2_broken_steps"] < r["steps"] for r in runs)
    n = sum(r["a2_broken_steps"] for r in runs)
    assert total["a2_broken_steps"] == n and total["by_map"][str(room)]["a2_broken_steps"] == n
    assert f"C's eps_y was exceeded on {n} step(s)" in err


# -- the Gymnasium wrapper: a 1-D double integrator between walls (as tests/test_invariant.py) -----------------
X = Box([0.0, -1.2], [4.0, 1.2])
U = Box([-1.0], [1.0])
EPS_X, EPS_U, EPS_Y = np.array([0.002, 0.002]), np.array([0.02]), np.array([0.005, 0.01])
NET = double_integrator_net()


def _filtered(guard, widths):
    """The wrapper over a rail between walls, one step per entry of ``widths`` (the factor on C's eps_y in the speed
    that step's eps_y(obs) reports), a gentle policy toward the middle: (the wrapper, the reported bounds, the
    flags ``info["rrtguard"]["a2_broken"]``)."""
    gym = pytest.importorskip("gymnasium")
    from rrtguard.gym import SafetyFilterWrapper

    class Rail(gym.Env):
        observation_space = gym.spaces.Box(X.lower, X.upper, dtype=np.float64)
        action_space = gym.spaces.Box(U.lower, U.upper, dtype=np.float64)

        def reset(self, seed=None, options=None):
            super().reset(seed=seed)
            self.x = np.array([1.0, 0.0])
            return self.x + self.np_random.uniform(-EPS_Y, EPS_Y), {}

        def step(self, u):
            u = U.clip_point(np.asarray(u, float) + self.np_random.uniform(-EPS_U, EPS_U))
            self.x = NET.step(self.x, u) + self.np_random.uniform(-EPS_X, EPS_X)
            return self.x + self.np_random.uniform(-EPS_Y, EPS_Y), 0.0, False, False, {}

    reported, flags = [], []

    def eps_y(obs):
        reported.append(EPS_Y * np.array([1.0, widths[len(reported)]]))
        return reported[-1]

    env = SafetyFilterWrapper(Rail(), guard, eps_y)
    obs, _ = env.reset(seed=0)
    for _ in widths:   # every step certified, with C or without
        obs, _, _, _, info = env.step(np.clip([2.0 - obs[0] - 2.0 * obs[1]], -1.0, 1.0))
        flags.append(info["rrtguard"]["a2_broken"])
    return env, reported, flags


def test_the_wrapper_flags_and_counts_steps_wider_than_C():
    pytest.importorskip("gymnasium")
    C = InvariantSet.compute(NET, X, U, EPS_X, EPS_U, EPS_Y, cells=(64, 32), controls=5, progress=False)
    # each observation's bound: C's, C's rounded up by 1e-12, or 1.3 times C's in the speed (true bounds all)
    widths = np.random.default_rng(4).choice([1.0, 1 + 1e-12, 1.3], size=60)
    env, reported, flags = _filtered(SafetyGuard(NET, X, U, EPS_X, EPS_U, invariant=C), widths)
    wide = [bool(np.any(e > 1.01 * C.eps_y)) for e in reported]   # the 1.3 ones, from what was reported
    assert len(reported) == len(widths) and 0 < sum(wide) < len(wide)
    assert flags == wide and env.a2_broken_steps == sum(wide)    # each on its own step, none of the rounded ones
    env, reported, flags = _filtered(SafetyGuard(NET, X, U, EPS_X, EPS_U), widths)   # no C: nothing to break
    assert sum(bool(np.any(e > C.eps_y)) for e in reported) > 0 and not any(flags) and env.a2_broken_steps == 0
