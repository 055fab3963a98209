"""The safety campaign (issue 7): adversarial disturbances, resumable results, process pool and Dask.

A small room map keeps every run to a few dozen steps; the whole file runs a few hundred closed-loop steps.
"""
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import map_text
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rrtguard.adversary import Adversary, hazard_clearance
from rrtguard.boxes import Box
from rrtguard.campaign import MODES, RunLog, RunSpec, aggregate, make_specs, run_campaign, run_one
from rrtguard.cli import main
from rrtguard.scenario import Scenario
from rrtguard.systems import make_platform
from rrtguard.tracking import track

SMALL_MAP = map_text("small_room.toml")

# fields that depend only on (map, seed, mode), not on where or when the run was executed
DETERMINISTIC = ("status", "steps", "collisions", "box_escapes", "infeasible_steps", "min_clearance", "path_waypoints")


@pytest.fixture(scope="module")
def small_map(tmp_path_factory):
    p = tmp_path_factory.mktemp("maps") / "small.toml"
    p.write_text(SMALL_MAP)
    return str(p)


@pytest.fixture(scope="module")
def serial(small_map, tmp_path_factory):
    """The reference campaign, in this process: 2 seeds x 3 modes."""
    out = tmp_path_factory.mktemp("serial")
    summary = run_campaign([small_map], range(2), MODES, out, workers=1, progress=False)
    return out, summary, RunLog(out / "runs.jsonl").read()


def _scenario(eps_x, eps_y, eps_u):
    return Scenario(path=None, system="robot", state_box=Box([0, 0], [5, 5]),
                    control_box=Box([-0.25, -0.25], [0.25, 0.25]), eps_x=np.asarray(eps_x), eps_y=np.asarray(eps_y),
                    eps_u=np.asarray(eps_u), start=np.array([1.0, 1.0]), goal=np.array([4.0, 4.0]),
                    obstacles=[Box([2.0, 1.8], [3.0, 3.2])])


# -- the adversary ------------------------------------------------------------------------
eps = st.lists(st.floats(0.0, 0.2), min_size=2, max_size=2)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ex=eps, ey=eps, eu=eps, x=st.tuples(st.floats(0.1, 4.9), st.floats(0.1, 4.9)),
       u=st.tuples(st.floats(-0.25, 0.25), st.floats(-0.25, 0.25)),
       half=st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0)), seed=st.integers(0, 2**16))
def test_adversary_never_leaves_the_bounds(ex, ey, eu, x, u, half, seed):
    setup = make_platform(_scenario(ex, ey, eu))
    adv = Adversary(setup)
    rng = np.random.default_rng(seed)
    x = np.asarray(x)
    adv.begin_step(x)
    w_y = adv.draw(rng, setup.sensor.eps_y)
    sol = SimpleNamespace(box=Box.from_center(x + np.asarray(u), np.asarray(half)), u=np.asarray(u))
    w_u = adv.actuator(x, np.asarray(u), sol)
    w_x = adv.model_error(x, np.clip(np.asarray(u) + w_u, -0.25, 0.25), sol)
    for w, e in ((w_y, ey), (w_u, eu), (w_x, ex)):
        assert w.shape == (2,)
        assert np.all(np.abs(w) <= np.asarray(e)), (w, e)
    # noise of another shape (e.g. beacon ranges) is still inside its own box
    e5 = np.linspace(0.0, 0.3, 5)
    assert np.all(np.abs(adv.draw(rng, e5)) <= e5)


def _car_setup():
    """The car's real parts (dynamics, body, beacons) on a small map; the adversary never calls the model."""

    sc = Scenario(path=None, system="car", state_box=Box([-50, -50, -np.pi], [50, 50, np.pi]),
                  control_box=Box([2.0, -0.6], [5.0, 0.6]), eps_x=np.array([0.02, 0.02, 0.03]), eps_y=None,
                  eps_u=np.array([0.01, np.deg2rad(0.5)]), start=np.array([-40.0, -40.0, 0.0]),
                  goal=np.array([40.0, 40.0]), obstacles=[Box([-10, -10], [10, 10])])
    return make_platform(sc)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(x=st.tuples(st.floats(-45, 45), st.floats(-45, 45), st.floats(-3.1, 3.1)),
       u=st.tuples(st.floats(2.0, 5.0), st.floats(-0.6, 0.6)), seed=st.integers(0, 2**16))
def test_car_adversary_never_leaves_the_bounds(x, u, seed):
    setup = _car_setup()
    adv = Adversary(setup)
    rng = np.random.default_rng(seed)
    x, u = np.asarray(x), np.asarray(u)
    adv.begin_step(x)
    K = len(setup.sensor.beacons)
    e = np.r_[np.full(K, setup.sensor.range_noise), np.full(K, setup.sensor.bearing_noise)]
    w = adv.draw(rng, e)
    assert w.shape == e.shape and np.all(np.abs(w) <= e)
    nxt = setup.truth.step(x, u)
    sol = SimpleNamespace(box=Box.from_center(nxt, [0.3, 0.3, 0.05]), u=u)
    w_u = adv.actuator(x, u, sol)
    assert np.all(np.abs(w_u) <= setup.eps_u)
    # the push is the best of the candidates: no vertex of W_u lands closer to the worst corner
    t = adv.worst_corner(sol)
    scale = sol.box.half_width
    step = setup.truth.step
    dist = lambda w_: float((((step(x, setup.scenario.control_box.clip_point(u + w_)) - t) / scale) ** 2).sum())
    assert all(dist(w_u) <= dist(c) + 1e-12 for c in Box(-setup.eps_u, setup.eps_u).corners())
    # the worst corner really is the box vertex with the least clearance
    assert hazard_clearance(setup, t) == min(hazard_clearance(setup, c) for c in sol.box.corners())


def test_measurement_is_biased_away_from_the_nearest_obstacle():
    setup = make_platform(_scenario([0.05] * 2, [0.05] * 2, [0.05] * 2))
    adv = Adversary(setup)
    rng = np.random.default_rng(0)
    for x, away in (([1.7, 2.5], [-1, 0]), ([3.3, 2.5], [1, 0]), ([2.5, 1.5], [0, -1]), ([2.5, 3.5], [0, 1])):
        adv.begin_step(np.array(x))
        w = adv.draw(rng, np.array([0.05, 0.05]))
        # the component across the gap points away from the obstacle: the guard sees more room
        j = int(np.flatnonzero(away)[0])
        assert np.sign(w[j]) == away[j], (x, w)
        # and the true clearance is smaller than the clearance the measurement suggests
        assert hazard_clearance(setup, x) < hazard_clearance(setup, np.array(x) + w)


def test_adversary_matches_the_brute_force_worst_case(small_map):
    """One step from states near the obstacle: over every vertex choice of (w_y, w_u, w_x) (the guard re-solved
    for each measurement), no combination brings the true next state closer to a hazard than the adversary."""
    import itertools

    from rrtguard.systems import load_scenario

    sc = load_scenario(small_map)
    setup = make_platform(sc)
    guard = setup.make_guard()
    U, e = sc.control_box, 0.05
    rng = np.random.default_rng(0)
    checked = 0
    for x in ([1.6, 2.5], [3.4, 2.0], [2.5, 1.4], [2.6, 3.6], [1.65, 1.5], [1.7, 3.5]):
        x = np.asarray(x)
        for ref in ([2.5, 0.5], [2.5, 4.5], [4.0, 4.0], [1.0, 1.0]):
            adv = Adversary(setup)
            adv.begin_step(x)
            w_y = adv.draw(rng, setup.sensor.eps_y)
            sol = guard.solve(x + w_y, setup.sensor.eps_y, np.asarray(ref))
            if sol.status != "optimal":
                continue
            u = U.clip_point(sol.u + adv.actuator(x, sol.u, sol))
            c_adv = hazard_clearance(setup, x + u + adv.model_error(x, u, sol))
            worst = np.inf
            for sy in itertools.product((-1, 1), repeat=2):
                s2 = guard.solve(x + e * np.asarray(sy), setup.sensor.eps_y, np.asarray(ref))
                if s2.status != "optimal":
                    continue
                for su in itertools.product((-1, 0, 1), repeat=2):
                    for sx in itertools.product((-1, 1), repeat=2):
                        xn = x + U.clip_point(s2.u + e * np.asarray(su)) + e * np.asarray(sx)
                        worst = min(worst, hazard_clearance(setup, xn))
            assert c_adv <= worst + 1e-9, (x, ref, c_adv, worst)
            checked += 1
    assert checked >= 16


def _margin_to_boundary(r):
    lo, hi, xn = (np.asarray(r[k]) for k in ("box_lower", "box_upper", "x_next"))
    return float(np.min(np.minimum(xn - lo, hi - xn) / np.maximum(hi - lo, 1e-12)))


def test_adversary_drives_the_true_state_onto_the_certified_box(small_map):
    from rrtguard.systems import load_scenario

    sc = load_scenario(small_map)
    setup = make_platform(sc)
    ref = setup.plan(seed=0).reference
    adv = track(setup, ref, seed=0, disturbance="adversarial", adversary=Adversary(setup), max_steps=200)
    uni = track(setup, ref, seed=0, disturbance="uniform", max_steps=200)
    assert adv.collisions == 0 and adv.box_escapes == 0 and adv.status == "reached", adv.message
    for r in adv.trace_json():   # still safe: every true next state inside its certified box
        assert Box(r["box_lower"], r["box_upper"]).contains(r["x_next"])
    # where the commanded control leaves room for the full actuator push, the true state lands on the
    # certified box's boundary (almost always: the greedy direction can flip when the nearest hazard
    # changes): the adversary realises the worst case the certificate allows, random draws do not
    free = [r for r in adv.trace_json() if np.all(np.abs(np.asarray(r["u_cmd"])) <= 0.25 - 0.05)]
    assert len(free) >= 5, "too few unclipped steps to check"
    assert np.mean([_margin_to_boundary(r) < 1e-6 for r in free]) >= 0.75
    assert np.median([_margin_to_boundary(r) for r in uni.trace_json()]) > 0.05


# -- the results file ---------------------------------------------------------------------
def _rec(seed: int, **kw) -> dict:
    from rrtguard.runrecord import empty_record

    return empty_record(map="m", seed=seed, disturbance="uniform", status="stuck", steps=3) | kw


def test_runlog_skips_a_torn_last_line_and_repairs_it(tmp_path):
    log = RunLog(tmp_path / "runs.jsonl")
    assert log.read() == []
    a, b = _rec(0), _rec(1, steps=4)
    log.append(a)
    with open(log.path, "ab") as f:           # a crash in the middle of the second write
        f.write(json.dumps(b).encode()[:17])
    assert log.read_all() == ([a], [])       # a torn last line is neither a record nor a problem
    assert log.repair() == 17
    log.append(b)
    assert log.read() == [a, b]
    assert log.path.read_bytes().count(b"\n") == 2


def test_runlog_sets_a_corrupt_complete_line_aside(tmp_path):
    p = tmp_path / "runs.jsonl"
    good = json.dumps(_rec(0))
    p.write_text(f'{good}\n{{not json}}\n{json.dumps(_rec(1) | {"disturbance": "x"})}\n[1, 2]\n')
    records, problems = RunLog(p).read_all()
    assert records == [json.loads(good)]
    assert [q.split(": ", 1)[0] for q in problems] == [f"{p} line 2", f"{p} line 3", f"{p} line 4"]
    assert "not a JSON record" in problems[0] and "disturbance is 'x'" in problems[1]
    assert "not a JSON object" in problems[2]


def test_make_specs_rejects_unknown_modes():
    assert len(make_specs(["a.toml", "b.toml"], range(3), MODES)) == 18
    assert len(make_specs(["a.toml", "./a.toml"], [0, 0, 1], ["uniform"])) == 2   # each key once
    with pytest.raises(ValueError, match="unknown mode 'worst'"):
        make_specs(["a.toml"], [0], ["worst"])


# -- campaigns ----------------------------------------------------------------------------
def test_serial_campaign_is_safe_and_aggregates(serial):
    out, summary, records = serial
    assert len(records) == 6
    assert len({(r["map"], r["seed"], r["disturbance"]) for r in records}) == 6
    for r in records:
        assert r["status"] == "reached", r["message"]
        assert r["collisions"] == 0 and r["box_escapes"] == 0
        assert r["guard_ms"]["n"] == len(r["guard_ms_samples"]) == r["steps"] + r["infeasible_steps"]
        assert r["min_clearance"] > 0 and r["wall_s"] > 0
    on_disk = json.loads((out / "campaign.json").read_text())
    assert on_disk["runs"] == 6 and on_disk["steps"] == sum(r["steps"] for r in records)
    assert on_disk["collisions"] == 0 and on_disk["box_escapes"] == 0 and on_disk["error"] == 0
    assert on_disk["min_clearance"] == min(r["min_clearance"] for r in records)
    samples = np.concatenate([r["guard_ms_samples"] for r in records])
    g = on_disk["guard_ms"]
    for k, q in (("median", 50), ("p90", 90), ("p99", 99), ("p99.9", 99.9), ("max", 100)):
        assert g[k] == pytest.approx(np.percentile(samples, q), abs=1e-4), k
    assert g["n"] == samples.size and g["median"] <= g["p90"] <= g["p99"] <= g["p99.9"] <= g["max"]
    plan_s = [r["plan_s"] for r in records]
    assert on_disk["plan_s"]["max"] == pytest.approx(max(plan_s), abs=1e-4) and on_disk["plan_s"]["n"] == 6
    assert sum(v["runs"] for v in on_disk["by_disturbance"].values()) == 6
    assert (out / "campaign.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*tmp*"))


def test_aggregate_reports_why_runs_were_stuck():
    recs = [{"map": "m", "seed": 0, "disturbance": "uniform", "status": "stuck", "steps": 5, "collisions": 0,
             "box_escapes": 0, "infeasible_steps": 4, "min_clearance": 0.3, "guard_ms_samples": [1.0, 2.0],
             "message": "step 5: no certified control"},
            {"map": "m", "seed": 1, "disturbance": "corners", "status": "reached", "steps": 7, "collisions": 0,
             "box_escapes": 0, "infeasible_steps": 0, "min_clearance": 0.2, "guard_ms_samples": [3.0],
             "message": "ok"}]
    s = aggregate(recs)
    assert (s["runs"], s["steps"], s["stuck"], s["reached"], s["min_clearance"]) == (2, 12, 1, 1, 0.2)
    assert s["not_reached"] == [{"map": "m", "seed": 0, "disturbance": "uniform", "status": "stuck", "steps": 5,
                                 "message": "step 5: no certified control"}]
    assert s["guard_ms"]["median"] == 2.0 and s["guard_ms"]["max"] == 3.0 and s["guard_ms"]["n"] == 3


def test_interrupted_campaign_resumes_without_loss(serial, small_map, tmp_path):
    _, _, records = serial
    full = (serial[0] / "runs.jsonl").read_bytes().split(b"\n")
    kept = b"\n".join(full[:3]) + b"\n" + full[3][: len(full[3]) // 2]   # 3 runs done, the 4th torn mid-write
    (tmp_path / "runs.jsonl").write_bytes(kept)
    seen = []
    s = run_campaign([small_map], range(2), MODES, tmp_path, progress=False, on_record=seen.append)
    assert (s["executed"], s["skipped"]) == (3, 3)
    data = (tmp_path / "runs.jsonl").read_bytes()
    assert data.startswith(b"\n".join(full[:3]) + b"\n")   # the finished runs are untouched
    after = RunLog(tmp_path / "runs.jsonl").read()
    assert len(after) == 6 and data.count(b"\n") == 6
    by_key = {(r["map"], r["seed"], r["disturbance"]): r for r in records}
    for r in after:
        ref = by_key[(r["map"], r["seed"], r["disturbance"])]
        assert all(r[k] == ref[k] for k in DETERMINISTIC)
    # a third call finds nothing to do
    assert run_campaign([small_map], range(2), MODES, tmp_path, progress=False)["executed"] == 0


def _compare(records, reference):
    by_key = {(r["map"], r["seed"], r["disturbance"]): r for r in reference}
    for r in records:
        ref = by_key[(r["map"], r["seed"], r["disturbance"])]
        assert {k: r[k] for k in DETERMINISTIC} == {k: ref[k] for k in DETERMINISTIC}


def test_process_pool_gives_the_same_runs(serial, small_map, tmp_path):
    s = run_campaign([small_map], [1], ["corners", "adversarial"], tmp_path, workers=2, progress=False)
    assert s["executed"] == 2 and s["executor"] == "process pool x2"
    recs = RunLog(tmp_path / "runs.jsonl").read()
    assert len({r["worker"] for r in recs}) >= 1
    _compare(recs, serial[2])


def test_dask_local_cluster_gives_the_same_runs(serial, small_map, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cl, \
            distributed.Client(cl) as client:
        s = run_campaign([small_map], range(2), ["uniform", "adversarial"], tmp_path, client=client, progress=False)
    assert s["executed"] == 4 and s["executor"] == "dask"
    _compare(RunLog(tmp_path / "runs.jsonl").read(), serial[2])


def test_run_one_records_a_planner_failure(tmp_path):
    # the goal is walled in: the planner cannot reach it; the run says so instead of raising
    p = tmp_path / "walled.toml"
    p.write_text(SMALL_MAP.replace('[[obstacles]]\nlower = [2.0, 1.8]\nupper = [3.0, 3.2]\n',
                                   '[[obstacles]]\nlower = [3.0, 0.0]\nupper = [3.5, 5.0]\n'))
    r = run_one(RunSpec(str(p), 0, "uniform", max_steps=50, plan_time=1.0))
    assert r["status"] == "no_plan" and r["steps"] == 0 and "planning failed" in r["message"]


# -- the command --------------------------------------------------------------------------
def test_cli_campaign_runs_and_resumes(small_map, tmp_path, capsys):
    out = tmp_path / "c"
    argv = ["--quiet", "campaign", small_map, "--seeds", "1", "--disturbance", "adversarial", "--workers", "1",
            "--out", str(out)]
    assert main(argv) == 0
    first = capsys.readouterr().out
    assert "1 runs (1 run now" in first and "collisions 0, box escapes 0" in first
    assert {p.name for p in out.iterdir()} == {"runs.jsonl", "campaign.json", "campaign.png", ".campaign.lock"}
    assert main(argv) == 0
    assert "0 run now, 1 already done" in capsys.readouterr().out


def test_cli_campaign_bad_mode_writes_nothing(small_map, tmp_path, capsys):
    out = tmp_path / "c"
    rc = main(["campaign", small_map, "--disturbance", "uniform,worst", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "unknown mode 'worst'" in err
    assert not out.exists()


def test_killed_campaign_process_resumes_without_loss(serial, small_map, tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "k"
    argv = [sys.executable, "-m", "rrtguard", "--quiet", "campaign", small_map, "--seeds", "2", "--workers", "1",
            "--out", str(out)]
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    runs = out / "runs.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None:
        if runs.exists() and runs.read_bytes().count(b"\n") >= 2:
            break
        time.sleep(0.02)
    p.send_signal(signal.SIGKILL)   # no chance to clean up: the worst kind of interruption
    p.wait(timeout=30)
    before = runs.read_bytes()
    n_before = len(RunLog(runs).read())
    assert n_before >= 2
    s = run_campaign([small_map], range(2), MODES, out, progress=False)
    assert s["skipped"] == n_before and s["executed"] == 6 - n_before
    data = runs.read_bytes()
    assert data.startswith(before[: before.rfind(b"\n") + 1])
    _compare(RunLog(runs).read(), serial[2])
    assert len(RunLog(runs).read()) == 6


def test_beacon_measurements_are_biased_away_from_the_obstacle():
    setup = _car_setup()
    adv = Adversary(setup)
    rng = np.random.default_rng(0)
    zero = lambda r, e: np.zeros_like(e)
    # the car's body reaches 6 m ahead of the rear axle: place it beside the obstacle [-10, 10]^2
    for x, j, away in (([-13.0, 0.0, np.pi / 2], 0, -1), ([13.0, 0.0, np.pi / 2], 0, 1),
                       ([0.0, 13.0, 0.0], 1, 1), ([0.0, -13.0, 0.0], 1, -1)):
        x = np.asarray(x)
        adv.begin_step(x)
        y_adv = setup.sensor.measure(x, rng, adv.draw).y
        y_0 = setup.sensor.measure(x, rng, zero).y
        assert np.sign(y_adv[j] - y_0[j]) == away, (x, y_adv, y_0)


def _children(pid):
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_sigterm_stops_the_pool_workers_and_keeps_finished_runs(serial, small_map, tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "t"
    argv = [sys.executable, "-m", "rrtguard", "--quiet", "campaign", small_map, "--seeds", "4", "--workers", "2",
            "--out", str(out)]
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    runs = out / "runs.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None:
        if runs.exists() and runs.read_bytes().count(b"\n") >= 1:
            break
        time.sleep(0.02)
    kids = _children(p.pid)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    if p.returncode == 0:
        pytest.skip("the campaign finished before it could be interrupted")
    assert p.returncode == 130 and "interrupted" in err and "Traceback" not in err
    assert kids, "no worker process was seen"

    def alive(k):
        try:
            return Path(f"/proc/{k}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    time.sleep(1.0)
    assert not [k for k in kids if alive(k)], "worker processes survived the campaign"
    done = RunLog(runs).read()
    assert done and len({(r["seed"], r["disturbance"]) for r in done}) == len(done)
    _compare([r for r in done if r["seed"] < 2], serial[2])


def test_the_aggregate_sums_every_count_of_the_record_in_every_group():
    """campaign.json's totals and groups carry the sum of each per-run count (older records without a count: 0)."""
    from rrtguard.campaign import _SUMMED
    from rrtguard.runrecord import empty_record

    rng = np.random.default_rng(0)
    recs = []
    for i in range(6):
        r = empty_record(map="a" if i < 4 else "b", seed=i, disturbance="uniform") | {"status": "reached",
                                                                                       "steps": 50}
        r.update({k: int(rng.integers(0, 5)) for k in _SUMMED})
        recs.append(r)
    del recs[0]["witness_steps"]   # a record written before the count existed
    agg = aggregate(recs)
    for k in ("fallback_steps", "short_steps", "witness_steps", "deadline_steps", "model_breaches",
              "a2_broken_steps", "replans"):
        assert agg[k] == sum(r.get(k, 0) for r in recs), k
        assert agg["by_map"]["b"][k] == sum(r[k] for r in recs[4:]), k
