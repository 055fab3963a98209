"""`rrtguard invariant` and the map key [guard] invariant (issue 16): compute, reuse, use, refuse."""
import json
import subprocess
import sys

import numpy as np
from conftest import ROBOT_MAZE

from rrtguard.control.invariant import InvariantSet


def run_cli(*args):
    p = subprocess.run([sys.executable, "-m", "rrtguard.cli", "--quiet", *map(str, args)], capture_output=True,
                       text=True)
    return p.returncode, p.stdout, p.stderr


def _map(tmp_path, name, invariant_line, text=None):
    text = (text or ROBOT_MAZE.read_text()) + f"\n[guard]\n{invariant_line}\n"
    p = tmp_path / name
    p.write_text(text)
    return p


def test_compute_reuse_and_track_inside_C(tmp_path):
    out = tmp_path / "c.npz"
    m = _map(tmp_path, "m.toml", 'invariant = "c.npz"')   # the map may name the file before it exists
    code, stdout, stderr = run_cli("invariant", m, "--out", out, "--cells", 110, "--controls", 5)
    assert code == 0, stderr
    assert len(stdout.strip().splitlines()) == 1 and "cells" in stdout and "volume fraction" in stdout
    assert out.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"
    C = InvariantSet.load(out)
    assert 0.5 < C.volume_fraction < 1 and C.mask.shape == (110, 110)
    code, stdout, _ = run_cli("invariant", ROBOT_MAZE, "--out", out, "--cells", 110, "--controls", 5)
    assert code == 0 and "reused" in stdout
    run = tmp_path / "run"
    code, stdout, stderr = run_cli("plan-and-track", m, "--out", run, "--seed", 1, "--disturbance", "corners")
    assert code == 0, stderr
    summary = json.loads((run / "summary.json").read_text())
    assert summary["reached_goal"] and summary["collisions"] == 0
    assert summary["a2_broken_steps"] == 0 and "eps_y was exceeded" not in stderr   # the map's eps_y is C's
    trace = json.loads((run / "trace.json").read_text())
    assert np.all(C.contains(np.array([r["x_next"] for r in trace])))    # every true state stayed in C
    assert all(C.contains(np.array(r["box_upper"])) for r in trace)     # and so did every certified box
    plan = json.loads((run / "plan.json").read_text())
    assert np.all(C.contains(np.array(plan["nodes"])))                  # tree nodes inside C


def test_bad_invariant_files_one_line_exit_2(tmp_path):
    code, _, stderr = run_cli("plan-and-track", _map(tmp_path, "a.toml", 'invariant = "missing.npz"'), "--out",
                              tmp_path / "r1")
    assert code == 2 and "missing.npz: invariant file not found" in stderr and len(stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r1").exists()
    code, _, stderr = run_cli("campaign", _map(tmp_path, "b.toml", 'invariant = "missing.npz"'), "--seeds", 1,
                              "--workers", 1, "--out", tmp_path / "camp")
    assert code == 2 and "missing.npz" in stderr
    code, _, stderr = run_cli("plan-and-track", _map(tmp_path, "c.toml", "invariant = 3"), "--out", tmp_path / "r2")
    assert code == 2 and "[guard] invariant" in stderr
    # a set computed for this map, used by a map with another eps_x: refused, naming the file and the field
    out = tmp_path / "c.npz"
    assert run_cli("invariant", ROBOT_MAZE, "--out", out, "--cells", 16, "--controls", 3)[0] == 0
    other = ROBOT_MAZE.read_text().replace("eps_x = [0.05, 0.05]", "eps_x = [0.04, 0.04]")
    code, _, stderr = run_cli("plan-and-track", _map(tmp_path, "d.toml", 'invariant = "c.npz"', other), "--out",
                              tmp_path / "r3")
    assert code == 2 and "c.npz" in stderr and "another eps x" in stderr and len(stderr.strip().splitlines()) == 1
    (tmp_path / "junk.npz").write_bytes(b"junk")
    code, _, stderr = run_cli("plan-and-track", _map(tmp_path, "e.toml", 'invariant = "junk.npz"'), "--out",
                              tmp_path / "r4")
    assert code == 2 and "junk.npz: not a valid invariant file" in stderr
    (tmp_path / "afile").write_text("x")
    code, _, stderr = run_cli("invariant", ROBOT_MAZE, "--out", tmp_path / "afile" / "c.npz")   # under a file
    assert code == 2 and "is a file, not a folder" in stderr and len(stderr.strip().splitlines()) == 1
    # a missing folder is made, as plan-and-track's --out is
    assert run_cli("invariant", ROBOT_MAZE, "--out", tmp_path / "new" / "c.npz", "--cells", 16, "--controls", 3)[0] == 0
    assert (tmp_path / "new" / "c.npz").is_file()


def test_hull_in_c_is_written_reused_only_for_itself_and_tracked(tmp_path):
    """--hull in-c: the file says so and the line names it; a run with the other hull computes again (the hull is
    one of the options a file is reused for); a map guarded with it still reaches the goal inside C."""
    out = tmp_path / "c.npz"
    m = _map(tmp_path, "m.toml", 'invariant = "c.npz"')
    code, stdout, stderr = run_cli("invariant", m, "--out", out, "--cells", 110, "--controls", 5, "--hull", "in-c")
    assert code == 0, stderr
    assert "hulls in C" in stdout and InvariantSet.load(out).hull == "in C"
    code, stdout, _ = run_cli("invariant", m, "--out", out, "--cells", 110, "--controls", 5, "--hull", "in-c")
    assert code == 0 and "reused" in stdout
    code, stdout, _ = run_cli("invariant", m, "--out", out, "--cells", 110, "--controls", 5)
    assert code == 0 and "reused" not in stdout and InvariantSet.load(out).hull == "measured"
    run_cli("invariant", m, "--out", out, "--cells", 110, "--controls", 5, "--hull", "in-c")
    code, _, stderr = run_cli("plan-and-track", m, "--out", tmp_path / "run", "--seed", 2)
    assert code == 0, stderr
    trace = json.loads((tmp_path / "run" / "trace.json").read_text())
    assert np.all(InvariantSet.load(out).contains(np.array([r["x_next"] for r in trace])))
