"""Reachability-guided RRT (rrtguard.planning) against OMPL's own oc.RRT on the same robot map.

Both solve the same problem: x+ = f~(x, u) = x + u with u in U = [-0.25, 0.25]^2, one control step per
motion, nodes in the safe set with the same clearance, goal bias 0.05.  RG-RRT stops when the goal is in
a node's reachable box (then reached exactly); oc.RRT stops within Euclidean 0.25 of the goal (one step).
RG-RRT runs with extend 1 (Shkolnik's one step per sample) and 10 (the default).
Prints, per planner, the success rate and the median / p90 of tree nodes, planning time and l1 path length.

A custom-system map (``system = "custom"``, e.g. maps/di_inertia.toml) compares the RG-RRT with its platform's
defaults against OMPL's kinodynamic oc.RRT, oc.KPIECE1 and oc.EST on the same problem: the same OMPL setup
(``ompl_planner.simple_setup``: the net as the state propagator, one step per motion), the same validity (the
RG-RRT's safe set with its clearance, X's bounds included) and the same goal region (l1 within goal_tolerance of
the goal in the plane, the other states free, a Python ``ob.GoalRegion``).  oc.SST cannot be constructed in
OMPL 2.0.1's Python bindings ("no constructor defined"), so it has no row.

    .venv/bin/python benchmarks/planner_compare.py [--map maps/robot_maze.toml] [--seeds 10] [--time-limit 60]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from rrtguard.model import robot_net
from rrtguard.planning import PlanningError, plan
from rrtguard.planning.rrt import SafeSet
from rrtguard.systems import load_scenario


def ompl_rrt(sc, clearance: float, time_limit: float, goal_bias: float = 0.05):
    from ompl import base as ob
    from ompl import control as oc

    safe = SafeSet(sc.state_box, sc.obstacles, clearance)
    space = ob.RealVectorStateSpace(2)
    b = ob.RealVectorBounds(2)
    b.low, b.high = sc.state_box.lower.tolist(), sc.state_box.upper.tolist()
    space.setBounds(b)
    cspace = oc.RealVectorControlSpace(space, 2)
    cb = ob.RealVectorBounds(2)
    cb.low, cb.high = sc.control_box.lower.tolist(), sc.control_box.upper.tolist()
    cspace.setBounds(cb)
    ss = oc.SimpleSetup(cspace)
    lo, hi, olo, ohi = safe.lower, safe.upper, safe.obs_lo, safe.obs_hi

    def valid(s):   # same safe set as the RG-RRT, written out for speed (OMPL's control planners skip bounds)
        x, y = s[0], s[1]
        if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]):
            return False
        for k in range(olo.shape[0]):
            if olo[k, 0] <= x <= ohi[k, 0] and olo[k, 1] <= y <= ohi[k, 1]:
                return False
        return True

    def propagate(s, u, duration, r):
        r[0] = s[0] + u[0]
        r[1] = s[1] + u[1]

    ss.setStateValidityChecker(valid)
    ss.setStatePropagator(propagate)
    si = ss.getSpaceInformation()
    si.setPropagationStepSize(1.0)
    si.setMinMaxControlDuration(1, 1)
    start, goal = si.allocState(), si.allocState()
    start[0], start[1] = float(sc.start[0]), float(sc.start[1])
    goal[0], goal[1] = float(sc.goal[0]), float(sc.goal[1])
    ss.setStartAndGoalStates(start, goal, 0.25)
    p = oc.RRT(si)
    p.setGoalBias(goal_bias)
    ss.setPlanner(p)
    t0 = time.perf_counter()
    status = ss.solve(time_limit)
    dt = time.perf_counter() - t0
    ok = status == ob.PlannerStatus.EXACT_SOLUTION
    pd = ob.PlannerData(si)
    ss.getPlannerData(pd)
    n = pd.numVertices()
    length = np.nan
    if ok:
        P = np.array([[s[0], s[1]] for s in ss.getSolutionPath().getStates()])
        length = float(np.abs(np.diff(P, axis=0)).sum())
    return ok, n, dt, length


def ompl_custom(platform, planner: str, seed_time_limit: float):
    """One OMPL kinodynamic run on a custom map: (solved, tree nodes, seconds, l1 path length in the plane)."""
    from ompl import base as ob
    from ompl import control as oc

    from rrtguard.planning.ompl_planner import simple_setup

    sc, st = platform.scenario, platform.planner_settings
    full = any(f is not None for f in sc.full_obstacles)
    safe = SafeSet(sc.state_box, sc.state_obstacles() if full else sc.obstacles, st.clearance, plane=sc.plane)
    P = list(sc.plane)
    n_x = sc.state_box.dim

    def valid(x):   # the RG-RRT's safe set (clearance included); the start is exempt, as in the RG-RRT
        return bool(safe.contains_point(x)) or bool(np.allclose(x, sc.start))

    ss = simple_setup(sc, platform.model, valid, st.goal_tolerance)
    si = ss.getSpaceInformation()
    goal, tol = np.asarray(sc.goal, float), float(st.goal_tolerance)

    class PlaneGoal(ob.GoalRegion):
        def distanceGoal(self, s):
            return float(abs(s[P[0]] - goal[0]) + abs(s[P[1]] - goal[1]))

    g = PlaneGoal(si)
    g.setThreshold(tol)
    ss.setGoal(g)
    p = {"oc.RRT": oc.RRT, "oc.KPIECE1": oc.KPIECE1, "oc.EST": oc.EST}[planner](si)
    if hasattr(p, "setGoalBias"):
        p.setGoalBias(st.goal_bias)
    ss.setPlanner(p)
    t0 = time.perf_counter()
    status = ss.solve(seed_time_limit)
    dt = time.perf_counter() - t0
    ok = status == ob.PlannerStatus.EXACT_SOLUTION
    pd = ob.PlannerData(si)
    ss.getPlannerData(pd)
    length = np.nan
    if ok:
        X = np.array([[s[m] for m in range(n_x)] for s in ss.getSolutionPath().getStates()])
        length = float(np.abs(np.diff(X[:, P], axis=0)).sum())
    return ok, pd.numVertices(), dt, length


def compare_custom(sc, seeds: int, time_limit: float) -> None:
    from rrtguard.systems import make_platform

    platform = make_platform(sc)
    rows = {"RG-RRT full": [], "RG-RRT plane": [], "oc.RRT": [], "oc.KPIECE1": [], "oc.EST": []}
    for seed in range(seeds):
        line = [f"seed {seed}:"]
        for metric in ("full", "plane"):   # the default (full-state metric) and the plane-only metric
            name = f"RG-RRT {metric}"
            try:
                r = platform.plan(seed=seed, time_limit=time_limit, max_nodes=10**7, metric=metric)
                rows[name].append((r.n_nodes, r.plan_s, r.path_length_l1))
                line.append(f"{name} {r.n_nodes} nodes {r.plan_s:.2f} s;")
            except PlanningError:
                line.append(f"{name} FAIL;")
        for name in ("oc.RRT", "oc.KPIECE1", "oc.EST"):
            ok, n, dt, L = ompl_custom(platform, name, time_limit)
            if ok:
                rows[name].append((n, dt, L))
            line.append(f"{name} {n} nodes {dt:.2f} s {'ok' if ok else 'FAIL'};")
        print(" ".join(line), flush=True)
    st = platform.planner_settings
    print(f"\n{sc.name}: {seeds} seeds, time limit {time_limit:.0f} s, clearance {st.clearance:.3g}, goal tolerance "
          f"{st.goal_tolerance:.3g} (l1, plane)")
    print(f"{'planner':17s} {'solved':>7s}   {'nodes':>8s} {'p90':>8s}   {'time s':>7s} {'p90':>7s}   {'l1 len':>7s}")
    for name, r in rows.items():
        print(f"{name:17s} {len(r):3d}/{seeds:<3d}   {stats(r)}")


def stats(rows):
    a = np.array(rows, dtype=float)
    return (f"{np.median(a[:, 0]):8.0f} {np.percentile(a[:, 0], 90):8.0f}   {np.median(a[:, 1]):7.2f} "
            f"{np.percentile(a[:, 1], 90):7.2f}   {np.nanmedian(a[:, 2]):7.1f}") if len(a) else "   (no successes)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default="maps/robot_maze.toml")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--time-limit", type=float, default=60.0)
    args = ap.parse_args()
    from ompl import util as ou

    ou.RNG.setSeed(12345)   # once per process; oc.RRT runs then differ by the RNG's state
    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    sc = load_scenario(args.map)
    if sc.system == "custom":
        compare_custom(sc, args.seeds, args.time_limit)
        return
    clearance = sc.planner.get("clearance", 0.2)
    model = robot_net()
    rows = {"RG-RRT extend 1": [], "RG-RRT extend 10": [], "oc.RRT": []}
    for seed in range(args.seeds):
        line = [f"seed {seed}:"]
        for ext in (1, 10):
            name = f"RG-RRT extend {ext}"
            try:
                r = plan(sc, model, seed=seed, time_limit=args.time_limit, extend=ext)
                rows[name].append((r.n_nodes, r.plan_s, r.path_length_l1))
                line.append(f"{name} {r.n_nodes} nodes {r.plan_s:.2f} s;")
            except PlanningError:
                line.append(f"{name} FAIL;")
        ok, n, dt, L = ompl_rrt(sc, clearance, args.time_limit)
        if ok:
            rows["oc.RRT"].append((n, dt, L))
        line.append(f"oc.RRT {n} nodes {dt:.2f} s {'ok' if ok else 'FAIL'}")
        print(" ".join(line), flush=True)
    print(f"\n{sc.name}: {args.seeds} seeds, time limit {args.time_limit:.0f} s, clearance {clearance}")
    print(f"{'planner':17s} {'solved':>7s}   {'nodes':>8s} {'p90':>8s}   {'time s':>7s} {'p90':>7s}   {'l1 len':>7s}")
    for name, r in rows.items():
        print(f"{name:17s} {len(r):3d}/{args.seeds:<3d}   {stats(r)}")


if __name__ == "__main__":
    main()
