"""The rrtguard command (issue 4): files written and parse; bad input gives one line and exit code 2."""
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROBOT_MAZE

from rrtguard.cli import main
from rrtguard.io import load_model
from rrtguard.model import ReluMLP


def run_cli(*args):
    p = subprocess.run([sys.executable, "-m", "rrtguard.cli", "--quiet", *map(str, args)], capture_output=True,
                       text=True)
    return p.returncode, p.stdout, p.stderr


def test_plan_and_track_writes_every_file(tmp_path):
    out = tmp_path / "run"
    code, stdout, stderr = run_cli("plan-and-track", str(ROBOT_MAZE), "--out", out, "--seed", 2,
                                   "--disturbance", "corners")
    assert code == 0, stderr
    summary = json.loads((out / "summary.json").read_text())
    for key in ("system", "reached_goal", "status", "steps", "collisions", "box_escapes", "infeasible_steps",
                "guard_ms", "plan_s", "tree_nodes", "path_waypoints"):
        assert key in summary, key
    assert summary["status"] == "reached" and summary["reached_goal"] and summary["collisions"] == 0
    assert set(summary["guard_ms"]) == {"median", "p90", "p99", "p99.9", "max", "n"}
    trace = json.loads((out / "trace.json").read_text())
    assert len(trace) == summary["steps"]
    for key in ("k", "x", "y", "eps_y", "x_ref", "u_cmd", "u_applied", "box_lower", "box_upper", "x_next"):
        assert key in trace[0], key
    plan = json.loads((out / "plan.json").read_text())
    for key in ("nodes", "edges", "controls", "path", "reference"):
        assert key in plan, key
    assert len(plan["edges"]) == len(plan["controls"]) == len(plan["nodes"]) - 1
    assert summary["tree_nodes"] == len(plan["nodes"]) and summary["path_waypoints"] == len(plan["reference"])
    # anyone can recompute every box from model.npz and the trace: check a few steps with plain interval arithmetic
    # (the input set is the measured box cap X cap the previous step's certified box, which also holds the state)
    model = load_model(out / "model.npz")
    eps_x, eps_u = np.full(2, 0.05), np.full(2, 0.05)
    for k in range(1, len(trace), max(1, len(trace) // 10)):
        r, prev = trace[k], trace[k - 1]
        y, ey, u = np.array(r["y"]), np.array(r["eps_y"]), np.array(r["u_cmd"])
        lo = np.r_[np.maximum(np.maximum(y - ey, -1), prev["box_lower"]), np.maximum(u - eps_u, -0.25)]
        hi = np.r_[np.minimum(np.minimum(y + ey, 10), prev["box_upper"]), np.minimum(u + eps_u, 0.25)]
        a, b = model.output_bounds(lo, hi)
        assert np.allclose(a - eps_x, r["box_lower"], atol=1e-9) and np.allclose(b + eps_x, r["box_upper"], atol=1e-9)
    for png in ("plan.png", "track.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("content,needle", [
    ("system = 'robot'\n[bounds\n", "robot_bad.toml"),
    ("system = 'boat'\n", "system"),
])
def test_bad_map_one_line_exit_2(tmp_path, content, needle):
    bad = tmp_path / "robot_bad.toml"
    bad.write_text(content)
    out = tmp_path / "out"
    code, stdout, stderr = run_cli("plan-and-track", bad, "--out", out)
    assert code == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rrtguard: error:") and needle in lines[0], stderr
    assert "Traceback" not in stderr
    assert not out.exists(), "bad input must leave nothing written"


def test_missing_map_exit_2(tmp_path):
    code, _, stderr = run_cli("plan-and-track", tmp_path / "nope.toml", "--out", tmp_path / "o")
    assert code == 2 and "nope.toml" in stderr and len(stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_wrong_model_shape_exit_2(tmp_path):
    m = ReluMLP([(np.ones((3, 5)), np.zeros(3)), (np.ones((3, 3)), np.zeros(3))])
    m.save(tmp_path / "m.npz")
    code, _, stderr = run_cli("plan-and-track", str(ROBOT_MAZE), "--model", tmp_path / "m.npz",
                              "--out", tmp_path / "o")
    assert code == 2 and "m.npz" in stderr and "inputs" in stderr and "Traceback" not in stderr
    assert not (tmp_path / "o").exists()


def test_nan_model_exit_2(tmp_path):
    np.savez(tmp_path / "nan.npz", W0=np.full((2, 4), np.nan), b0=np.zeros(2))
    code, _, stderr = run_cli("plan-and-track", str(ROBOT_MAZE), "--model", tmp_path / "nan.npz",
                              "--out", tmp_path / "o")
    assert code == 2 and "NaN" in stderr and "Traceback" not in stderr


def test_help_explains():
    code, stdout, _ = run_cli("--help")
    assert code == 0 and "plan-and-track" in stdout and "safety guard" in stdout
    code, stdout, _ = run_cli("plan-and-track", "--help")
    assert code == 0 and "--disturbance" in stdout and "corners" in stdout and "--model" in stdout


def test_bad_arguments_exit_2(tmp_path):
    assert main(["plan-and-track", str(ROBOT_MAZE), "--max-steps", "0", "--out", str(tmp_path / "o")]) == 2
    code, _, stderr = run_cli("plan-and-track", str(ROBOT_MAZE), "--disturbance", "gale")
    assert code == 2 and "gale" in stderr


@pytest.mark.parametrize("value", ["0", "-2", "2.5", "three"])
def test_bad_horizon_flag_is_one_line_exit_2(tmp_path, value):
    out = tmp_path / "never"
    code, stdout, stderr = run_cli("plan-and-track", str(ROBOT_MAZE), "--out", out, "--horizon", value)
    assert code == 2, stderr
    assert "--horizon" in stderr and len(stderr.strip().splitlines()) == 1, stderr
    assert not out.exists()


def test_map_horizon_sets_the_guard(tmp_path):
    from rrtguard.systems import load_scenario, make_platform

    p = tmp_path / "h.toml"
    p.write_text(ROBOT_MAZE.read_text() + "\n[guard]\nhorizon = 3\n")
    pf = make_platform(load_scenario(p))
    assert pf.horizon == 3 and pf.make_guard().horizon == 3
    assert make_platform(load_scenario(p), horizon=2).make_guard().horizon == 2   # the flag wins


def test_phase_planes_are_not_squashed_and_one_plan_time_is_used():
    """A plane whose sides differ by more than MAX_EQUAL_ASPECT is drawn with a free aspect (a phase plane with plain
    names was a thin strip); the plan time of plan_once is the one the plan carries (summary, plan.json, title)."""
    from types import SimpleNamespace

    from rrtguard.boxes import Box
    from rrtguard.plotting import MAX_EQUAL_ASPECT, equal_aspect
    from rrtguard.run import plan_once
    from rrtguard.systems import load_scenario, make_platform

    strip = SimpleNamespace(scenario=SimpleNamespace(plane_box=Box([-1.2, -0.07], [0.6, 0.07])), equal_aspect=True)
    square = SimpleNamespace(scenario=SimpleNamespace(plane_box=Box([0, 0], [10, 10])), equal_aspect=True)
    assert not equal_aspect(strip) and equal_aspect(square) and MAX_EQUAL_ASPECT > 1
    p = make_platform(load_scenario(ROBOT_MAZE))
    plan = plan_once(p, seed=0)
    assert plan.result is not None and plan.result.plan_s == plan.seconds


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "soon"])
def test_bad_deadline_flag_is_one_line_exit_2(tmp_path, value):
    out = tmp_path / "never"
    code, _, stderr = run_cli("plan-and-track", str(ROBOT_MAZE), "--out", out, "--deadline", value)
    assert code == 2 and "--deadline" in stderr and len(stderr.strip().splitlines()) == 1, stderr
    assert not out.exists()


def test_deadline_flag_overrides_the_map_and_quiet_goes_anywhere(tmp_path):
    """--deadline S|off replaces the map's [guard] deadline (summary.json says which one ran); --quiet is accepted
    after the command as before it."""
    from conftest import DATA

    from rrtguard.cli import build_parser

    for argv in (["--quiet", "campaign", "m.toml"], ["campaign", "m.toml", "--quiet"]):
        assert build_parser().parse_args(argv).quiet is True
    assert build_parser().parse_args(["campaign", "m.toml"]).quiet is False
    room = DATA / "small_room.toml"   # its map says [guard] deadline = "off"
    for flag, want in ((None, None), ("0.25", 0.25)):
        out = tmp_path / f"o{want}"
        extra = [] if flag is None else ["--deadline", flag]
        assert main(["plan-and-track", str(room), "--out", str(out), "--quiet", *extra]) == 0
        assert json.loads((out / "summary.json").read_text())["deadline_s"] == want
    out = tmp_path / "robot_off"
    assert main(["plan-and-track", str(ROBOT_MAZE), "--out", str(out), "--deadline", "off", "--quiet"]) == 0
    assert json.loads((out / "summary.json").read_text())["deadline_s"] is None


def test_campaign_deadline_is_part_of_the_runs_digest_only_when_given():
    from rrtguard.campaign import make_specs

    a, = make_specs([str(ROBOT_MAZE)], [0], ["uniform"])
    b, = make_specs([str(ROBOT_MAZE)], [0], ["uniform"], deadline=0.02)
    assert "deadline" not in a.options and b.options["deadline"] == 0.02


def test_campaign_model_replaces_every_maps_net_and_is_in_the_digest(tmp_path):
    """campaign --model: a file of the wrong shape is one line and exit 2 before any run; the robot's own net saved
    to a file runs and reaches, and so does the same function with other weights; each run's digest is its own."""
    from rrtguard.model import robot_net

    bad = ReluMLP([(np.ones((3, 5)), np.zeros(3)), (np.ones((3, 3)), np.zeros(3))])
    bad.save(tmp_path / "bad.npz")
    code, _, stderr = run_cli("campaign", str(ROBOT_MAZE), "--model", tmp_path / "bad.npz", "--seeds", "1",
                              "--disturbance", "uniform", "--workers", "1", "--out", tmp_path / "c0", "--quiet")
    assert code == 2 and "bad.npz" in stderr and len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr
    assert not (tmp_path / "c0").exists()

    def digest(extra, out):
        assert main(["campaign", str(ROBOT_MAZE), "--seeds", "1", "--disturbance", "uniform", "--workers", "1",
                     "--out", str(tmp_path / out), "--quiet", *extra]) == 0
        rec, = [json.loads(line) for line in (tmp_path / out / "runs.jsonl").read_text().splitlines()]
        assert rec["status"] == "reached"
        return rec["digest"]

    robot_net().save(tmp_path / "same.npz")
    (W, b), (W2, b2) = robot_net().layers   # the same function, other weights: ReLU(2 z) = 2 ReLU(z), exactly
    ReluMLP([(2 * W, 2 * b), (W2 / 2, b2)]).save(tmp_path / "scaled.npz")
    own = digest([], "c1")
    same = digest(["--model", str(tmp_path / "same.npz")], "c2")   # the same weights; the option names the file
    scaled = digest(["--model", str(tmp_path / "scaled.npz")], "c3")
    assert len({own, same, scaled}) == 3
