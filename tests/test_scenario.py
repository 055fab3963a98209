"""The map loader: the bundled maps load, every bad input is one ScenarioError naming file, table and field."""
from __future__ import annotations

import re
import string

import numpy as np
import pytest
from conftest import CAR_MAZE, ROBOT_MAZE, map_text, write_map
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rrtguard.boxes import Box
from rrtguard.scenario import Scenario, ScenarioError
from rrtguard.systems import load_scenario

BASE = map_text("scenario_robot.toml")

CAR = map_text("scenario_car.toml")





def test_base_file_loads(tmp_path):
    s = load_scenario(write_map(tmp_path, BASE))
    assert isinstance(s, Scenario) and s.system == "robot"
    assert s.state_box == Box([-1, -1], [10, 10]) and s.control_box == Box([-0.25, -0.25], [0.25, 0.25])
    np.testing.assert_array_equal(s.eps_x, [0.05, 0.05])
    np.testing.assert_array_equal(s.start, [9, 9])
    # the wall reaching past the border is clipped to X
    assert s.obstacles[0] == Box([7, 5], [8, 10])
    assert s.beacons.shape == (2, 2) and s.planner == {}


def test_planner_table(tmp_path):
    s = load_scenario(write_map(tmp_path, BASE + "[planner]\nclearance = 0.3\nmax_nodes = 100\nbody = false\n"))
    assert s.planner == {"clearance": 0.3, "max_nodes": 100, "body": False}


def test_car_may_omit_eps_x_and_eps_y(tmp_path):
    s = load_scenario(write_map(tmp_path, CAR))
    assert s.eps_x is None and s.eps_y is None and s.beacons is None and s.obstacles == []
    assert s.state_box.dim == 3 and s.start.shape == (3,) and s.goal.shape == (2,)


def test_bundled_robot_maze():
    s = load_scenario(ROBOT_MAZE)
    assert s.system == "robot" and len(s.obstacles) >= 14
    assert s.state_box == Box([-1, -1], [10, 10]) and s.control_box == Box([-0.25, -0.25], [0.25, 0.25])
    for e in (s.eps_x, s.eps_y, s.eps_u):
        np.testing.assert_array_equal(e, [0.05, 0.05])
    assert s.start[0] > 8 and s.start[1] > 8 and s.goal[0] < 1 and s.goal[1] < 1  # opposite corners


def _square_can_travel(s, side: float, h: float = 0.05) -> bool:
    """Flood fill on a grid: can an axis-aligned square of the given side slide from start to goal?"""
    r = side / 2
    xs = np.arange(s.plane_box.lower[0] + r, s.plane_box.upper[0] - r + 1e-9, h)
    ys = np.arange(s.plane_box.lower[1] + r, s.plane_box.upper[1] - r + 1e-9, h)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    free = np.ones(X.shape, bool)
    for o in s.obstacles:
        free &= ~((X >= o.lower[0] - r) & (X <= o.upper[0] + r) & (Y >= o.lower[1] - r) & (Y <= o.upper[1] + r))
    idx = lambda p: (int(np.argmin(abs(xs - p[0]))), int(np.argmin(abs(ys - p[1]))))
    a, b = idx(s.start), idx(s.goal)
    assert free[a] and free[b]
    seen, todo = {a}, [a]
    while todo:
        i, j = todo.pop()
        for n in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if 0 <= n[0] < X.shape[0] and 0 <= n[1] < X.shape[1] and free[n] and n not in seen:
                seen.add(n)
                todo.append(n)
    return b in seen


def test_bundled_maze_passages_are_wide_enough():
    """A 0.8-wide square gets from start to goal, a 1.1-wide one does not (the passages are narrow)."""
    s = load_scenario(ROBOT_MAZE)
    assert _square_can_travel(s, 0.8)
    assert not _square_can_travel(s, 1.1)


@pytest.mark.skipif(not CAR_MAZE.exists(), reason="car maze not written yet")
def test_bundled_car_maze():
    s = load_scenario(CAR_MAZE)
    assert s.system == "car" and s.state_box.dim == 3


def sub(pattern: str, repl: str, text: str = BASE) -> str:
    out, n = re.subn(pattern, repl, text, count=1, flags=re.M)
    assert n == 1, pattern
    return out


# (mutated text, words the message must contain)
BAD = [
    (sub(r"^state_lower.*$", "state_lower = [11.0, -1.0]"), ["[bounds]", "state_lower"]),
    (sub(r"^control_upper.*$", "control_upper = [0.25]"), ["[bounds]", "control_upper", "expected 2"]),
    (sub(r"^eps_u.*$", "eps_u = [-0.1, 0.05]"), ["[uncertainty]", "eps_u", ">= 0", "-0.1"]),
    (sub(r"^eps_x.*$", "eps_x = [nan, 0.05]"), ["[uncertainty]", "eps_x", "finite"]),
    (sub(r"^eps_y.*$", "eps_y = [inf, 0.05]"), ["[uncertainty]", "eps_y", "finite"]),
    (sub(r"^eps_y.*$", ""), ["[uncertainty]", "eps_y", "missing"]),
    (sub(r"^eps_x.*$", "eps_x = \"0.05\""), ["[uncertainty]", "eps_x", "list"]),
    (sub(r"^eps_x.*$", "eps_x = [true, 0.05]"), ["[uncertainty]", "eps_x", "number"]),
    (sub(r"^eps_x.*$", "eps_x = [[0.05], 0.05]"), ["[uncertainty]", "eps_x", "number"]),
    (sub(r"^eps_x.*$", "eps_x = [1" + "0" * 400 + ", 0.05]"), ["[uncertainty]", "eps_x", "too large"]),
    (sub(r"^system.*$", 'system = "boat"'), ["system", "boat"]),
    (sub(r"^system.*$", "system = 3"), ["system", "unknown system"]),
    (sub(r"^system.*$", ""), ["system", "missing"]),
    (BASE + "[weather]\nrain = 1\n", ["[weather]", "unknown top-level"]),
    (sub(r"^goal .*$", "goal = [20.0, 0.0]"), ["[task]", "goal", "outside"]),
    (sub(r"^start .*$", "start = [2.5, 2.5]"), ["[task]", "start", "inside obstacle"]),
    (sub(r"^start .*$", "start = [3.0, 3.0]"), ["[task]", "start", "inside obstacle"]),   # closed box
    (sub(r"^goal .*$", "goal = [7.5, 10.0]"), ["[task]", "goal", "inside obstacle"]),     # the clipped wall
    (sub(r"^start .*$", "start = [9.0]"), ["[task]", "start", "expected 2"]),
    (sub(r"^goal .*$", ""), ["[task]", "goal", "missing"]),
    (sub(r"^lower = \[7.0, 5.0\]$", "lower = [9.0, 5.0]"), ["[[obstacles]] #1", "lower"]),
    (sub(r"^lower = \[2.0, 2.0\]$", "lower = [20.0, 20.0]\nupper = [21.0, 21.0]").replace(
        "upper = [21.0, 21.0]\nupper = [3.0, 3.0]", "upper = [21.0, 21.0]"), ["[[obstacles]] #2", "outside"]),
    (sub(r"^upper = \[3.0, 3.0\]$", ""), ["[[obstacles]] #2", "upper", "missing"]),
    (sub(r"^upper = \[3.0, 3.0\]$", "upper = [3.0, 3.0]\ncolour = 1"), ["[[obstacles]] #2", "colour", "unknown key"]),
    (sub(r"^position = \[5.0, 0.0\]$", "position = [5.0]"), ["[[beacons]] #2", "position"]),
    (sub(r"^\[task\]$", "[task]\nspeed = 3"), ["[task]", "speed", "unknown key"]),
    (sub(r"^\[uncertainty\]\n(.*\n){3}", ""), ["[uncertainty]", "missing table"]),
    ("obstacles = 3\n" + BASE.split("[[obstacles]]")[0], ["[[obstacles]]", "array of tables"]),
    ('system = "robot"\nbounds = 5\n' + BASE[BASE.index("[uncertainty]"):], ["[bounds]", "expected a table"]),
    (BASE + "[planner]\nclearance = -1.0\n", ["[planner]", "clearance", ">= 0"]),
    (BASE + "[planner]\nmax_nodes = 2.5\n", ["[planner]", "max_nodes", "integer"]),
    (BASE + "[planner]\nbody = 1\n", ["[planner]", "body", "true or false"]),
    (BASE + "[planner]\ngoal_bias = 1.5\n", ["[planner]", "goal_bias", "[0, 1]"]),
    (BASE + "[planner]\nspeed = 1.5\n", ["[planner]", "speed", "unknown key"]),
    (BASE + "[guard]\nhorizon = 0\n", ["[guard]", "horizon", "integer in 1..50"]),
    (BASE + "[guard]\nhorizon = 2.5\n", ["[guard]", "horizon", "integer in 1..50"]),
    (BASE + "[guard]\nhorizon = true\n", ["[guard]", "horizon", "integer in 1..50"]),
    (BASE + "[guard]\nhorizon = 51\n", ["[guard]", "horizon", "integer in 1..50", "51"]),
    (BASE + "[guard]\nsteps = 3\n", ["[guard]", "steps", "unknown key"]),
    # a TOML integer past the float range (the fuzzer found float() raising OverflowError here)
    (BASE + "[guard]\ndeadline = " + "9" * 400 + "\n", ["[guard]", "deadline", "positive number of seconds"]),
    (BASE + "[guard]\ndeadline = 0\n", ["[guard]", "deadline", "positive number of seconds"]),
    ("system = \"robot\"\n[bounds\n", ["not valid TOML"]),
    (CAR.replace("eps_u = [0.01, 0.0087]", "eps_u = [0.01, 0.0087]\neps_x = [0.1, 0.1]"),
     ["[uncertainty]", "eps_x", "expected 3"]),
    (CAR.replace("start = [-40.0, -40.0, 0.0]", "start = [-40.0, -40.0, 4.0]"), ["[task]", "start", "outside"]),
]


@pytest.mark.parametrize("text,words", BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_bad_input_names_file_table_field(tmp_path, text, words):
    p = write_map(tmp_path, text, "bad_map.toml")
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    msg = str(ei.value)
    assert msg.startswith(f"{p}: "), msg
    for w in words:
        assert w in msg, (w, msg)
    assert "\n" not in msg


def test_missing_file_and_not_utf8(tmp_path):
    with pytest.raises(ScenarioError, match="no such map file") as ei:
        load_scenario(tmp_path / "nope.toml")
    assert "nope.toml" in str(ei.value)
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ScenarioError, match="bin.toml"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match="is a folder"):
        load_scenario(tmp_path)   # a directory


def test_scenario_error_is_value_error():
    assert issubclass(ScenarioError, ValueError)


# -- fuzzing: random mutations of a valid file give a Scenario or a ScenarioError, never anything else --------------

TOML_VALUES = st.sampled_from(["1", "-1", "0.0", "1e400", "-inf", "nan", "true", '"x"', "[]", "[1]", "[1, 2]",
                               "[1, 2, 3]", "[1.0, 2.0, 3.0, 4.0]", "[[1, 2]]", "{a = 1}", "[true, 1]", "[\"a\", 1]",
                               "[-0.1, 0.2]", "[20.0, 20.0]", "[2.5, 2.5]", "9" * 400, "[" + "9" * 400 + ", 1]"])


@st.composite
def mutated(draw):
    lines = draw(st.sampled_from([BASE, CAR])).splitlines()
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["value", "delete", "dup", "chars", "header"]))
        i = draw(st.integers(0, len(lines) - 1))
        if kind == "value" and "=" in lines[i]:
            lines[i] = lines[i].split("=")[0] + "= " + draw(TOML_VALUES)
        elif kind == "delete":
            del lines[i]
        elif kind == "dup":
            lines.insert(i, lines[i])
        elif kind == "chars":
            s = lines[i]
            j = draw(st.integers(0, len(s)))
            lines[i] = s[:j] + draw(st.text(string.printable, max_size=3)) + s[j + draw(st.integers(0, 3)):]
        else:
            lines.insert(i, draw(st.sampled_from(["[bounds]", "[[obstacles]]", "[task]", "[x]", "[[beacons]]",
                                                  "[planner]", "system = \"car\""])))
        if not lines:
            lines = [""]
    return "\n".join(lines) + "\n"


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=mutated())
def test_fuzz_loader_only_raises_scenario_error(tmp_path, text):
    p = write_map(tmp_path, text, "fuzz.toml")
    try:
        s = load_scenario(p)
    except ScenarioError as exc:
        assert str(exc).startswith(f"{p}: ")
        return
    # a file that loads is self-consistent
    assert s.state_box.contains(s.start) and s.plane_box.contains(s.goal)
    assert all(s.plane_box.contains_box(o) for o in s.obstacles)
    assert not any(o.contains(s.start[:2]) or o.contains(s.goal) for o in s.obstacles)
