"""Systems with inertia (issue 17): the double integrator with |a| <= 1 plans with the full-state metric."""
from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from conftest import MAPS, ROOT
from hypothesis import given, settings
from hypothesis import strategies as st

from rrtguard.boxes import Box
from rrtguard.cli import main
from rrtguard.io import load_model_with_extras
from rrtguard.model import ReluMLP
from rrtguard.planning.rrt import metric_weights
from rrtguard.step_scales import control_authority, step_reach, stopping_distance, stopping_extent
from rrtguard.systems import load_scenario, make_platform
from rrtguard.tracking import RunStatus, track

DI = MAPS / "di_inertia.toml"


def _script():
    spec = importlib.util.spec_from_file_location("make_inertia_systems", ROOT / "scripts" / "make_inertia_systems.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_shipped_net_is_the_saturated_double_integrator(seed):
    mod = _script()
    net, _ = load_model_with_extras(MAPS / "di_inertia.npz")
    rng = np.random.default_rng(seed)
    x = rng.uniform([0, 0, -1, -1], [12, 12, 1, 1], (64, 4))
    u = rng.uniform(-1, 1, (64, 2))
    np.testing.assert_allclose(net.step(x, u), mod.di_inertia_step(x, u), atol=1e-12, rtol=0)
    assert np.all(np.abs(net.step(x, u)[:, 2:]) <= 1.0 + 1e-12)   # the speed saturates


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 4), st.floats(0.02, 0.2), st.floats(0.3, 3.0))
def test_the_n_axis_net_is_n_saturated_double_integrators_ordered_by_type(seed, n, dt, v_max):
    from rrtguard.model import double_integrator_axes

    net = double_integrator_axes(n, dt=dt, v_max=v_max)
    rng = np.random.default_rng(seed)
    x = rng.uniform(np.r_[np.zeros(n), -1.5 * v_max * np.ones(n)], np.r_[10 * np.ones(n), 1.5 * v_max * np.ones(n)],
                    (64, 2 * n))
    u = rng.uniform(-3, 3, (64, n))
    v = np.clip(x[:, n:] + dt * u, -v_max, v_max)
    np.testing.assert_allclose(net.step(x, u), np.c_[x[:, :n] + dt * v, v], atol=1e-9, rtol=0)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_step_reach_of_a_linear_net(seed):
    # x+ = A x + B u on a box: the largest change per dimension is |(A - I) x + B u| maximised over corners
    rng = np.random.default_rng(seed)
    A, B = np.eye(3) + 0.1 * rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    net = ReluMLP([(np.hstack([A, B]), np.zeros(3))])
    X, U = Box([-1, -2, 0], [1, 2, 3]), Box([-0.5, -1], [0.5, 1])
    r = step_reach(net, X, U, n=4096)
    M = np.hstack([A - np.eye(3), B])
    true_max = np.max(np.abs(np.stack([M @ np.r_[c] for c in Box(np.r_[X.lower, U.lower],
                                                                   np.r_[X.upper, U.upper]).corners()])), axis=0)
    assert np.all(r <= true_max + 1e-12) and np.all(r >= 0.5 * true_max)   # a sampled lower estimate
    np.testing.assert_allclose(control_authority(net, X, U), np.abs(B) @ U.half_width, rtol=1e-12)
    w = metric_weights(r, (0, 1))
    assert w[:2] == (1.0, 1.0) and np.isclose(w[2], max(r[0], r[1]) / r[2])


def test_double_integrator_with_inertia_plans_in_budget():
    sc = load_scenario(DI)
    p = make_platform(sc)
    st_ = p.planner_settings
    assert sc.planner == {} and st_.metric == "full"        # no [planner] table: defaults from the system
    r = p.plan(seed=0, max_nodes=20_000, time_limit=120.0)  # the budget is in nodes (no timed test)
    assert r.solved and r.n_nodes < 20_000
    # consecutive nodes of the path are one model step apart under the edge's control
    path = r.path
    u = r.controls[path[1:] - 1]                            # edge k ends at node k (edges in node order)
    np.testing.assert_array_equal(r.edges[path[1:] - 1, 1], path[1:])
    np.testing.assert_allclose(p.model.step(r.nodes[path[:-1]], u), r.nodes[path[1:]], atol=1e-12, rtol=0)
    assert np.all(sc.control_box.contains(u))
    # inside the safe set: in X, every node off every obstacle grown by the clearance (the goal node: by 0)
    assert np.all(sc.state_box.contains(r.nodes))
    c = st_.clearance
    for k in path[1:-1]:
        for o in sc.obstacles:
            assert not Box(o.lower - c, o.upper + c).contains(r.nodes[k, :2])
    assert not any(o.contains(r.nodes[path[-1], :2]) for o in sc.obstacles)
    assert np.abs(r.nodes[path[-1], :2] - sc.goal).sum() <= st_.goal_tolerance
    assert np.allclose(r.nodes[0], sc.start) and np.all(r.nodes[0, 2:] == 0)   # from rest


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_reached_means_the_true_state_is_within_the_tolerance(seed):
    # any certified box holding the true state: reached only when the true state is within goal_tolerance (l1,
    # plane units) of the goal; a box that merely touches the tolerance region is not reached
    p = make_platform(load_scenario(DI))
    goal, tol = p.scenario.goal, p.policy.goal_tolerance
    assert tol == p.planner_settings.goal_tolerance
    rng = np.random.default_rng(seed)
    x = np.r_[goal + rng.uniform(-2 * tol, 2 * tol, 2), rng.uniform(-1, 1, 2)]       # the true state
    box = Box(x - rng.uniform(0, tol, 4), x + rng.uniform(0, tol, 4))
    if p.goal_reached(box):
        assert np.abs(x[:2] - goal).sum() <= tol
    far = np.r_[goal + np.array([1.5 * tol, 0.0]), 0.0, 0.0]                         # stopped short by 0.5 tol
    near_corner = Box(far - np.array([0.6 * tol, 0, 0, 0]), far + 0.01)              # touches the region only
    assert near_corner.contains(far) and near_corner.project([0, 1]).distance_l1(goal) <= tol
    assert not p.goal_reached(near_corner)
    assert p.goal_reached(Box(np.r_[goal - 0.1 * tol, -1, -1], np.r_[goal + 0.1 * tol, 1, 1]))


@pytest.mark.parametrize("tol", [0.1, 0.3])
def test_goal_tolerance_sets_reached_and_the_true_final_state_obeys_it(tmp_path, tol):
    text = (MAPS / "double_integrator.toml").read_text().replace('file  = "double_integrator.npz"',
                                                                  f'file  = "{MAPS / "double_integrator.npz"}"')
    m = tmp_path / "di.toml"
    m.write_text(text + f"\n[planner]\ngoal_tolerance = {tol}\n")
    p = make_platform(load_scenario(m))
    assert p.policy.goal_tolerance == tol == p.planner_settings.goal_tolerance
    r = p.plan(seed=1)
    tr = track(p, r.reference, seed=1, max_steps=400, disturbance="corners")
    assert tr.status == RunStatus.REACHED, tr.message
    x_final = tr.records[-1].x_next
    assert np.abs(np.asarray(x_final)[:2] - p.scenario.goal).sum() <= tol         # the true state, not the box
    # one step earlier the run had not reached: the whole box was not yet within the tolerance
    prev = tr.records[-2]
    assert not p.goal_reached(Box(prev.box_lower, prev.box_upper))


def test_a_goal_tolerance_no_certified_box_can_meet_is_bad_input(tmp_path, capsys):
    text = (MAPS / "di_inertia.toml").read_text().replace('file  = "di_inertia.npz"',
                                                          f'file  = "{MAPS / "di_inertia.npz"}"')
    m = tmp_path / "di.toml"
    m.write_text(text + "\n[planner]\ngoal_tolerance = 0.003\n")   # eps_x = 0.002 on each plane dim: 0.004
    out = tmp_path / "out"
    assert main(["--quiet", "plan-and-track", str(m), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "[planner] goal_tolerance" in err and str(m) in err, err
    assert not out.exists()


def test_stopping_distance_and_derived_defaults():
    # the double integrator with |a| <= 1, dt = 0.1, |v| <= 1: from full speed on both axes v+ = 0.9, 0.8, ..., 0:
    # sqrt(2) (0.09 + ... + 0.01) = sqrt(2) 0.45 on the way
    p = make_platform(load_scenario(DI))
    sc = p.scenario
    assert abs(stopping_distance(p.model, sc.state_box, sc.control_box) - np.sqrt(2) * 0.45) < 1e-9
    # the clearance leaves room to brake, per plane dimension in its units (issue 23): 0.45 m on each axis, what
    # an axis-aligned wall needs (the l2 run sqrt(2) 0.45 was the diagonal's)
    np.testing.assert_allclose(stopping_extent(p.model, sc.state_box, sc.control_box), [0.45, 0.45], atol=1e-9)
    assert abs(p.planner_settings.clearance - 0.45) < 1e-9
    assert np.allclose(p.weights, [1, 1, 0.04, 0.04])               # control authority: 0.4 * 0.01 / 0.1
    np.testing.assert_allclose(p.policy.pop_tolerance, [0.05, 0.05])   # half a step at full speed
    # the bundled double integrator (|a| <= 10) stops within one step: its defaults stay as they were
    old = make_platform(load_scenario(MAPS / "double_integrator.toml"))
    assert np.isclose(old.planner_settings.clearance, 0.1) and np.allclose(old.weights, [1, 1, 0.02, 0.02])


def test_state_names_label_plots_and_set_the_aspect(tmp_path):
    p = make_platform(load_scenario(DI))
    assert p.plane_labels == ("p_x (m)", "p_y (m)") and p.control_names == ("a_x (m/s^2)", "a_y (m/s^2)")
    assert p.equal_aspect
    # a plane of two different units (position and velocity): no equal aspect
    text = DI.read_text().replace('file  = "di_inertia.npz"', f'file  = "{MAPS / "di_inertia.npz"}"')
    m = tmp_path / "pv.toml"
    walls = text[text.index("[[obstacles]]"):]
    m.write_text(text.replace(walls, "").replace("plane = [0, 1]", "plane = [0, 2]")
                 .replace("goal  = [11.0, 10.0]", "goal  = [11.0, 0.5]"))
    q = make_platform(load_scenario(m))
    assert q.plane_labels == ("p_x (m)", "v_x (m/s)") and not q.equal_aspect
    from rrtguard.plotting import new_axes

    fig, ax = new_axes(q)
    assert ax.get_xlabel() == "p_x (m)" and ax.get_ylabel() == "v_x (m/s)" and ax.get_aspect() != 1.0
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('state_names   = ["p_x (m)", "p_y (m)", "v_x (m/s)", "v_y (m/s)"]',
                                'state_names = ["p_x", "p_y"]'))
    with pytest.raises(ValueError, match=r"\[model\] state_names: expected 4 strings"):
        load_scenario(bad)


def test_the_planner_aims_inside_the_runs_goal_tolerance_and_the_path_carries_its_controls():
    # custom systems: the run wants the whole certified box within goal_tolerance, so the path ends within half
    # of it (a path ending on the rim would leave the box that tracks it outside); an explicit override stays
    p = make_platform(load_scenario(MAPS / "unicycle.toml"))
    tol = p.policy.goal_tolerance
    assert p.plan_settings().goal_tolerance == pytest.approx(0.5 * tol)
    assert p.plan_settings(goal_tolerance=0.3).goal_tolerance == 0.3
    r = p.plan(seed=1, max_nodes=30_000, time_limit=120.0)
    assert r.solved
    end = r.reference[-1][list(p.plane_dims)]
    assert np.abs(end - p.scenario.goal).sum() <= 0.5 * tol + 1e-12
    # reference_controls: row i drives the previous path state to waypoint i under the model, exactly
    U = r.reference_controls
    prev = np.vstack([r.nodes[r.path[0]][None], r.reference[:-1]])
    assert U.shape == (len(r.reference), p.scenario.control_box.dim)
    np.testing.assert_allclose(p.model.step(prev, U), r.reference, atol=1e-12, rtol=0)


def test_a_horizon_starts_from_the_paths_own_controls(monkeypatch):
    # with a horizon and no previous plan, the first guard call centres its trust region on the path's controls
    # (its ``nominal``), and the loop's ladder holds no full N-step MILP (seconds at N = 10)
    p = make_platform(load_scenario(DI), horizon=4)
    r = p.plan(seed=0, max_nodes=20_000, time_limit=120.0)
    guard = p.make_guard(deadline=None)
    names = [t.name for t in guard.ladder.tiers]
    assert "MILP" not in names and "cold-start MILP" in names and "horizon-1 MILP" in names
    calls = []
    solve = guard.solve
    monkeypatch.setattr(guard, "solve", lambda *a, **kw: calls.append(kw) or solve(*a, **kw))
    tr = track(p, r.reference, seed=0, max_steps=3, guard=guard, controls=r.reference_controls)
    assert tr.steps == 3 and tr.collisions == 0 and tr.box_escapes == 0
    first = calls[0]
    assert "hint" not in first and tr.records[0].tier != "cold-start MILP"
    np.testing.assert_allclose(first["nominal"], r.reference_controls[:4])


def test_without_an_n_step_plan_in_the_regions_the_step_applies_the_one_step_guards_control(monkeypatch):
    # every trust region fails (simulated): the loop applies the horizon-1 guard's certified control, counts it in
    # short_steps and never calls the full N-step MILP; with short=False the full MILP is the last exact rung
    from rrtguard.control.tier import Failure

    def nothing(problem, q):
        yield Failure("infeasible", "simulated")

    p = make_platform(load_scenario(DI), horizon=4)
    r = p.plan(seed=0, max_nodes=20_000, time_limit=120.0)
    for short in (True, False):
        guard = p.make_guard(short=short, deadline=None)
        full_calls = []
        for t in guard.ladder.tiers:
            if getattr(t, "rung", "") == "region":   # a trust region: pretend it holds no certified plan
                monkeypatch.setattr(t, "try_step", nothing)
            if t.name == "MILP":
                real = t.try_step
                monkeypatch.setattr(t, "try_step", lambda pr, q, _r=real, _c=full_calls: _c.append(1) or _r(pr, q))
        tr = track(p, r.reference, seed=1, max_steps=4, guard=guard, controls=r.reference_controls)
        assert tr.steps == 4 and tr.collisions == 0 and tr.box_escapes == 0
        if short:
            assert tr.short_steps == 4 and not full_calls
            assert all(len(rec.box_lower) == 4 and rec.pred_lower is None for rec in tr.records)   # one box each
        else:
            # the full MILP's plans, then their shifted tails re-certified as they are
            assert tr.short_steps == 0 and full_calls and len(full_calls) + tr.fallback_steps == 4


def test_a_stalled_run_replans_from_its_estimate_and_arrives():
    # a reference straight through the first wall: the loop (horizon 10, so it brakes in time) stops at the wall
    # with no waypoint popped, replans from the last certified box's centre with the real planner after
    # stall_steps, and arrives; without replan it never does (the test can fail)
    p = make_platform(load_scenario(DI), horizon=10)
    bad = np.array([[6.0, 2.0, 0.0, 0.0]])
    calls = []

    def replan(x, i):
        calls.append((x.copy(), i))
        return p.plan(seed=i, start=x, max_nodes=20_000, time_limit=120.0)

    # no deadline: the test compares where runs go, which a wall-clock deadline would make depend on the load
    tr = track(p, bad, seed=0, max_steps=1500, replan=replan, stall_steps=40, guard=p.make_guard(deadline=None))
    assert tr.status == RunStatus.REACHED and tr.collisions == 0 and tr.box_escapes == 0
    assert tr.replans and len(calls) == len(tr.replans) and calls[0][1] == 1
    assert len(tr.paths) == 1 + len(tr.replans) and tr.paths[1][0] == tr.replans[0]   # every path tracked, drawn
    x0 = calls[0][0]
    assert x0[0] < 3.8 and p.scenario.state_box.contains(x0)     # from where it stalled, before the wall
    assert tr.tracking_error.size == tr.steps
    stuck = track(p, bad, seed=0, max_steps=300, guard=p.make_guard(deadline=None))
    assert stuck.status != RunStatus.REACHED and not stuck.replans


def test_a_run_off_its_path_replans_after_drift_steps():
    # drift_distance is half the path's clearance.  A true system pushed 15 cm a step across the path (outside
    # the model: box escapes, which this test does not look at) leaves it faster than the 1 m/s top speed brings it
    # back; once the box centre has stayed farther than drift_distance from the path for drift_steps steps in a
    # row, the loop replans, and again drift_steps later while it stays off; with drift_distance 0 it never does
    # (stall_steps is out of reach: the test can fail both ways)
    import dataclasses

    p = make_platform(load_scenario(DI), horizon=1)
    assert p.policy.drift_distance == pytest.approx(0.5 * p.plan_settings().clearance)
    true_step = p.truth.step
    p.truth.step = lambda x, u: true_step(x, u) + np.array([0.0, 0.15, 0.0, 0.0])
    path = np.array([[1.0 + 0.02 * i, 2.0, 0.0, 0.0] for i in range(1, 200)])
    calls = []

    def replan(x, i):
        calls.append(i)
        return None   # a failed replan keeps the old path

    # the push leaves the model's bounds (a model breach every step): the run goes on from the measurement alone
    tr = track(p, path, seed=0, max_steps=60, replan=replan, stall_steps=10_000, on_breach="continue")
    assert tr.model_breaches > 0
    n = p.policy.drift_steps
    off = np.flatnonzero(tr.tracking_error > p.policy.drift_distance + 0.05)
    assert len(tr.replans) >= 2 and calls[:2] == [1, 2] and tr.replans[1] - tr.replans[0] == n
    assert off.size and n <= tr.replans[0] <= off[0] + n + 1
    p.policy = dataclasses.replace(p.policy, drift_distance=0.0)
    assert not track(p, path, seed=0, max_steps=60, replan=replan, stall_steps=10_000, on_breach="continue").replans


def test_a_start_inside_the_clearance_band_plans_at_its_own_room():
    # a replan from where the robot was pushed, 0.2 m from the first wall (the clearance is larger): at the full
    # clearance no node could leave the start; the tree keeps 0.9 of the start's room instead, every node of the
    # path at least that far (l_inf, in the plane) from every obstacle and X's border
    from rrtguard.planning.rrt import SafeSet

    sc = load_scenario(DI)
    p = make_platform(sc)
    c = p.plan_settings().clearance
    start = np.array([3.6, 3.0, 0.0, 0.0])
    room = SafeSet(sc.state_box, sc.obstacles).room(start)
    assert room == pytest.approx(0.2) and room < c
    r = p.plan(seed=0, start=start, max_nodes=20_000, time_limit=120.0)
    assert r.solved and r.settings["clearance"] == pytest.approx(0.9 * room)
    rooms = [SafeSet(sc.state_box, sc.obstacles).room(x) for x in r.nodes[r.path[1:-1]]]
    assert min(rooms) >= 0.9 * room - 1e-12
    far = np.array([2.0, 3.0, 0.0, 0.0])                                   # room 1.8 > c: the full clearance
    assert SafeSet(sc.state_box, sc.obstacles).room(far) == pytest.approx(1.8)
    assert p.plan(seed=0, start=far, max_nodes=20_000, time_limit=120.0).settings["clearance"] == c


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.01, 1.5))
def test_room_is_the_clearance_at_which_a_state_leaves_the_safe_set(seed, c):
    from rrtguard.planning.rrt import SafeSet

    sc = load_scenario(DI)
    x = sc.state_box.sample(np.random.default_rng(seed), 1)[0]
    # plane obstacles, and full-state ones (a wall only for v_x >= 0: x misses it when moving left)
    full = [Box(np.r_[o.lower, 0.0, -1.0], np.r_[o.upper, 1.0, 1.0]) for o in sc.obstacles]
    for obs in (sc.obstacles, full):
        room = SafeSet(sc.state_box, obs).room(x)
        if abs(room - c) > 1e-9:   # off the boundary itself
            assert bool(SafeSet(sc.state_box, obs, c).contains(x)) == (room > c)
