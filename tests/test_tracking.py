"""The closed loop (issue 4): goal reached, no collision, every true next state inside its certified box."""
import numpy as np
import pytest
from conftest import ROBOT_MAZE

from rrtguard.boxes import Box
from rrtguard.scenario import Scenario
from rrtguard.systems import load_scenario, make_platform
from rrtguard.tracking import track


@pytest.fixture(scope="module")
def robot_plan():

    sc = load_scenario(ROBOT_MAZE)
    setup = make_platform(sc)
    return sc, setup, setup.plan(seed=1)


def _check_run(setup, tr):
    sc = setup.scenario
    assert tr.trace_json(), "no step was applied"
    for r in tr.trace_json():
        box = Box(r["box_lower"], r["box_upper"])
        x_next = np.asarray(r["x_next"])
        assert box.contains(x_next), f"step {r['k']}: true state {x_next} outside its certified box {box}"
        assert sc.state_box.contains_box(box), f"step {r['k']}: box {box} leaves X"
        for o in setup.guard_obstacles:
            assert box.is_disjoint(o), f"step {r['k']}: certified box {box} meets obstacle {o}"
        assert not setup.truth.collides(x_next)
        u = np.asarray(r["u_applied"])
        assert sc.control_box.contains(u)
    # consecutive records chain: each step starts where the last one ended
    for a, b in zip(tr.trace_json(), tr.trace_json()[1:]):
        assert np.array_equal(a["x_next"], b["x"])


@pytest.mark.parametrize("mode", ["uniform", "corners"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_robot_maze_closed_loop(robot_plan, mode, seed):
    sc, setup, result = robot_plan
    tr = track(setup, result.reference, seed=seed, disturbance=mode, max_steps=3000)
    assert tr.status == "reached", tr.message
    assert tr.reached_goal and tr.collisions == 0 and tr.box_escapes == 0
    _check_run(setup, tr)
    last = tr.trace_json()[-1]
    assert Box(last["box_lower"], last["box_upper"]).project([0, 1]).contains(sc.goal)


def _corridor_scenario(width):
    """A vertical corridor of the given width around x = 4.6; everything else is wall."""
    c = 4.6
    obstacles = [Box([-1, -1], [c - width / 2, 10]), Box([c + width / 2, -1], [10, 10])]
    return Scenario(path=None, system="robot", state_box=Box([-1, -1], [10, 10]),
                    control_box=Box([-0.25, -0.25], [0.25, 0.25]), eps_x=np.full(2, 0.05), eps_y=np.full(2, 0.05),
                    eps_u=np.full(2, 0.05), start=np.array([c, 1.0]), goal=np.array([c, 9.0]), obstacles=obstacles)


def test_too_narrow_corridor_is_stuck_and_applies_nothing():
    # the certified box is 0.3 wide, the corridor 0.25: no control can ever be certified
    sc = _corridor_scenario(0.25)
    setup = make_platform(sc)
    ref = np.array([[4.6, y] for y in np.linspace(1.5, 9.0, 16)])
    tr = track(setup, ref, seed=0, max_steps=50, retries=2)
    assert tr.status == "stuck" and not tr.reached_goal
    assert tr.trace_json() == [] and tr.steps == 0 and tr.collisions == 0
    assert tr.infeasible_steps == 3  # first try + 2 re-measurements
    assert "no certified control" in tr.message


def test_wide_enough_corridor_is_tracked():
    sc = _corridor_scenario(0.6)
    setup = make_platform(sc)
    ref = np.array([[4.6, y] for y in np.linspace(1.2, 9.0, 40)])
    tr = track(setup, ref, seed=3, disturbance="corners", max_steps=400)
    assert tr.status == "reached", tr.message
    _check_run(setup, tr)


def test_closed_route_never_collides():
    """The only route is walled off: the planner fails cleanly or the loop ends without a collision."""
    from rrtguard.planning.rrt import PlanningError

    sc = _corridor_scenario(0.6)
    wall = Box([-1, 5.0], [10, 5.5])
    sc = Scenario(**{**sc.__dict__, "obstacles": sc.obstacles + [wall]})
    setup = make_platform(sc)
    try:
        result = setup.plan(seed=0, time_limit=3.0)
    except PlanningError as exc:
        assert str(exc)
        ref = np.array([[4.6, y] for y in np.linspace(1.2, 9.0, 40)])  # a straight line through the wall
    else:  # pragma: no cover - a plan through a closed wall would be a planner bug
        pytest.fail(f"planned through a closed wall: {result.reference}")
    tr = track(setup, ref, seed=0, max_steps=150)
    assert tr.status in ("stuck", "step_limit") and tr.collisions == 0 and tr.box_escapes == 0
    _check_run(setup, tr) if tr.trace_json() else None


class _BrokenGuard:
    """A guard whose MILP fails (as a formulation bug would): every solve returns status error."""

    horizon, cert_margin = 1, 1e-9

    def __init__(self, real):
        self.real = real

    def solve(self, y, eps_y, x_ref, prior=None, **hints):
        from rrtguard.control import GuardResult, GuardStatus

        return GuardResult(status=GuardStatus.ERROR, message="guard MILP failed: RuntimeError: boom (at x.py:1)")


def test_a_guard_error_is_reported_as_error_never_stuck(robot_plan, tmp_path):
    sc, setup, result = robot_plan
    tr = track(setup, result.reference, seed=0, guard=_BrokenGuard(setup.make_guard()))
    assert tr.status == "error" and tr.status != "stuck" and not tr.reached_goal
    assert tr.steps == 0 and tr.infeasible_steps == 0      # nothing applied, no re-measuring of a bug
    assert "boom" in tr.message and "the guard failed" in tr.message


def test_a_campaign_with_an_errored_run_exits_3_and_names_it(tmp_path, monkeypatch, capsys):
    from rrtguard.cli import main
    from rrtguard.systems import base

    real = base.Platform.make_guard
    monkeypatch.setattr(base.Platform, "make_guard", lambda self, **kw: _BrokenGuard(real(self, **kw)))
    code = main(["--quiet", "campaign", str(ROBOT_MAZE), "--seeds", "1", "--disturbance", "uniform",
                 "--workers", "1", "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert code == 3, err
    assert "error in run" in err and "robot_maze.toml seed 0 uniform" in err and "boom" in err
    import json

    summary = json.loads((tmp_path / "c" / "campaign.json").read_text())
    assert summary["error"] == 1 and summary["stuck"] == 0


def test_horizon_trace_records_and_plots_predicted_boxes(tmp_path):
    """With a horizon N the trace holds the N predicted boxes of each step (B_1 is the certified box) and
    track.png draws them (tests/test_guard.py samples true trajectories inside them)."""
    sc = load_scenario(ROBOT_MAZE)
    pf = make_platform(sc, horizon=3)
    plan = pf.plan(seed=1)
    tr = track(pf, plan.reference, seed=0, max_steps=40)
    recs = tr.trace_json()
    # a step that applied the shifted tail of the last plan (no objective) holds that tail's boxes; one the deadline
    # left to the horizon-1 rungs (``short_steps``, a loaded machine) holds its one box, so no predicted boxes
    one = [r for r in recs if r["tier"].startswith("horizon-1")]
    assert all("pred_lower" not in r for r in one)
    assert recs and all(np.asarray(r["pred_lower"]).shape == (3, 2) for r in recs
                        if r.get("objective") is not None and r not in one)
    assert len(one) < len(recs) // 2, [r["tier"] for r in recs]
    assert all(len(r.get("pred_lower") or [0]) <= 2 for r in recs if r.get("objective") is None)
    for r in recs:
        if "pred_lower" in r:  # absent for a one-box tail
            assert r["pred_lower"][0] == r["box_lower"] and r["pred_upper"][0] == r["box_upper"]
    from rrtguard.plotting import plot_track

    out = plot_track(pf, plan, tr, tmp_path / "track.png")
    assert out.stat().st_size > 10_000
