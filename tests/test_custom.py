"""Custom systems from a map file (issue 12 item 2): system = "custom" with a [model] table."""
from __future__ import annotations

import json
import shutil
import textwrap
from pathlib import Path

import numpy as np
import pytest

from rrtguard.cli import main
from rrtguard.systems import CustomPlatform, DynamicsError, load_scenario, make_platform
from rrtguard.tracking import RunStatus, track

DATA = Path(__file__).parent / "data"
MAP = DATA / "double_integrator.toml"


def _map(tmp_path: Path, model: str = 'file = "double_integrator.npz"', extra: str = "", name="m.toml") -> Path:
    """A copy of the double-integrator map in tmp_path with its [model] table replaced."""
    shutil.copy(DATA / "double_integrator.npz", tmp_path / "double_integrator.npz")
    text = MAP.read_text()
    start, end = text.index("\n[model]") + 1, text.index("\n[bounds]") + 1
    p = tmp_path / name
    p.write_text(text[:start] + "[model]\n" + model + "\n\n" + text[end:] + extra)
    return p


def _bad(tmp_path, capsys, map_path, *needles, trust=False):
    out = tmp_path / "out"
    code = main(["--quiet", "plan-and-track", str(map_path), "--out", str(out)] + ["--trust-code"] * trust)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("rrtguard: error: "), err
    for n in needles:
        assert n in err, err
    assert not out.exists(), "nothing may be written on bad input"
    return err


def test_scenario_is_plane_aware():
    sc = load_scenario(MAP)
    assert sc.system == "custom" and sc.state_box.dim == 4 and sc.control_box.dim == 2 and sc.plane == (0, 1)
    assert sc.plane_box.dim == 2
    full = sc.state_obstacles()
    assert all(b.dim == 4 for b in full)
    np.testing.assert_array_equal(full[0].lower[2:], sc.state_box.lower[2:])
    p = make_platform(sc)
    assert isinstance(p, CustomPlatform) and p.plane_dims == (0, 1) and p.truth.additive_model_error
    assert p.model.n_in == 6 and p.model.n_out == 4


def test_other_plane_and_full_obstacles(tmp_path):
    # the plane (0, 2): a state (p_x, v_x, p_y, v_y) reordered; a full-state obstacle only at high speed
    p = _map(tmp_path, 'file = "double_integrator.npz"\nplane = [1, 0]',
             "\n[[obstacles]]\nlower = [0.0, 4.0, 0.5, -1.0]\nupper = [1.0, 5.0, 1.0, 1.0]\n")
    sc = load_scenario(p)
    assert sc.plane == (1, 0)
    np.testing.assert_array_equal(sc.plane_box.lower, sc.state_box.lower[[1, 0]])
    assert sc.full_obstacles[-1] is not None and sc.full_obstacles[0] is None
    plat = make_platform(sc)
    assert plat.truth.collides([0.5, 4.5, 0.7, 0.0]) and not plat.truth.collides([0.5, 4.5, 0.2, 0.0])
    assert plat.plane_point([1.0, 2.0, 3.0, 4.0]).tolist() == [2.0, 1.0]


def test_model_table_only_for_systems_that_use_it(tmp_path):
    robot = Path(__file__).parent.parent / "maps" / "robot_maze.toml"
    p = tmp_path / "r.toml"
    p.write_text(robot.read_text() + '\n[model]\nfile = "x.npz"\n')
    with pytest.raises(ValueError, match=r"\[model\]"):
        load_scenario(p)


def test_missing_model_file(tmp_path, capsys):
    _bad(tmp_path, capsys, _map(tmp_path, 'file = "nope.npz"'), "m.toml", "[model] file", "nope.npz")


def test_missing_model_key(tmp_path, capsys):
    _bad(tmp_path, capsys, _map(tmp_path, 'plane = [0, 1]'), "[model] file", "missing")


def test_model_of_the_wrong_size(tmp_path, capsys):
    from rrtguard.model import ReluMLP

    ReluMLP([(np.eye(5), np.zeros(5)), (np.ones((4, 5)), np.zeros(4))]).save(tmp_path / "small.npz")
    _bad(tmp_path, capsys, _map(tmp_path, 'file = "small.npz"'), "[model] file", "5 inputs", "6 inputs")


@pytest.mark.parametrize("plane, needle", [("[0, 4]", "0..3"), ("[1, 1]", "differ"), ("[0]", "two state indices"),
                                           ('["a", "b"]', "two state indices")])
def test_bad_plane(tmp_path, capsys, plane, needle):
    _bad(tmp_path, capsys, _map(tmp_path, f'file = "double_integrator.npz"\nplane = {plane}'), "[model] plane", needle)


@pytest.mark.parametrize("dt", ["0", "-0.1", "true", '"fast"', "9" * 400])   # the last: past the float range
def test_bad_dt(tmp_path, capsys, dt):
    _bad(tmp_path, capsys, _map(tmp_path, f'file = "double_integrator.npz"\ndt = {dt}'), "[model] dt", "seconds")


def test_dynamics_cannot_be_imported(tmp_path, capsys):
    _bad(tmp_path, capsys, _map(tmp_path, 'file = "double_integrator.npz"\ndynamics = "no_such_mod_xyz:step"'),
         "[model] dynamics", "no_such_mod_xyz", trust=True)
    (tmp_path / "dyn_ok.py").write_text("def other(x, u):\n    return x\n")
    _bad(tmp_path, capsys, _map(tmp_path, 'file = "double_integrator.npz"\ndynamics = "dyn_ok:step"'),
         "[model] dynamics", "no function 'step'", trust=True)
    _bad(tmp_path, capsys, _map(tmp_path, 'file = "double_integrator.npz"\ndynamics = "not a spec"'),
         "[model] dynamics", "module:function")


@pytest.mark.parametrize("body, needle", [("raise RuntimeError('boom')", "boom"), ("return x[:3]", "shape (3,)"),
                                          ("return x * float('nan')", "non-finite")])
def test_dynamics_checked_at_build(tmp_path, capsys, body, needle):
    mod = f"dyn_{abs(hash(body)) % 10**8}"
    (tmp_path / f"{mod}.py").write_text(f"def step(x, u):\n    {body}\n")
    _bad(tmp_path, capsys, _map(tmp_path, f'file = "double_integrator.npz"\ndynamics = "{mod}:step"'),
         "[model] dynamics", "start state", needle, trust=True)


def test_dynamics_failing_at_run_time_is_an_error(tmp_path):
    (tmp_path / "dyn_late.py").write_text(textwrap.dedent("""
        import numpy as np
        A = np.eye(4); A[0, 2] = A[1, 3] = 0.1
        B = np.zeros((4, 2)); B[0, 0] = B[1, 1] = 0.005; B[2, 0] = B[3, 1] = 0.1
        def step(x, u):
            if x[0] > 1.2:
                raise ValueError("left the calibrated range")
            return A @ x + B @ u
    """))
    p = make_platform(load_scenario(_map(tmp_path, 'file = "double_integrator.npz"\ndynamics = "dyn_late:step"'),
                                    trust_code=True))
    assert not p.truth.additive_model_error   # the user's f is the truth: no extra error
    with pytest.raises(DynamicsError, match="calibrated"):
        p.truth.step([1.5, 1.0, 0.0, 0.0], [0.0, 0.0])
    ref = np.array([[1.0 + 0.1 * k, 1.0, 1.0, 0.0] for k in range(1, 8)])
    tr = track(p, ref, seed=0, max_steps=50)
    assert tr.status == RunStatus.ERROR and "calibrated" in tr.message and "true system failed" in tr.message
    assert tr.collisions == 0


def test_custom_plan_and_track_reaches_goal(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["--quiet", "plan-and-track", str(MAP), "--out", str(out), "--seed", "1", "--disturbance", "corners"])
    s = json.loads((out / "summary.json").read_text())
    assert code == 0, s["message"]
    assert s["system"] == "custom" and s["reached_goal"] and s["collisions"] == 0 and s["box_escapes"] == 0
    for r in json.loads((out / "trace.json").read_text()):
        lo, hi, xn = map(np.asarray, (r["box_lower"], r["box_upper"], r["x_next"]))
        assert np.all(lo <= xn) and np.all(xn <= hi)   # every true next state in its certified box
    assert (out / "track.png").stat().st_size > 0


def test_animate_writes_a_gif(tmp_path):
    from PIL import Image

    out = tmp_path / "anim"
    code = main(["--quiet", "plan-and-track", str(MAP), "--out", str(out), "--animate", "--max-steps", "12"])
    s = json.loads((out / "summary.json").read_text())
    # 12 steps of at most 0.15 m per axis (|v| <= 1 times dt = 0.1, plus 0.005 |u| <= 0.05) cannot cover the 4 m
    # per axis from the start (1, 1) to the goal (5, 5): the step limit, exit 1
    assert code == 1 and s["status"] == "step_limit" and s["steps"] == 12, s
    gif = out / "track.gif"
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames >= 5


def test_animate_track_subsamples_and_draws_the_body(tmp_path):
    from PIL import Image

    from rrtguard.planning.rrt import PlanResult
    from rrtguard.plotting import animate_track
    from rrtguard.systems import load_scenario as load
    from rrtguard.tracking import track as run

    car = make_platform(load(Path(__file__).parent.parent / "maps" / "car_maze.toml"))
    x0 = np.asarray(car.scenario.start, float)
    ref = np.array([x0 + [0.3 * k, 0.0, 0.0] for k in range(1, 40)])
    tr = run(car, ref, max_steps=30)
    plan = PlanResult(nodes=np.vstack([x0, ref]), parents=np.arange(-1, 39), edges=np.zeros((0, 2), int),
                      controls=np.zeros((0, 2)), path=np.arange(40), reference=ref, solved=True, plan_s=0.0,
                      n_nodes=40, n_edges=0, path_length_l1=0.0)
    gif = animate_track(car, plan, tr, tmp_path / "car.gif", max_frames=8)
    with Image.open(gif) as im:
        assert 2 <= im.n_frames <= 8


def test_eps_x_from_the_model_file_when_the_map_omits_it(tmp_path):
    """A custom map need not repeat the eps_x its model file holds (issue 25); the map's value wins when given;
    with neither, one error naming both places."""
    import re
    import shutil

    from conftest import MAPS

    shutil.copy(MAPS / "unicycle.npz", tmp_path)
    text = (MAPS / "unicycle.toml").read_text()
    stored = np.load(MAPS / "unicycle.npz")["eps_x"]
    no_eps = re.sub(r"eps_x = \[.*?\]\n", "", text)
    (tmp_path / "a.toml").write_text(no_eps)
    assert np.array_equal(make_platform(load_scenario(tmp_path / "a.toml")).eps_x, stored)
    (tmp_path / "b.toml").write_text(text)
    assert make_platform(load_scenario(tmp_path / "b.toml")).eps_x[0] == 0.011   # the map's, not the file's
    from rrtguard.io import load_model

    load_model(MAPS / "unicycle.npz").save(tmp_path / "plain.npz")   # the same net, no eps_x in the file
    (tmp_path / "c.toml").write_text(no_eps.replace("unicycle.npz", "plain.npz"))
    with pytest.raises(ValueError, match="needs eps_x: store it in the model file"):
        make_platform(load_scenario(tmp_path / "c.toml"))


def test_derived_clearance_uses_the_eps_x_of_the_model_file(tmp_path):
    """The planner's derived clearance (room for a certified box: 4 (eps_x + eps_y) on the plane) uses the platform's
    eps_x, also when it comes from the model file rather than the map (on maps/double_integrator.toml the box's room
    decides: 0.1 m, not the 0.08 m of eps_y alone)."""
    import re

    from conftest import MAPS

    text = (MAPS / "double_integrator.toml").read_text()
    arrays = dict(np.load(MAPS / "double_integrator.npz"))
    np.savez(tmp_path / "double_integrator.npz", **arrays, eps_x=np.full(4, 0.005))
    (tmp_path / "given.toml").write_text(text)
    (tmp_path / "stored.toml").write_text(re.sub(r"eps_x = \[.*?\]\n", "", text))
    given = make_platform(load_scenario(tmp_path / "given.toml"))
    stored = make_platform(load_scenario(tmp_path / "stored.toml"))
    assert load_scenario(tmp_path / "stored.toml").eps_x is None
    assert np.array_equal(stored.eps_x, given.eps_x)
    assert stored.planner_settings.clearance == given.planner_settings.clearance == pytest.approx(0.1)
