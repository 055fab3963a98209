"""The ``rrtguard`` command.

    rrtguard plan-and-track MAP [--out DIR] [--seed N] [--disturbance uniform|corners] [--max-steps N] [--model FILE]
    rrtguard train car --out FILE [--samples N] [--epochs N] [--seed N]
    rrtguard campaign MAP [MAP ...] --seeds N --disturbance uniform,corners,adversarial --out DIR
             [--workers K] [--scheduler ADDRESS] [--max-steps N]

Bad input (a malformed map, a wrong network) gives one line ``rrtguard: error: ...`` and exit code 2,
before anything is written.  A run that does not reach the goal exits with 1; a run whose guard failed
(status ``error``: a bug, never an honest dead end) exits with 3.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_ERROR = 0, 1, 2, 3


class InputError(Exception):
    """Bad input from the user: printed as one line, exit code 2."""


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _json(path: Path, obj) -> None:
    _write_atomic(path, json.dumps(obj, indent=1, allow_nan=False, default=_np_default) + "\n")


def _np_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _stats(values, keys) -> dict | None:
    if not values:
        return None
    v = np.asarray(values, dtype=float)
    f = {"median": np.median, "max": np.max}
    return {k: float(f[k](v)) for k in keys}


def _load_inputs(args):
    """Everything the user gave us, validated, before any output is written."""
    from .boxes import as_vector
    from .io import load_model_with_extras
    from .systems import load_scenario, make_platform

    _check_plan_time(args)
    try:
        scenario = load_scenario(args.map)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    n_x, n_u = scenario.state_box.dim, scenario.control_box.dim
    model, eps_x = None, None
    try:
        if args.model is not None:
            model, extras = load_model_with_extras(args.model)
            model.check_io(n_x, n_u, where=f"{args.model}")
            if "eps_x" in extras:
                eps_x = as_vector(extras["eps_x"], f"{args.model}: eps_x", n_x, nonneg=True)
        overrides = {"time_limit": args.plan_time}
        return make_platform(scenario, model, eps_x, planner=overrides, horizon=args.horizon)
    except ValueError as exc:
        raise InputError(str(exc)) from None


def _summary(platform, **fields) -> dict:
    sc = platform.scenario
    base = {"system": sc.system, "map": str(sc.path), "reached_goal": False, "status": "no_plan", "message": "",
            "steps": 0, "collisions": 0, "box_escapes": 0, "infeasible_steps": 0, "guard_ms": None, "plan_s": 0.0,
            "tree_nodes": 0, "path_waypoints": 0}
    return {**base, **fields}


def _track_bar(args, n_waypoints: int):
    """A tqdm bar over the waypoints and the loop's ``progress`` callback that feeds it."""
    from tqdm import tqdm

    bar = tqdm(total=n_waypoints, desc="tracking", unit="wp", leave=False, disable=args.quiet)
    popped = [0]

    def progress(k, left):
        done = n_waypoints - left
        if done > popped[0]:
            bar.update(done - popped[0])
            popped[0] = done
        bar.set_postfix(step=k)

    return bar, progress


def cmd_plan_and_track(args) -> int:
    platform = _load_inputs(args)
    from .planning.rrt import PlanningError
    from .plotting import plot_plan, plot_track
    from .tracking import RunStatus, track

    sc = platform.scenario
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"rrtguard: {sc.name}: {sc.system}, {len(sc.obstacles)} obstacles, "
          f"net {platform.model}, eps_x {np.round(platform.eps_x, 4).tolist()}")
    platform.model.save(out / "model.npz", eps_x=platform.eps_x)

    t0 = time.perf_counter()
    try:
        result = platform.plan(seed=args.seed)
    except PlanningError as exc:
        _json(out / "summary.json", _summary(platform, message=str(exc), plan_s=time.perf_counter() - t0))
        print(f"rrtguard: planning failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    plan_s = time.perf_counter() - t0
    _json(out / "plan.json", result.to_json())
    plot_plan(platform, result, out / "plan.png")
    print(f"rrtguard: planned in {plan_s:.2f} s: {result.n_nodes} tree nodes, "
          f"{len(result.reference)} waypoints, l1 length {result.path_length_l1:.2f}")

    adversary = None
    if args.disturbance == "adversarial":
        from .adversary import Adversary

        adversary = Adversary(platform)
    bar, progress = _track_bar(args, len(result.reference))
    tr = track(platform, result.reference, seed=args.seed, disturbance=args.disturbance, max_steps=args.max_steps,
               progress=progress, adversary=adversary)
    bar.close()
    summary = _summary(platform, reached_goal=tr.reached_goal, status=str(tr.status), message=tr.message,
                       steps=tr.steps, collisions=tr.collisions, box_escapes=tr.box_escapes,
                       infeasible_steps=tr.infeasible_steps, fallback_steps=tr.fallback_steps,
                       guard_ms={k: v for k, v in tr.guard_ms_stats().items() if k in ("median", "p90", "max")},
                       plan_s=plan_s, tree_nodes=result.n_nodes, path_waypoints=len(result.reference),
                       min_clearance=tr.min_clearance, tracking_error=tr.tracking_error_stats(), seed=args.seed,
                       disturbance=args.disturbance,
                       encoding=platform.encoding,
                       guard_binaries=_stats([r.n_binaries for r in tr.records], ("median", "max")))
    if platform.body is not None:
        summary["body_outline"] = platform.body.outline().tolist()
    _json(out / "trace.json", tr.trace_json())
    _json(out / "summary.json", summary)
    plot_track(platform, result, tr, out / "track.png")
    if getattr(args, "animate", False):
        from .plotting import animate_track

        animate_track(platform, result, tr, out / "track.gif")
    g = summary["guard_ms"]
    print(f"rrtguard: {tr.status}: {tr.message}; collisions {tr.collisions}, box escapes {tr.box_escapes}, "
          f"guard {g['median']:.2f} ms median / {g['p90']:.2f} ms p90; wrote {out}/")
    if tr.status == RunStatus.ERROR:
        return EXIT_ERROR
    return EXIT_OK if tr.reached_goal else EXIT_FAILED


def _modes(text: str) -> list[str]:
    from .campaign import MODES

    modes = [m.strip() for m in text.split(",")]
    for m in modes:
        if m not in MODES:
            raise InputError(f"--disturbance: unknown mode {m!r} in {text!r} (choose from {', '.join(MODES)}, "
                             f"comma separated)")
    if len(set(modes)) != len(modes):
        raise InputError(f"--disturbance: a mode is repeated in {text!r}")
    return modes


def _check_plan_time(args) -> None:
    if args.plan_time is not None and not (args.plan_time > 0 and np.isfinite(args.plan_time)):
        raise InputError(f"--plan-time must be a finite number > 0, got {args.plan_time}")
    if getattr(args, "horizon", None) is not None and args.horizon < 1:
        raise InputError(f"--horizon must be an integer >= 1, got {args.horizon}")


def cmd_campaign(args) -> int:
    from .campaign import RunLog, run_campaign
    from .systems import load_scenario, make_platform

    modes = _modes(args.disturbance)
    if args.seeds < 1:
        raise InputError(f"--seeds must be >= 1, got {args.seeds}")
    if args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    _check_plan_time(args)
    for m in args.maps:  # every map is checked before anything runs or is written
        try:
            make_platform(load_scenario(m), planner={"time_limit": args.plan_time}, horizon=args.horizon)
        except ValueError as exc:
            raise InputError(str(exc)) from None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    try:
        RunLog(out / "runs.jsonl").read()
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if args.scheduler is not None:
        try:
            import dask.distributed  # noqa: F401
        except ImportError:
            raise InputError("--scheduler needs dask.distributed: pip install 'rrtguard[cluster]'") from None
    import signal
    import threading

    def _term(signum, frame):  # a kill (SIGTERM) stops like Ctrl-C: workers are shut down, finished runs kept
        raise KeyboardInterrupt

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _term) if main_thread else None
    try:
        s = run_campaign(args.maps, range(args.seeds), modes, out, workers=args.workers, scheduler=args.scheduler,
                         max_steps=args.max_steps, plan_time=args.plan_time, horizon=args.horizon,
                         progress=not args.quiet)
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
    rate = f", {s['runs_per_minute']:.1f} runs/min" if s["runs_per_minute"] else ""
    gm = "-" if s["guard_ms_median"] is None else f"{s['guard_ms_median']:.2f}"
    gp = "-" if s["guard_ms_p99"] is None else f"{s['guard_ms_p99']:.2f}"
    print(f"rrtguard: campaign: {s['runs']} runs ({s['executed']} run now, {s['skipped']} already done{rate}), "
          f"{s['steps']} steps; reached {s['reached']}, stuck {s['stuck']}, step limit {s['step_limit']}, "
          f"no plan {s['no_plan']}, errors {s['errors']}; collisions {s['collisions']}, box escapes "
          f"{s['box_escapes']}; guard {gm} ms median / {gp} ms p99; wrote {out}/")
    import re
    from collections import Counter

    causes = Counter(re.sub(r"^step \d+: ", "", r["message"]) for r in s["not_reached"] if r["status"] != "error")
    for cause, n in causes.most_common(3):
        print(f"rrtguard:   {n} run(s) not reaching the goal: {cause}")
    for r in s["not_reached"]:
        if r["status"] == "error":
            print(f"rrtguard:   error in run {r['map']} seed {r['seed']} {r['mode']}: {r['message']}", file=sys.stderr)
    if s["errors"]:
        return EXIT_ERROR
    return EXIT_OK if s["collisions"] + s["box_escapes"] == 0 else EXIT_FAILED


def cmd_train(args) -> int:
    if args.system != "car":
        raise InputError(f"train: only the car has a learned model (the robot's net is hand-built), "
                         f"got {args.system!r}")
    out = Path(args.out)
    if not out.parent.exists():
        raise InputError(f"--out {out}: folder {out.parent} does not exist")
    from .learning import save_car_model, train_car_model
    from .systems import CarKinematics

    res = train_car_model(CarKinematics(), n_train=args.samples, epochs=args.epochs, seed=args.seed,
                          progress=not args.quiet)
    save_car_model(res, out)
    print(f"rrtguard: wrote {out}: eps_x = {np.round(res.eps_x, 5).tolist()} "
          f"(empirical train max {np.round(res.eps_x_train, 5).tolist()}, "
          f"test max {np.round(res.eps_x_test, 5).tolist()})")
    return EXIT_OK


def cmd_fit(args) -> int:
    """rrtguard fit DATA.npz: a ReLU net of the pass-through form and a measured eps_x (rrtguard.learning.fit)."""
    from .learning.fit import fit_result, load_data, save_fit

    out = Path(args.out)
    if not out.parent.exists():
        raise InputError(f"--out {out}: folder {out.parent} does not exist")
    try:
        hidden = [int(h) for h in args.hidden.split(",")]
    except ValueError:
        raise InputError(f"--hidden: expected layer sizes like 16,16, got {args.hidden!r}") from None
    try:
        x, u, xn = load_data(args.data)
        res = fit_result(x, u, xn, hidden, val_frac=args.val_frac, safety_factor=args.safety_factor,
                         steps=args.steps, seed=args.seed, progress=not args.quiet)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    save_fit(res, out)
    print(f"rrtguard: wrote {out}: {res.model}, eps_x = {np.round(res.eps_x, 6).tolist()} "
          f"({res.info['eps_x_method']}), trained in {res.info['train_seconds']:.1f} s")
    return EXIT_OK


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump on stderr noise
        self.exit(EXIT_BAD_INPUT, f"rrtguard: error: {message} (see rrtguard --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="rrtguard", description=(
        "Plan with a reachability-guided RRT through a ReLU-network model, then track the path with a MILP safety "
        "guard that certifies, every step, that the next state stays inside the state box and outside every "
        "obstacle despite model error (eps_x), measurement noise (eps_y) and actuator disturbance (eps_u)."),
        epilog="Examples:\n  rrtguard plan-and-track maps/robot_maze.toml --out runs/robot\n"
               "  rrtguard plan-and-track maps/car_maze.toml --out runs/car --disturbance corners\n"
               "  rrtguard plan-and-track maps/double_integrator.toml --out runs/di --horizon 3 --animate\n"
               "  rrtguard train car --out car.npz\n"
               "  rrtguard fit transitions.npz --hidden 16,16 --out model.npz\n"
               "  rrtguard campaign maps/robot_maze.toml maps/car_maze.toml --seeds 10 --workers 2 --out runs/campaign",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    pt = sub.add_parser("plan-and-track", help="plan a reference path on a map and track it with the safety guard",
                        description="Plan a reference path on MAP with the reachability-guided RRT (Dijkstra picks the "
                        "l1-shortest path in the tree), then track it in closed loop: each step the MILP guard picks "
                        "the control whose certified next-state box is safe and closest to the waypoint. Writes "
                        "summary.json, trace.json, plan.json, model.npz, plan.png and track.png to DIR. Exit code 0 "
                        "when the goal is reached, 1 when the run is stuck, hits the step limit or cannot plan, "
                        "2 on bad "
                        "input, 3 when the guard failed (status error: a bug, reported as such).")
    pt.add_argument("map", help="TOML map file (see maps/robot_maze.toml)")
    pt.add_argument("--out", default="runs/latest", metavar="DIR", help="output folder (default: runs/latest)")
    pt.add_argument("--seed", type=int, default=0, help="seed of the planner and the disturbances (default 0)")
    pt.add_argument("--disturbance", choices=["uniform", "corners", "adversarial"], default="uniform",
                    help="how noise, actuator disturbance and model error are drawn within their bounds: uniform "
                         "in the box, corners (each component at +-eps, the worst case for boxes), or "
                         "adversarial (each step the choice that pushes the true state toward the certified "
                         "box's corner nearest an obstacle)")
    pt.add_argument("--max-steps", type=int, default=3000, metavar="N", help="step limit of the loop (default 3000)")
    pt.add_argument("--model", metavar="FILE", help=".npz network (arrays W0, b0, W1, b1, ..., optional eps_x), "
                    "a .pt/.pth file holding a torch.save'd torch.nn.Sequential of Linear and ReLU layers, or an "
                    ".onnx graph of Gemm / MatMul+Add / Relu, replacing the system's default one; its input/output "
                    "sizes are checked against the map")
    pt.add_argument("--plan-time", type=float, metavar="S",
                    help="planner time limit in seconds (default: the map's [planner] time_limit, else the system's)")
    pt.add_argument("--horizon", type=int, metavar="N",
                    help="the guard's horizon: N predicted boxes, each inside X and off every obstacle, one control "
                         "applied per step (default: the map's [guard] horizon, else 1 = the paper's eq. (mip))")
    pt.add_argument("--animate", action="store_true",
                    help="also write track.gif: the certified boxes appearing step by step, the true states and "
                         "the body (at most 200 frames)")
    pt.set_defaults(func=cmd_plan_and_track)

    tr = sub.add_parser("train", help="train the car's 8-4 ReLU network and bound its error eps_x",
                        description="Sample transitions of the kinematic car over X x U, train an 8-4 ReLU network "
                        "with PyTorch, and bound its error eps_x over all of X x U; writes an .npz model with eps_x.")
    tr.add_argument("system", choices=["car", "robot"], help="which system (only car has a learned model)")
    tr.add_argument("--out", required=True, metavar="FILE", help="where to write the .npz model")
    tr.add_argument("--samples", type=int, default=200_000, help="training samples (default 200000)")
    tr.add_argument("--epochs", type=int, default=300, help="training epochs (default 300)")
    tr.add_argument("--seed", type=int, default=0)
    tr.set_defaults(func=cmd_train)

    fi = sub.add_parser("fit", help="fit a ReLU network to transitions (x, u, x_next) and measure its eps_x",
                        description="Fit f~(x, u) ~ x_next to the arrays x (N, n_x), u (N, n_u), x_next (N, n_x) of "
                        "DATA.npz: an affine part (least squares) carried by exact pass-through neurons plus a ReLU "
                        "residual (PyTorch, fixed seed), normalisation folded into the weights. eps_x = the largest "
                        "error on a held-out fraction times a safety factor: a measured bound, not a proof. Writes "
                        "an .npz model with eps_x and how it was obtained. Exit code 2 on bad data.")
    fi.add_argument("data", metavar="DATA.npz", help=".npz file with arrays x, u, x_next")
    fi.add_argument("--hidden", default="16,16", help="hidden layer sizes of the residual (default 16,16)")
    fi.add_argument("--out", required=True, metavar="FILE", help="where to write the .npz model")
    fi.add_argument("--val-frac", type=float, default=0.2, metavar="F",
                    help="held-out fraction that measures eps_x (default 0.2)")
    fi.add_argument("--safety-factor", type=float, default=2.0, metavar="S",
                    help="eps_x = S x the held-out maximum error (default 2)")
    fi.add_argument("--steps", type=int, default=4000, help="optimiser steps (default 4000)")
    fi.add_argument("--seed", type=int, default=0)
    fi.set_defaults(func=cmd_fit)

    ca = sub.add_parser("campaign", help="many closed-loop runs (map x seed x disturbance mode), resumable",
                        description="Run every MAP x seed x disturbance mode as an independent closed-loop run "
                        "(plan with that seed, then track), locally in a process pool or on a Dask cluster. "
                        "Each finished run is appended to DIR/runs.jsonl at once; rerunning the same command "
                        "skips finished runs. Writes DIR/campaign.json (aggregates) and DIR/campaign.png. Exit "
                        "code 0 when no run collided or left its certified box; 1 otherwise; 3 when a run's guard "
                        "failed (status "
                        "error, named on stderr); 2 on bad input.")
    ca.add_argument("maps", nargs="+", metavar="MAP", help="TOML map files")
    ca.add_argument("--seeds", type=int, default=3, metavar="N", help="seeds 0..N-1 per map and mode (default 3)")
    ca.add_argument("--disturbance", default="uniform,corners,adversarial", metavar="MODES",
                    help="comma-separated modes from uniform, corners, adversarial (default: all three)")
    ca.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="K",
                    help="local worker processes (default: one per CPU core; 1 runs in this process)")
    ca.add_argument("--scheduler", metavar="ADDRESS", help="run on the Dask cluster whose scheduler is at "
                    "ADDRESS (e.g. tcp://host:8786) instead of locally; needs the 'cluster' extra")
    ca.add_argument("--out", default="runs/campaign", metavar="DIR", help="output folder (default runs/campaign)")
    ca.add_argument("--max-steps", type=int, default=3000, metavar="N", help="step limit per run (default 3000)")
    ca.add_argument("--plan-time", type=float, metavar="S",
                    help="planner time limit per run (default: the map's [planner] time_limit, else the system's)")
    ca.add_argument("--horizon", type=int, metavar="N",
                    help="the guard's horizon for every run (default: each map's [guard] horizon, else 1)")
    ca.set_defaults(func=cmd_campaign)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    for name in ("max_steps", "samples", "epochs", "steps"):
        if getattr(args, name, 1) is not None and getattr(args, name, 1) < 1:
            print(f"rrtguard: error: --{name.replace('_', '-')} must be >= 1", file=sys.stderr)
            return EXIT_BAD_INPUT
    try:
        return args.func(args)
    except InputError as exc:
        print(f"rrtguard: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("rrtguard: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
