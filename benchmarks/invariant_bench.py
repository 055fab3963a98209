"""The invariant set C (issue 16) per system: size, time, volume, and what it does against adversarial policies.

Systems:
  pendulum  Gymnasium Pendulum-v1 in (phi, thdot), the cached learned 3-19-2 net of examples/pendulum_gym.py, safe
            box |phi| <= 1.2, |thdot| <= 4, U = [-2, 2]; policies: energy pumping u = 2 sign(thdot) and random
            bang-bang, through SafetyFilterWrapper (on_infeasible="nominal": an infeasible step applies the
            policy's action, counted), 10 episodes x 200 steps each
  di        the 1-D double integrator with real inertia (|a| <= 1 m/s^2, dt = 0.1 s, v saturating at 1 m/s, the
            exact net ``double_integrator_net``), walls at p = 0 and p = 4; policy: full speed into a wall
            (the far one, switching every 100 steps), 10 x 200 steps
  robot     the robot maze (maps/robot_maze.toml), C at 128 x 128; policy: full speed toward the nearest
            obstacle's centre, 10 x 200 steps from random free states in C

Per system: cells kept / total, seconds to compute C, volume fraction of X minus obstacles, and a brute-force
estimate of the true system's viability kernel (no noise: long rollouts of braking policies; a lower bound).
Per guard (none; horizon 1 and 3 without C; horizon 1 and 3 with C), side by side on the same episodes (same
seeds): steps with the true state outside X or in an obstacle, steps outside C, infeasible steps, and the
filter's ms median / p90.

``speed``: guard.filter ms with and without C, horizons 1 and 3, on the same inputs (states sampled in C).

``maps`` (issue 23): for each map of ``--maps`` (default: the 4-state double integrator, the mountain car, the
cart-pole, the 6-state double integrator), C with ``rrtguard invariant``'s defaults (``invariant_defaults``:
cells, levels, controls, 1 or 10 steps), its cells, seconds and volume fraction, the brute-force kernel estimate
(the fraction of 4,000 sampled free states from which one of a few simple policies keeps the *noise-free true
system* safe for 400 steps: every constant grid control; greedy "still" -- the grid control that changes the state
least; greedy braking -- the one that brings the dims whose range is symmetric about 0 (speeds) closest to 0;
and, for the cart-pole, an LQR law; a lower bound of the true viability kernel), then rollouts of
the theorem's policy (``invariant_policy.WitnessPolicy``: the certificate alone, no MILP) under adversarial and
random nominal controls from states of C: steps with the true state unsafe / out of C longer than k steps / with
no certified control, and the policy's ms a step (median / p90 / max).

Usage: python benchmarks/invariant_bench.py [--systems pendulum,di,robot,speed,maps] [--episodes 10] [--steps 200]
                                           [--speed-steps 300] [--maps A.toml,B.toml] [--time-limit 600]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from rrtguard.boxes import Box  # noqa: E402
from rrtguard.control.guard import SafetyGuard  # noqa: E402
from rrtguard.control.invariant import InvariantSet  # noqa: E402


def _row(name, outside, out_c, infeasible, ms, steps):
    med = f"{np.median(ms):.2f}" if len(ms) else "-"
    p90 = f"{np.percentile(ms, 90):.2f}" if len(ms) else "-"
    return f"| {name} | {steps} | {outside} | {out_c} | {infeasible} | {med} / {p90} |"


HEADER = ("| guard | steps | steps unsafe (outside X / in an obstacle) | steps outside C | infeasible steps | "
          "ms median / p90 |\n|---|---|---|---|---|---|")


def _summary(name, C, kernel):
    return (f"{name}: C {C.n_cells} / {C.mask.size} cells, {C.seconds:.1f} s, volume fraction {C.volume_fraction:.3f}"
            f" of X minus obstacles; viability kernel of the true system (no noise, brute force) ~ {kernel:.3f}")


# -- pendulum ---------------------------------------------------------------------------------------------
def pendulum(args):
    import pendulum_gym as pg

    model, eps_x = pg.load_model()
    C = pg.invariant_set(model, eps_x)
    # kernel: a state is viable when braking (u = -2 sign thdot) or doing nothing keeps it in X for 400 steps
    g = np.stack(np.meshgrid(np.linspace(-1.2, 1.2, 241), np.linspace(-4, 4, 241), indexing="ij"), -1).reshape(-1, 2)
    ok = np.zeros(len(g), bool)
    for pol in (lambda x: -2.0 * np.sign(x[:, 1:2]), lambda x: np.zeros((len(x), 1))):
        x, alive = g.copy(), np.ones(len(g), bool)
        for _ in range(400):
            x = pg.true_step(x, pol(x))
            alive &= pg.X.contains(x)
        ok |= alive
    print(_summary("pendulum", C, ok.mean()))
    for pname, pol in (("pumping u = 2 sign(thdot)", pg.pump), ("random bang-bang", pg.bang_bang)):
        print(f"\npendulum, {pname}, {args.episodes} x {args.steps} steps\n{HEADER}")
        for label, guard in _guards(model, pg.X, pg.U, eps_x, pg.EPS_U, [], C):
            outside, left, infeasible, ms, trajs = pg.episodes(guard, pol, n=args.episodes, steps=args.steps)
            xs = np.vstack([t[1:] for t in trajs])
            print(_row(label, f"{outside} ({left} episodes)", int((~C.contains(xs)).sum()),
                       "-" if guard is None else infeasible, ms, len(xs)))


def _guards(model, X, U, eps_x, eps_u, obstacles, C):
    yield "none", None
    for h in (1, 3):
        yield f"horizon {h}", SafetyGuard(model, X, U, eps_x, eps_u, obstacles, horizon=h)
    for h in (1, 3):
        yield f"horizon {h} + C", SafetyGuard(model, X, U, eps_x, eps_u, obstacles, horizon=h, invariant=C)


# -- closed loops without gym -------------------------------------------------------------------------
def _loop(guard, step, policy, starts, steps, eps_y, U, eps_u, unsafe, C, seed=0):
    """Filter ``policy`` through ``guard`` (None: unfiltered) on the true system ``step`` with measurement noise
    and actuator disturbance; the last certified box is the prior (as the wrapper).  An infeasible step applies
    the nominal action (counted)."""
    n_unsafe = n_out_c = n_inf = n = 0
    ms = []
    for e, x0 in enumerate(starts):
        rng = np.random.default_rng(seed + e)
        x, prior = np.array(x0, float), None
        for k in range(steps):
            y = x + rng.uniform(-eps_y, eps_y)
            u_nom = policy(y, k)
            u = u_nom
            if guard is not None:
                yy, ey = y, eps_y
                if prior is not None:
                    lo, hi = np.maximum(y - eps_y, prior.lower), np.minimum(y + eps_y, prior.upper)
                    if np.all(lo <= hi):
                        yy = (lo + hi) / 2
                        ey = np.nextafter((hi - lo) / 2, np.inf) + 2 * np.spacing(np.abs(yy))
                t0 = time.perf_counter()
                res = guard.filter(yy, ey, u_nom)
                ms.append((time.perf_counter() - t0) * 1e3)
                if res.ok:
                    u, prior = res.u, res.box
                else:
                    n_inf, prior = n_inf + 1, None
            x = step(x, U.clip_point(u + rng.uniform(-eps_u, eps_u)), rng)
            n += 1
            n_unsafe += bool(unsafe(x))
            n_out_c += not C.contains(x)
    return n_unsafe, n_out_c, n_inf, ms, n


def di(args):
    from rrtguard.model import double_integrator_net

    net = double_integrator_net()
    X, U = Box([0.0, -1.2], [4.0, 1.2]), Box([-1.0], [1.0])
    eps_x, eps_u, eps_y = np.array([0.002, 0.002]), np.array([0.02]), np.array([0.005, 0.01])
    C = InvariantSet.compute(net, X, U, eps_x, eps_u, eps_y, cells=(160, 96), controls=11, progress=False)
    g = np.stack(np.meshgrid(np.linspace(0, 4, 401), np.linspace(-1.2, 1.2, 241), indexing="ij"), -1).reshape(-1, 2)
    x, ok = g.copy(), np.ones(len(g), bool)
    for _ in range(60):   # braking as hard as allowed is optimal against a wall
        x = net.step(x, np.clip(-x[:, 1:2] / 0.1, -1, 1))
        ok &= X.contains(x)
    print(_summary("double integrator", C, ok.mean()))

    def step(x, u, rng):
        return net.step(x, u) + rng.uniform(-eps_x, eps_x)

    def policy(y, k):   # full speed into the wall ahead, the other one after 100 steps
        return np.array([1.0 if (k // 100) % 2 == 0 else -1.0])

    starts = [np.array([2.0 + 0.1 * e, 0.0]) for e in range(args.episodes)]
    print(f"\ndouble integrator, full speed into a wall, {args.episodes} x {args.steps} steps\n{HEADER}")
    for label, guard in _guards(net, X, U, eps_x, eps_u, [], C):
        n_unsafe, n_out_c, n_inf, ms, n = _loop(guard, step, policy, starts, args.steps, eps_y, U, eps_u,
                                                lambda x: not X.contains(x), C)
        print(_row(label, n_unsafe, n_out_c, "-" if guard is None else n_inf, ms, n))


def robot(args):
    from rrtguard.systems import load_scenario, make_platform

    p = make_platform(load_scenario(ROOT / "maps" / "robot_maze.toml"))
    sc = p.scenario
    t0 = time.perf_counter()
    C = InvariantSet.compute(p.model, sc.state_box, sc.control_box, p.eps_x, p.eps_u, sc.eps_y, p.guard_obstacles,
                             cells=128, controls=9, progress=False)
    C.seconds = time.perf_counter() - t0
    print(_summary("robot", C, 1.0) + " (a single integrator: every free state is viable)")
    obs = p.guard_obstacles
    centres = np.array([o.center for o in obs])

    def step(x, u, rng):
        return p.model.step(x, u) + rng.uniform(-p.eps_x, p.eps_x)

    def policy(y, k):
        c = centres[np.argmin(np.abs(centres - y).sum(1))]
        return np.clip(4 * (c - y), sc.control_box.lower, sc.control_box.upper)

    def unsafe(x):
        return (not sc.state_box.contains(x)) or any(o.contains(x) for o in obs)

    rng = np.random.default_rng(0)
    pts = sc.state_box.sample(rng, 2000)
    starts = pts[C.contains(pts)][:args.episodes]
    print(f"\nrobot maze, full speed at the nearest obstacle, {args.episodes} x {args.steps} steps\n{HEADER}")
    for label, guard in _guards(p.model, sc.state_box, sc.control_box, p.eps_x, p.eps_u, obs, C):
        n_unsafe, n_out_c, n_inf, ms, n = _loop(guard, step, policy, starts, args.steps, sc.eps_y, sc.control_box,
                                                p.eps_u, unsafe, C)
        print(_row(label, n_unsafe, n_out_c, "-" if guard is None else n_inf, ms, n))


def speed(args):
    """Guard ms with and without C on the same inputs: states sampled in C, measurements within eps_y, random
    nominal controls (the adversarial rows above time different states: without C most steps there fail fast)."""
    import pendulum_gym as pg

    from rrtguard.model import double_integrator_net
    from rrtguard.systems import load_scenario, make_platform

    model, eps_x = pg.load_model()
    cases = [("pendulum", model, pg.X, pg.U, eps_x, pg.EPS_U, pg.EPS_Y, [], pg.invariant_set(model, eps_x))]
    net, X, U = double_integrator_net(), Box([0.0, -1.2], [4.0, 1.2]), Box([-1.0], [1.0])
    ex, eu, ey = np.array([0.002, 0.002]), np.array([0.02]), np.array([0.005, 0.01])
    cases.append(("double integrator", net, X, U, ex, eu, ey, [],
                  InvariantSet.compute(net, X, U, ex, eu, ey, cells=(160, 96), controls=11, progress=False)))
    p = make_platform(load_scenario(ROOT / "maps" / "robot_maze.toml"))
    sc = p.scenario
    cases.append(("robot", p.model, sc.state_box, sc.control_box, p.eps_x, p.eps_u, sc.eps_y, p.guard_obstacles,
                  InvariantSet.compute(p.model, sc.state_box, sc.control_box, p.eps_x, p.eps_u, sc.eps_y,
                                       p.guard_obstacles, cells=128, controls=9, progress=False)))
    print(f"guard.filter ms on the same {args.speed_steps} inputs (states in C), median / p90 (infeasible)")
    print("| system | horizon 1 | horizon 1 + C | horizon 3 | horizon 3 + C | boxes of X minus C |\n"
          "|---|---|---|---|---|---|")
    for name, m, X, U, ex, eu, ey, obs, C in cases:
        rng = np.random.default_rng(0)
        pts = X.sample(rng, 20 * args.speed_steps)
        pts = pts[C.contains(pts)][:args.speed_steps]
        ys = pts + rng.uniform(-ey, ey, pts.shape)
        us = U.sample(rng, len(pts))
        cells = []
        for h, inv in ((1, None), (1, C), (3, None), (3, C)):
            g = SafetyGuard(m, X, U, ex, eu, obs, horizon=h, invariant=inv)
            ms, bad = [], 0
            for y, u in zip(ys, us, strict=True):
                t0 = time.perf_counter()
                bad += not g.filter(y, ey, u).ok
                ms.append((time.perf_counter() - t0) * 1e3)
            cells.append(f"{np.median(ms):.2f} / {np.percentile(ms, 90):.2f} ({bad})")
        print(f"| {name} | {' | '.join(cells)} | {len(C.complement_boxes())} |")


# -- maps with the command's defaults (issue 23) ------------------------------------------------------------
DEFAULT_MAPS = ("maps/di4_walls.toml", "maps/mountain_car.toml", "maps/cartpole.toml", "maps/di6.toml")


def _truth(sc, model, eps_x):
    """The true system of the kernel estimate: Gymnasium's step for the mountain car and the cart-pole (their
    maps' dynamics modules), else the net itself (the exact nets of the double integrators)."""
    name = {"mountain_car": "mountain_car_gym", "cartpole": "cartpole_gym"}.get(sc.path.stem)
    if name is None:
        return lambda x, u: model.step(x, u)
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, sc.path.parent / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return lambda x, u: np.stack([mod.step(a, b) for a, b in zip(x, u, strict=True)])


def _lqr(model, X, U):
    """A discrete LQR gain on the net's linearisation at X's centre (finite differences), for the cart-pole."""
    import scipy.linalg

    n, m, h = X.dim, U.dim, 1e-4
    x0, u0 = X.center, U.center
    f0 = model.step(x0, u0)
    A = np.stack([(model.step(x0 + h * e, u0) - f0) / h for e in np.eye(n)], axis=1)
    B = np.stack([(model.step(x0, u0 + h * e) - f0) / h for e in np.eye(m)], axis=1)
    Q, R = np.diag(1.0 / (X.width / 2) ** 2), np.diag(1.0 / (U.width / 2) ** 2)
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return lambda x: np.clip(u0 - (x - x0) @ K.T, U.lower, U.upper)


def kernel_estimate(sc, model, truth, obstacles, n=4000, steps=400, seed=0, lqr=False) -> float:
    from rrtguard.control.invariant_compute import control_grid

    X, U = sc.state_box, sc.control_box
    rng = np.random.default_rng(seed)
    pts = X.sample(rng, 4 * n)
    free = ~np.any([o.contains(pts) for o in obstacles], axis=0) if obstacles else np.ones(len(pts), bool)
    pts = pts[free][:n]
    grid = control_grid(U, [3] * U.dim)
    fine = control_grid(U, [11] * U.dim if U.dim <= 2 else [5] * U.dim)   # a coarse grid leaves a drift
    scale = 1.0 / X.width

    sym = np.isclose(X.lower, -X.upper)   # speed-like dims (X symmetric about 0): braking drives them to 0

    def greedy(x, cost):
        nxt = np.stack([model.step(x, np.broadcast_to(u, (len(x), U.dim))) for u in fine], axis=1)
        return fine[np.argmin(cost(nxt, x[:, None]), axis=1)]

    def still(x):     # the grid control whose next state (by the model) moves least
        return greedy(x, lambda nxt, x0: (np.abs(nxt - x0) * scale).sum(-1))

    def braking(x):   # the grid control that brings the speed-like dims closest to 0
        return greedy(x, lambda nxt, x0: (np.abs(nxt[..., sym]) * scale[sym]).sum(-1))

    policies = [lambda x, u=u: np.broadcast_to(u, (len(x), U.dim)) for u in grid] + [still]
    if sym.any():
        policies.append(braking)
    if lqr:
        policies.append(_lqr(model, X, U))
    viable = np.zeros(len(pts), bool)
    for pol in policies:
        idx = np.flatnonzero(~viable)
        x, ok = pts[idx].copy(), np.ones(idx.size, bool)
        for _ in range(steps):
            live = np.flatnonzero(ok)
            if live.size == 0:
                break
            x[live] = truth(x[live], pol(x[live]))
            inside = X.contains(x[live]) & (~np.any([o.contains(x[live]) for o in obstacles], axis=0)
                                            if obstacles else True)
            ok[live] &= inside
        viable[idx[ok]] = True
    return float(viable.mean())


def maps_rows(args):
    from invariant_rollouts_bench import rollout_rows

    from rrtguard.control import invariant_defaults as dflt
    from rrtguard.control.invariant_certify import solver_margin
    from rrtguard.systems import load_scenario, make_platform

    print("| map | cells of C / leaves (base grid, levels) | steps k | seconds | volume fraction | kernel estimate |\n"
          "|---|---|---|---|---|---|")
    results = []
    for m in (args.maps.split(",") if args.maps else DEFAULT_MAPS):
        sc = load_scenario(ROOT / m if not Path(m).is_absolute() else m)
        p = make_platform(sc)
        cells, controls, levels = dflt.choose(p.model, sc.state_box, sc.control_box, p.eps_x, p.eps_u,
                                              p.guard_obstacles)
        sep = 2 * solver_margin(p.model, sc.state_box, sc.control_box, p.eps_x, p.eps_u)
        C = dflt.compute(p.model, sc.state_box, sc.control_box, p.eps_x, p.eps_u, sc.eps_y, p.guard_obstacles,
                         cells=cells, controls=controls, levels=levels, start=sc.start, periodic=sc.periodic,
                         separation=sep, time_limit=args.time_limit, progress=False, retry=True)
        truth = _truth(sc, p.model, p.eps_x)
        k = kernel_estimate(sc, p.model, truth, p.guard_obstacles, lqr=sc.path.stem == "cartpole")
        depth = int(C.cells.level.max(initial=0))
        print(f"| {sc.path.stem} | {C.n_cells:,} / {C.n_leaves:,} ({' x '.join(map(str, C.cells.base))}, {depth}) | "
              f"{C.steps} | {C.seconds:.0f} | {C.volume_fraction:.3f} | {k:.3f} |", flush=True)
        results.append((sc, p, C, truth if sc.path.stem in ("mountain_car", "cartpole") else None))
    print(f"\ntheorem's policy from states of C, {args.episodes} episodes x {args.steps} steps per row")
    print("| map | nominal | steps | unsafe | out of C > k steps | no certified control | nominal kept | "
          "ms median / p90 / max |\n|---|---|---|---|---|---|---|---|")
    for sc, p, C, truth in results:
        if C.n_cells == 0:
            print(f"| {sc.path.stem} | - | 0 | - | - | - | - | - |")
            continue
        for row in rollout_rows(sc, p, C, args.episodes, args.steps, truth):
            print(row, flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", default="pendulum,di,robot,speed")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--speed-steps", type=int, default=300)
    ap.add_argument("--maps", default=None, help="comma-separated maps for --systems maps")
    ap.add_argument("--time-limit", type=float, default=600.0)
    args = ap.parse_args(argv)
    for s in args.systems.split(","):
        {"pendulum": pendulum, "di": di, "robot": robot, "speed": speed, "maps": maps_rows}[s.strip()](args)
        print()


if __name__ == "__main__":
    main()
