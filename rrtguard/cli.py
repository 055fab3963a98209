"""The ``rrtguard`` command.

    rrtguard plan-and-track MAP [--out DIR] [--seed N] [--disturbance uniform|corners|adversarial] [--max-steps N]
             [--model FILE] [--horizon N] [--plan-time S] [--animate] [--trust-code]
    rrtguard train car --out FILE [--samples N] [--epochs N] [--seed N]
    rrtguard campaign MAP [MAP ...] --seeds N --disturbance uniform,corners,adversarial --out DIR
             [--workers K] [--scheduler ADDRESS] [--max-steps N] [--horizon N] [--plan-time S] [--trust-code]

Bad input (a malformed map, a wrong network, a flag out of range, an output path that cannot be a folder, a map
that names code without ``--trust-code``) gives one line ``rrtguard: error: ...`` and exit code 2, before
anything is written: every input is checked before the output folder is created.  A run that does not reach
the goal exits with 1; a run whose guard failed (status ``error``: a bug, never an honest dead end, or a user's
function that raised, SystemExit included) exits with 3 with its summary written; a run stopped because a
measurement missed the box certified for it (status ``model_breach``: the model's bounds failed) exits with 4.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from pathlib import Path

import numpy as np

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_ERROR, EXIT_BREACH = 0, 1, 2, 3, 4


class InputError(Exception):
    """Bad input from the user: printed as one line, exit code 2."""


def _json(path: Path, obj) -> None:
    """``obj`` as JSON at ``path``, atomically under a unique temporary name (``files.atomic_write``); numbers
    that are not finite become null (``runrecord.json_ready``), so writing can never fail on one."""
    from .files import atomic_write
    from .runrecord import json_ready

    atomic_write(path, json.dumps(json_ready(obj), indent=1, allow_nan=False) + "\n")


_SEED_MAX = 2**32 - 1   # OMPL's and numpy's seeds are unsigned 32-bit here
_PSEUDO_FS = ("/proc", "/sys", "/dev")   # kernel file systems: never a place for results


def _check_out(value: str, flag: str = "--out", folder: bool = True) -> Path:
    """The output path of ``flag``, checked without writing anything: not empty, not under /proc, /sys or /dev,
    not an existing file (``folder``) or folder (a file output), its nearest existing ancestor a writable
    folder (/dev/shm, a tmpfs, is allowed).  Creating it may still fail: ``_make_out`` makes that bad input too."""
    if not value or not value.strip():
        raise InputError(f"{flag}: empty path (give a folder, e.g. {flag} runs/latest)")
    out = Path(value)
    full = Path(os.path.abspath(value))
    for fs in _PSEUDO_FS:
        if (full == Path(fs) or Path(fs) in full.parents) and Path("/dev/shm") not in (full, *full.parents):
            raise InputError(f"{flag} {value}: under {fs}, a kernel file system, not a place for results")
    if out.exists() and folder and not out.is_dir():
        raise InputError(f"{flag} {value}: exists and is not a folder")
    if out.exists() and not folder and out.is_dir():
        raise InputError(f"{flag} {value}: is a folder (give a file name)")
    anc = full if folder else full.parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise InputError(f"{flag} {value}: {anc} is a file, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise InputError(f"{flag} {value}: folder {anc} is not writable")
    return out


def _make_out(out: Path, flag: str = "--out") -> None:
    """Create the output folder: the first write; a failure is bad input (nothing else written yet)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{flag} {out}: cannot create the folder ({exc.strerror or exc})") from None


def _check_seed(value: int, flag: str = "--seed") -> None:
    if not 0 <= value <= _SEED_MAX:
        raise InputError(f"{flag} must be an integer in 0..{_SEED_MAX}, got {value}")


def _check_scheduler(address: str, timeout_s: float = 3.0) -> None:
    """``--scheduler``: tcp://HOST:PORT (or tls://, or HOST:PORT), reachable within ``timeout_s`` (a plain TCP
    connect, so an unreachable scheduler is one line in seconds, not Dask's 30 s wait and a traceback)."""
    import re
    import socket

    m = re.fullmatch(r"(?:(?:tcp|tls)://)?(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})", address.strip())
    if not m or not 1 <= int(m.group(2)) <= 65535:
        raise InputError(f"--scheduler {address!r}: expected tcp://HOST:PORT (e.g. tcp://127.0.0.1:8786)")
    host, port = m.group(1).strip("[]"), int(m.group(2))
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        raise InputError(f"--scheduler {address}: cannot connect within {timeout_s:g} s "
                         f"({exc.strerror or type(exc).__name__})") from None


def _deadline_arg(text: str):
    """``--deadline``: seconds per guard step (a finite number > 0) or "off"."""
    if text.strip().lower() == "off":
        return "off"
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (np.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected seconds > 0 or \"off\", got {text!r}")
    return v


def _check_common(args) -> None:
    """The flags both commands share, checked before any map is read."""
    if args.plan_time is not None and not (args.plan_time > 0 and np.isfinite(args.plan_time)):
        raise InputError(f"--plan-time must be a finite number > 0, got {args.plan_time}")
    if args.horizon is not None:
        from .limits import horizon_problem

        msg = horizon_problem(args.horizon)
        if msg:
            raise InputError(f"--horizon {msg}")


def _checked(platform, map_path, invariant: bool = True):
    """What only a built platform can tell, as bad input rather than a guard failure later: its eps_x (the map's or
    the model file's) and, unless ``invariant`` is False, the map's [guard] invariant file.  ValueError."""
    from .boxes import check_eps_x

    if platform.eps_x is not None:
        check_eps_x(platform.eps_x, platform.scenario.state_box, f"{map_path}: eps_x")
    if invariant:
        platform.invariant  # noqa: B018 -- loads and checks the file
    if platform.range_warning is not None:  # not bad input: the run goes on, told where eps_x does not hold
        print(f"rrtguard: warning: {map_path}: {platform.range_warning}", file=sys.stderr)
    return platform


def _load_inputs(args, invariant: bool = True, out_folder: bool = True):
    """Everything the user gave us, validated, before any output is written (with the map's [guard] invariant
    file unless ``invariant`` is False; ``--out`` a folder, or a file unless ``out_folder``)."""
    from .io import load_replacement
    from .systems import load_scenario, make_platform, with_deadline

    _check_common(args)
    _check_seed(args.seed)
    _check_out(args.out, folder=out_folder)
    try:
        scenario = with_deadline(load_scenario(args.map, trust_code=args.trust_code),
                                 getattr(args, "deadline", None))
    except ValueError as exc:
        raise InputError(str(exc)) from None
    model, eps_x = None, None
    try:
        if args.model is not None:
            model, eps_x = load_replacement(args.model, scenario.state_box, scenario.control_box.dim)
        overrides = {"time_limit": args.plan_time}
        platform = make_platform(scenario, model, eps_x, planner=overrides, horizon=args.horizon)
        return _checked(platform, args.map, invariant)
    except ValueError as exc:
        raise InputError(str(exc)) from None


def _summary(platform, args, **fields) -> dict:
    """summary.json: the shared run record (``rrtguard.runrecord``: the key names of runs.jsonl) with this run's
    map, system and settings."""
    from .runrecord import empty_record

    sc = platform.scenario
    return empty_record(system=sc.system, map=str(sc.path), seed=args.seed, disturbance=args.disturbance,
                        horizon=platform.horizon, deadline_s=platform.deadline, encoding=platform.encoding,
                        status="no_plan", tree_nodes=0, max_steps=args.max_steps) | fields


#: summary.json while a run is under way: replaced when it ends, so a process killed (or ended by os._exit in code
#: that was not isolated) leaves an honest error, never no summary or an old one
_UNFINISHED = ("the run did not finish: this summary is written when the run starts and replaced when it ends; the "
               "process was killed or crashed before that")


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
    from .plotting import plot_plan, plot_track
    from .run import plan_once, track_plan
    from .runrecord import plan_fields, track_fields
    from .tracking import RunStatus

    sc = platform.scenario
    out = Path(args.out)
    _make_out(out)
    print(f"rrtguard: {sc.name}: {sc.system}, {len(sc.obstacles)} obstacles, "
          f"net {platform.model}, eps_x {np.round(platform.eps_x, 4).tolist()}")
    _json(out / "summary.json", _summary(platform, args, status="error", message=_UNFINISHED))
    platform.model.save(out / "model.npz", eps_x=platform.eps_x)

    plan = plan_once(platform, args.seed)
    if plan.result is None:
        _json(out / "summary.json", _summary(platform, args, message=plan.error, plan_s=plan.seconds))
        print(f"rrtguard: planning failed: {plan.error}", file=sys.stderr)
        return EXIT_FAILED
    result, plan_s = plan.result, plan.seconds
    _json(out / "plan.json", result.to_json())
    plot_plan(platform, result, out / "plan.png")
    print(f"rrtguard: planned in {plan_s:.2f} s: {result.n_nodes} tree nodes, "
          f"{len(result.reference)} waypoints, l1 length {result.path_length_l1:.2f}")

    bar, progress = _track_bar(args, len(result.reference))
    try:
        tr = track_plan(platform, plan, seed=args.seed, mode=args.disturbance, max_steps=args.max_steps,
                        plan_time=args.plan_time, progress=progress)
    except KeyboardInterrupt:   # Ctrl-C: the summary says so rather than "killed or crashed"
        bar.close()
        _json(out / "summary.json", _summary(platform, args, **plan_fields(result, plan_s), status="error",
                                             message="interrupted (Ctrl-C) before the run finished"))
        raise
    except BaseException as exc:  # a bug (the loop reports a user's failing function itself): status error
        bar.close()
        msg = f"the closed loop failed: {type(exc).__name__}: {exc}"
        _json(out / "summary.json", _summary(platform, args, **plan_fields(result, plan_s), message=msg))
        print(f"rrtguard: error: {msg}; wrote {out}/summary.json", file=sys.stderr)
        return EXIT_ERROR
    bar.close()
    summary = _summary(platform, args, **plan_fields(result, plan_s), **track_fields(platform, tr))
    if platform.truth.body is not None:
        summary["body_outline"] = platform.truth.body.outline().tolist()
    _json(out / "trace.json", tr.trace_json())
    _json(out / "summary.json", summary)
    plot_track(platform, result, tr, out / "track.png")
    if getattr(args, "animate", False):
        from .plotting import animate_track

        animate_track(platform, result, tr, out / "track.gif")
    g = summary["guard_ms"] or {"median": float("nan"), "p90": float("nan")}
    kinds = [f"{n} {what}" for n, what in ((tr.fallback_steps, "steps on the shifted tail"),
                                           (tr.short_steps, "steps by the horizon-1 guard"),
                                           (tr.witness_steps, "witnesses of the invariant set started"),
                                           (tr.a2_broken_steps, "steps measured wider than C's eps_y"),
                                           (len(tr.replans), "replans")) if n]
    steps = f" ({', '.join(kinds)})" if kinds else ""
    print(f"rrtguard: {tr.status}: {tr.message}; collisions {tr.collisions}, box escapes {tr.box_escapes}, "
          f"guard {g['median']:.2f} ms median / {g['p90']:.2f} ms p90{steps}; wrote {out}/")
    _warn_a2(tr.a2_broken_steps)
    if tr.status == RunStatus.ERROR:
        return EXIT_ERROR
    if tr.status == RunStatus.MODEL_BREACH:
        return EXIT_BREACH
    return EXIT_OK if tr.reached_goal else EXIT_FAILED


def _warn_a2(n: int) -> None:
    """Steps measured with a bound wider than the invariant set's eps_y (``a2_broken_steps``): a fact, not a failure
    (every applied control was still certified), but C's recurrence promise assumes A2 and does not cover them."""
    if n:
        print(f"rrtguard: warning: C's eps_y was exceeded on {n} step(s) (assumption A2): the invariant set's "
              f"recurrence promise does not hold for them; every applied control was still certified",
              file=sys.stderr)


def _modes(text: str) -> list[str]:
    from .systems.base import MODES

    modes = [m.strip() for m in text.split(",")]
    for m in modes:
        if m not in MODES:
            raise InputError(f"--disturbance: unknown mode {m!r} in {text!r} (choose from {', '.join(MODES)}, "
                             f"comma separated)")
    if len(set(modes)) != len(modes):
        raise InputError(f"--disturbance: a mode is repeated in {text!r}")
    return modes


def cmd_campaign(args) -> int:
    from .campaign import MAX_RUNS, CampaignInputError, RunLog, count_runs, run_campaign, too_many_runs
    from .io import load_replacement
    from .systems import load_scenario, make_platform

    modes = _modes(args.disturbance)
    if args.seeds < 1:
        raise InputError(f"--seeds must be >= 1, got {args.seeds}")
    n_runs = count_runs(args.maps, range(args.seeds), modes)
    if n_runs > MAX_RUNS:   # before anything is built (issue 26: 3*10^9 specs took 59 s and 2.9 GB to fail)
        raise InputError(f"--seeds {args.seeds}: {too_many_runs(n_runs)}")
    if args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    _check_common(args)
    out = _check_out(args.out)
    try:
        RunLog(out / "runs.jsonl").check_file()
    except CampaignInputError as exc:
        raise InputError(str(exc)) from None
    for m in args.maps:  # every map (with the --model file, when given) is checked before anything runs or is written
        try:
            sc = load_scenario(m, trust_code=args.trust_code)
            net, eps_x = ((None, None) if args.model is None else
                          load_replacement(args.model, sc.state_box, sc.control_box.dim))
            _checked(make_platform(sc, net, eps_x, planner={"time_limit": args.plan_time}, horizon=args.horizon), m)
        except ValueError as exc:
            raise InputError(str(exc)) from None
    if args.scheduler is not None:
        try:
            import dask.distributed  # noqa: F401
        except ImportError:
            raise InputError("--scheduler needs dask.distributed: pip install 'rrtguard[cluster]'") from None
        _check_scheduler(args.scheduler)
    import signal
    import threading

    def _term(signum, frame):  # a kill (SIGTERM) stops like Ctrl-C: workers are shut down, finished runs kept
        raise KeyboardInterrupt

    def _note(text):   # records set aside on resume: one line each, before the runs start
        print(f"rrtguard: note: {text}", file=sys.stderr)

    _make_out(out)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _term) if main_thread else None
    try:
        s = run_campaign(args.maps, range(args.seeds), modes, out, workers=args.workers, scheduler=args.scheduler,
                         max_steps=args.max_steps, plan_time=args.plan_time, horizon=args.horizon,
                         deadline=args.deadline, progress=not args.quiet, trust_code=args.trust_code, note=_note,
                         model=args.model)
    except CampaignInputError as exc:   # another campaign holds the folder: nothing was written
        raise InputError(str(exc)) from None
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
    rate = f", {s['runs_per_minute']:.1f} runs/min" if s["runs_per_minute"] else ""
    g = s["guard_ms"] or {}
    gms = " / ".join("-" if g.get(k) is None else f"{g[k]:.2f}" for k in ("median", "p99", "max"))
    print(f"rrtguard: campaign: {s['runs']} runs ({s['executed']} run now, {s['skipped']} already done{rate}), "
          f"{s['steps']} steps; reached {s['reached']}, stuck {s['stuck']}, step limit {s['step_limit']}, "
          f"no plan {s['no_plan']}, model breach {s['model_breach']}, errors {s['error']}; collisions "
          f"{s['collisions']}, box escapes "
          f"{s['box_escapes']}; guard {gms} ms median / p99 / max; wrote {out}/")
    _warn_a2(s["a2_broken_steps"])
    import re
    from collections import Counter

    causes = Counter(re.sub(r"^step \d+: ", "", r["message"]) for r in s["not_reached"] if r["status"] != "error")
    for cause, n in causes.most_common(3):
        print(f"rrtguard:   {n} run(s) not reaching the goal: {cause}")
    for r in s["not_reached"]:
        if r["status"] == "error":
            print(f"rrtguard:   error in run {r['map']} seed {r['seed']} {r['disturbance']}: {r['message']}",
                  file=sys.stderr)
    if s["error"]:
        return EXIT_ERROR
    if s["collisions"] + s["box_escapes"]:
        return EXIT_FAILED
    return EXIT_BREACH if s["model_breach"] else EXIT_OK


def cmd_train(args) -> int:
    if args.system != "car":
        raise InputError(f"train: only the car has a learned model (the robot's net is hand-built), "
                         f"got {args.system!r}")
    _check_seed(args.seed)
    out = _check_out(args.out, folder=False)
    if not out.parent.is_dir():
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


def _int_list(value: str | None, n: int, flag: str, least: int = 1) -> list[int] | None:
    """``--cells 24`` or ``--cells 24,24,8,8``: n integers >= least (one is repeated), or None when not given."""
    if value is None:
        return None
    try:
        v = [int(t) for t in str(value).split(",")]
    except ValueError:
        raise InputError(f"{flag}: expected an integer or {n} comma-separated integers, got {value!r}") from None
    if len(v) == 1:
        v = v * n
    if len(v) != n or min(v) < least:
        raise InputError(f"{flag}: expected {n} integers >= {least} (one per dimension), got {value!r}")
    return v


def _eps_y_option(args, sc) -> np.ndarray:
    """C's eps_y: the map's fixed [uncertainty] eps_y, or --eps-y for a map whose sensor gives one per step."""
    from .boxes import as_vector

    given = None
    if args.eps_y is not None:
        try:
            given = as_vector([float(t) for t in args.eps_y.split(",")], "--eps-y", sc.state_box.dim, nonneg=True)
        except ValueError as exc:
            raise InputError(f"{exc} (e.g. --eps-y {','.join(['0.1'] * sc.state_box.dim)})") from None
    if sc.eps_y is None:
        if given is None:
            raise InputError(f"{sc.path}: [uncertainty] eps_y: this {sc.system}'s sensor gives eps_y per step; the set "
                             f"needs one fixed bound: pass --eps-y with {sc.state_box.dim} numbers (steps whose "
                             f"measured box is wider break the theorem's assumption A2)")
        return given
    if given is not None and not np.array_equal(given, sc.eps_y):
        raise InputError(f"--eps-y: the map fixes [uncertainty] eps_y = {sc.eps_y.tolist()}; a set for another eps_y "
                         f"would be refused by its [guard] invariant (leave --eps-y out)")
    return sc.eps_y


def cmd_invariant(args) -> int:
    """Compute (or reuse, when the file matches inputs and options) the map's recurrent safe set C."""
    import dataclasses

    from .control import invariant_defaults as dflt
    from .control.invariant import MAX_BYTES, InvariantSet, options_key
    from .control.invariant_compute import estimate

    args.plan_time, args.horizon, args.seed = None, None, 0
    out = _check_out(args.out, folder=False)
    if out.suffix.lower() != ".npz":
        raise InputError(f"--out {args.out}: the set is an .npz file (its plot is written beside it as .png); give "
                         f"a name ending in .npz")
    # the map may already name the file this command makes: its [guard] invariant is not read here; its [model]
    # dynamics (the true system, code) is never used here, so it is neither required to be trusted nor imported
    from .io import load_replacement
    from .systems import load_scenario, make_platform

    _check_common(args)
    try:
        sc = load_scenario(args.map, trust_code=True)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if sc.model and sc.model.get("dynamics"):
        sc = dataclasses.replace(sc, model={**sc.model, "dynamics": None, "trusted": False})
    n_x, n_u = sc.state_box.dim, sc.control_box.dim
    try:
        model, eps_x = None, None
        if args.model is not None:
            model, eps_x = load_replacement(args.model, sc.state_box, n_u)
        platform = _checked(make_platform(sc, model, eps_x), args.map, invariant=False)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    eps_y = _eps_y_option(args, sc)
    if args.around_equilibrium:
        given = [f for f, v in (("--cells", args.cells), ("--levels", args.levels), ("--steps", args.steps),
                                ("--controls", args.controls), ("--hull", None if args.hull == "measured" else 1))
                 if v is not None]
        if given:
            raise InputError(f"--around-equilibrium builds a polytope, not cells: {', '.join(given)} do not apply")
        return _invariant_polytope(args, sc, platform, eps_y, out)
    cells, controls, levels = dflt.choose(platform.model, sc.state_box, sc.control_box, platform.eps_x,
                                          platform.eps_u, platform.guard_obstacles,
                                          _int_list(args.cells, n_x, "--cells"),
                                          _int_list(args.controls, n_u, "--controls"), args.levels,
                                          cells_given=args.cells is not None)
    steps = args.steps if args.steps is not None else 1
    if not (np.isfinite(args.time_limit) and args.time_limit > 0):
        raise InputError(f"--time-limit must be a number of seconds > 0, got {args.time_limit}")
    if steps < 1 or levels < 0:
        raise InputError(f"--steps must be >= 1 and --levels >= 0, got {steps} and {levels}")
    periodic = sc.periodic
    # budgets before anything is allocated: one line with the estimate and the flag to change
    base = int(np.prod(cells, dtype=object))
    if base > args.max_cells:
        raise InputError(f"--cells {','.join(map(str, cells))}: {base:,} cells, more than --max-cells "
                         f"{args.max_cells:,}; use fewer cells per dimension (or raise --max-cells)")
    m = int(np.prod(controls, dtype=object))
    if m > 4096:
        raise InputError(f"--controls {','.join(map(str, controls))}: {m:,} grid controls; the witness family grows as "
                         f"their square (at most 4,096 grid controls; 3 per control dimension is the default)")
    need = estimate(n_x, cells, levels, m, args.max_cells)
    if need["bytes"] > MAX_BYTES:
        raise InputError(f"--cells / --levels: about {need['bytes'] / 2**30:.1f} GiB needed ({need['fine_cells']:,} "
                         f"fine cells: {' x '.join(map(str, cells))} cells refined {levels} times), more than "
                         f"{MAX_BYTES / 2**30:.0f} GiB; use fewer --cells or --levels")
    sep = 2 * _solver_margin(platform)
    inputs = (platform.model, sc.state_box, sc.control_box, platform.eps_x, platform.eps_u)
    hull = {"in-c": "in C", "measured": "measured"}[args.hull]
    opts = options_key(cells, controls, "auto" if args.steps is None else steps, levels, periodic, sep, hull)
    if out.exists():
        try:
            C = InvariantSet.load(out)
            if C.options == opts:
                C.check_matches(str(out), *inputs, eps_y=eps_y, obstacles=platform.guard_obstacles)
                print(f"rrtguard: invariant: reused {out} (same inputs and options, re-checked): {_describe(C)}")
                _warn_invariant(C, platform, args)
                return EXIT_OK
        except ValueError:
            pass  # another model, box, options, or a file that fails its check: computed again below
    try:
        C = dflt.compute(*inputs, eps_y, platform.guard_obstacles, cells=cells, controls=controls, levels=levels,
                         steps=args.steps, start=sc.start, periodic=periodic, separation=sep,
                         max_cells=args.max_cells, time_limit=args.time_limit, progress=not args.quiet, hull=hull,
                         retry=args.cells is None)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    _say_retry(C, cells, sc)
    if args.cells is None and dflt.wants_polytope(C, sc.start):   # the defaults' third try (invariant_defaults)
        P = _third_try(C, sc, platform, eps_y, args)
        if P is not None:
            return _write_polytope(P, sc, out)
    C.options = opts
    _make_out(out.parent)
    C.save(out)
    png = out.with_suffix(".png")
    from .plotting import plot_invariant

    plot_invariant(C, png, plane=platform.plane_dims, labels=(sc.model or {}).get("state_names"),
                   obstacles=platform.guard_obstacles, start=sc.start)
    print(f"rrtguard: invariant: {_describe(C)}; wrote {out}, {png}")
    _warn_invariant(C, platform, args)
    return EXIT_OK


def _polytope(sc, platform, eps_y, args):
    """(P, "") or (None, why): ``invariant_defaults.polytope_instead`` with the CLI's progress lines."""
    from .control import invariant_defaults as dflt

    say = None if args.quiet else (lambda line: print(f"rrtguard: invariant: polytope: {line}", flush=True))
    return dflt.polytope_instead(platform.model, sc.state_box, sc.control_box, platform.eps_x, eps_y, platform.eps_u,
                                 platform.guard_obstacles, sc.start, progress=say)


def _invariant_polytope(args, sc, platform, eps_y, out) -> int:
    """--around-equilibrium: a polytope P around the net's equilibrium nearest the map's start, proven by one MILP a
    face (``control.polytope_design``); exit 1 when no design is proven, P meets an obstacle or misses the start."""
    P, why = _polytope(sc, platform, eps_y, args)
    if P is None:
        print(f"rrtguard: invariant: {why}; nothing written", file=sys.stderr)
        return EXIT_FAILED
    return _write_polytope(P, sc, out)


def _third_try(C, sc, platform, eps_y, args):
    """The defaults' third try (the cells' set is empty or misses the start): a proven polytope, or None (said)."""
    what = "is empty" if C.n_cells == 0 else "misses the start"
    P, why = _polytope(sc, platform, eps_y, args)
    if P is None:
        print(f"rrtguard: invariant: the cells' set {what}; a polytope around an equilibrium was tried: {why}")
        return None
    print(f"rrtguard: invariant: the cells' set {what}; a polytope around the equilibrium "
          f"{(np.round(P.x0, 4) + 0.0).tolist()} was proven and holds the start: written instead")
    return P


def _write_polytope(P, sc, out) -> int:
    from .plotting import plot_polytope

    _make_out(out.parent)
    P.save(out)
    png = plot_polytope(P, out.with_suffix(".png"), labels=(sc.model or {}).get("state_names"))
    print(f"rrtguard: invariant: {P.summary()}, {P.seconds:.1f} s; wrote {out}, {png} (use it as [guard] invariant, "
          f"or rrtguard.PolytopeSet.load and rrtguard.PolytopePolicy)")
    if P.volume_fraction < 0.5:
        print(f"rrtguard: warning: P is only {P.volume_fraction:.2f} of X (< 0.5): its width is what the worst-case "
              f"noise spreads the loop to ({P.info.get('spread_ratio', float('nan')):.2f} of X's room); a smaller "
              f"eps_y, eps_x or eps_u gives a larger P", file=sys.stderr)
    return EXIT_OK


def _say_retry(C, cells, sc) -> None:
    """One line on the defaults' second try (finer cells where the obstacles are), when there was one."""
    tried = C.second_try
    if tried is None:
        return
    n_x = sc.state_box.dim
    names = (sc.model or {}).get("state_names") or [f"x{d}" for d in range(n_x)]
    finer = ", ".join(names[d] for d in range(n_x) if tried["cells"][d] != cells[d])
    head = (f"rrtguard: invariant: {' x '.join(map(str, cells))} cells gave a set under half of X or without the "
            f"start, so twice the cells in the obstacles' dimensions ({finer}) were tried")
    if tried["kept"]:
        print(f"{head}: they gave more (kept)")
    elif tried["volume_fraction"] is None:
        print(f"{head}: not computed ({tried['why']})")
    else:
        cut = f" ({tried['cut']:,} cells cut at the time limit)" if tried.get("cut") else ""
        print(f"{head}: they gave {tried['volume_fraction']:.3f}{cut}, no more (the first set kept)")


def _solver_margin(platform) -> float:
    from .control.invariant_certify import solver_margin

    sc = platform.scenario
    return solver_margin(platform.model, sc.state_box, sc.control_box, platform.eps_x, platform.eps_u)


def _describe(C) -> str:
    depth = int(C.cells.level.max(initial=0))
    grid = " x ".join(map(str, C.cells.base)) + {0: "", 1: " refined once"}.get(depth, f" refined {depth} times")
    ret = ("empty" if C.n_cells == 0 else "control invariant (returns in 1 step)" if C.steps == 1 else
           f"returns within {C.steps} steps")
    cut = f", {C.cut:,} cells cut unsearched at the time limit (--time-limit)" if C.cut else ""
    hull = "" if C.hull == "measured" else ", hulls in C"
    return (f"{C.n_cells:,} of {C.n_leaves:,} cells ({grid}{hull}), volume fraction {C.volume_fraction:.3f} of X minus "
            f"obstacles, {ret}, {len(C.complement_boxes()):,} boxes outside, {C.seconds:.1f} s{cut}")


def _warn_invariant(C, platform, args) -> None:
    """A set too small to be useful, or one the map's start is not in: say so, naming what to change."""
    sc = platform.scenario
    hints = ("--cells (more per dimension), --levels (refine the boundary), --steps (return later)")
    if C.volume_fraction < 0.5:  # as invariant_defaults.useful
        print(f"rrtguard: warning: C is only {C.volume_fraction:.2f} of X minus the obstacles (< 0.5): try {hints}; "
              f"a smaller eps_y or eps_x shrinks it less", file=sys.stderr)
    if sc.start is not None and not C.contains(sc.start):
        print(f"rrtguard: warning: the map's start {np.round(sc.start, 4).tolist()} is not in C: a guard with this "
              f"set cannot start there; try {hints}, or move [task] start", file=sys.stderr)


def _load_truth(spec: str, data: Path):
    """``--truth module:function`` (a module next to DATA, else installed; never the current folder) or
    ``--truth path/file.py:function``: the true step f(x, u) -> x+; any problem is one InputError naming it."""
    import re

    from .systems.custom import load_dynamics_module

    m = re.fullmatch(r"(.+\.py|[A-Za-z_][\w.]*):([A-Za-z_]\w*)", spec.strip())
    if not m:
        raise InputError(f"--truth {spec!r}: expected module:function or path/file.py:function")
    mod, func = m.groups()
    if mod.endswith(".py"):
        path = Path(mod)
        if not path.is_file():
            raise InputError(f"--truth {spec}: no such file {path}")
        name, folder = path.stem, path.resolve().parent
    else:
        name, folder = mod, data.resolve().parent
    try:
        module = load_dynamics_module(name, folder)
    except ImportError as exc:   # the maps' loader: its "map's folder" is the data file's here
        text = str(exc).replace("the map's folder", "the data file's folder")
        raise InputError(f"--truth {spec}: {text}") from None
    f = getattr(module, func, None)
    if not callable(f):
        raise InputError(f"--truth {spec}: module {mod} has no function {func!r}")
    return f


_FIT_FLAGS = {"val_frac": "--val-frac", "safety_factor": "--safety-factor", "alpha": "--alpha", "delta": "--delta",
              "steps": "--steps", "hidden": "--hidden"}


def cmd_fit(args) -> int:
    """rrtguard fit DATA.npz: a ReLU net with an exact part and a learned residual, and its eps_x: a
    distribution-free quantile bound times a safety factor, or with --truth a rigorous bound (rrtguard.learning.fit)."""
    from .learning.fit import check_options, fit_result, load_data, save_fit

    out = _check_out(args.out, folder=False)
    if out.suffix.lower() != ".npz":
        raise InputError(f"--out {args.out}: fit writes an .npz model file; give a name ending in .npz")
    _check_seed(args.seed)
    try:
        hidden = [int(h) for h in args.hidden.split(",")]
    except ValueError:
        raise InputError(f"--hidden: expected layer sizes like 16,16, got {args.hidden!r}") from None
    truth = None
    if args.truth is not None:
        if not args.trust_code:
            raise InputError(f"--truth {args.truth}: runs Python code; pass --trust-code to allow it (nothing was "
                             f"imported)")
    try:
        x, u, xn = load_data(args.data)
        check_options(x.shape[0], hidden=hidden, val_frac=args.val_frac, safety_factor=args.safety_factor,
                      alpha=args.alpha, delta=args.delta, steps=args.steps, n_in=x.shape[1] + u.shape[1],
                      n_x=x.shape[1], names=_FIT_FLAGS)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if args.truth is not None:
        truth = _load_truth(args.truth, Path(args.data))
    try:
        res = fit_result(x, u, xn, hidden, val_frac=args.val_frac, safety_factor=args.safety_factor,
                         alpha=args.alpha, delta=args.delta, steps=args.steps, seed=args.seed,
                         progress=not args.quiet, truth=truth, truth_name=f"--truth {args.truth}")
    except ValueError as exc:
        raise InputError(str(exc)) from None
    _make_out(out.parent)
    save_fit(res, out)
    info, q = res.info, res.quantile
    n_x = res.n_x
    exact = [j for j in range(n_x) if j not in info["learned_outputs"]]
    parts = [f"{info['n_train']:,} training / {info['n_val']:,} held-out transitions"]
    if exact:
        parts.append("exact: " + ", ".join(f"x[{j}]" for j in exact) +
                     (f" (clips: {'; '.join(info['clips'])})" if info["clips"] else ""))
    if info["learned_outputs"]:
        parts.append(f"learned residual {','.join(map(str, info['hidden']))} on "
                     + ", ".join(f"x[{j}]" for j in info["learned_outputs"]))
    print(f"rrtguard: fit: {'; '.join(parts)}; {info['train_seconds']:.1f} s")
    fmt = lambda v: "[" + ", ".join(f"{a:.3g}" for a in v) + "]"  # noqa: E731
    if res.rigorous:
        r = info["rigorous"]
        print(f"rrtguard: eps_x = {fmt(res.eps_x)} (rigorous): >= the largest error of {args.truth} over the data's "
              f"range, {r['cells']:,} cells{'' if r['converged'] else ' (budget reached: valid, maybe loose)'}; "
              f"largest error found {fmt(r['found'])}; the statistical eps_x would be "
              f"{fmt(info['eps_x_statistical'])}")
    else:
        print(f"rrtguard: eps_x = {fmt(res.eps_x)} (statistical) = {info['safety_factor']:g} x "
              f"{fmt(res.eps_x_quantile)}: {q.describe()}, for transitions drawn i.i.d. like the data; the factor "
              f"{info['safety_factor']:g} is a margin, not part of the bound")
        ratio = float(np.max(res.val_max / np.maximum(res.train_max, 1e-300)))
        if ratio > 1.5 and float(np.max(res.val_max)) > 1e-9:
            print(f"rrtguard: note: the held-out errors reach {ratio:.2g}x the training errors: the data are thin "
                  f"for this net, and fresh errors may pass eps_x (more transitions, or --truth for a proof)")
    rx = ", ".join(f"[{a:.4g}, {b:.4g}]" for a, b in zip(res.z_lower[:n_x], res.z_upper[:n_x]))
    ru = ", ".join(f"[{a:.4g}, {b:.4g}]" for a, b in zip(res.z_lower[n_x:], res.z_upper[n_x:]))
    print(f"rrtguard: range: x in {rx}; u in {ru} (beyond it the model extrapolates)")
    print(f"rrtguard: wrote {out}: {res.model}")
    return EXIT_OK


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump on stderr noise
        self.exit(EXIT_BAD_INPUT, f"rrtguard: error: {message} (see rrtguard --help)\n")


def _add_loop_flags(sp, per_run: bool) -> None:
    """The closed loop's flags, shared by plan-and-track and campaign (``per_run``: the campaign's wording)."""
    each = " of every run" if per_run else ""
    sp.add_argument("--max-steps", type=int, default=3000, metavar="N",
                    help=f"step limit{each or ' of the loop'} (default 3000)")
    sp.add_argument("--plan-time", type=float, metavar="S", help=f"planner time limit{each} in seconds (default: "
                    "the map's [planner] time_limit, else the system's)")
    sp.add_argument("--horizon", type=int, metavar="N",
                    help=f"the guard's horizon{each}: N predicted boxes, each inside X and off every obstacle, one "
                         "control applied per step, 1 <= N <= 50; at N > 1 the loop searches a trust region around "
                         "its last plan first (milliseconds: an LP with the plan's neuron phases fixed), and where no "
                         "region holds a plan applies the horizon-1 guard's certified control (the full N-step MILP "
                         "takes seconds at N = 10); default: the map's [guard] horizon, else 1 = the paper's eq. (mip)")
    sp.add_argument("--deadline", type=_deadline_arg, metavar="S|off",
                    help=f"seconds per guard step{each}, or off: the whole step (every rung, every solver call, the "
                         "certificate) stops there and applies the best certified control found, else the certified "
                         "tail or C's witness (README, 'Real time'); default: the map's [guard] deadline, else the "
                         "system's control period, else 0.05")


def _add_plan_and_track(sub) -> None:
    from .systems.base import MODES

    pt = sub.add_parser("plan-and-track", help="plan a reference path on a map and track it with the safety guard",
                        description="Plan a reference path on MAP with the reachability-guided RRT (Dijkstra picks the "
                        "l1-shortest path in the tree), then track it in closed loop: each step the MILP guard picks "
                        "the control whose certified next-state box is safe and closest to the waypoint (the guard "
                        "certifies every control; the loop replans from its estimate, at most 6 times, when no "
                        "waypoint was reached for 50 steps or, for custom systems, when it drifted off the path). "
                        "Writes summary.json, trace.json, plan.json, model.npz, plan.png and track.png to DIR. Exit "
                        "code 0 when the goal is reached, 1 when the run is stuck, hits the step limit or cannot "
                        "plan, 2 on bad input, 3 when the guard failed (status error: a bug, reported as such), 4 "
                        "when a measurement missed the box certified for it (status model_breach: the true system "
                        "left the model's bounds eps_x, eps_y, eps_u; the run stops there).")
    pt.add_argument("map", help="TOML map file (see maps/robot_maze.toml)")
    pt.add_argument("--out", default="runs/latest", metavar="DIR", help="output folder (default: runs/latest)")
    pt.add_argument("--seed", type=int, default=0, help="seed of the planner and the disturbances (default 0)")
    pt.add_argument("--disturbance", choices=list(MODES), default="uniform",
                    help="how noise, actuator disturbance and model error are drawn within their bounds: uniform "
                         "in the box, corners (each component at +-eps, the worst case for boxes), or "
                         "adversarial (each step the choice that pushes the true state toward the certified "
                         "box's corner nearest an obstacle)")
    pt.add_argument("--model", metavar="FILE", help=".npz network (arrays W0, b0, W1, b1, ..., optional eps_x), "
                    "a .pt/.pth file holding a torch.save'd torch.nn.Sequential of Linear and ReLU layers, or an "
                    ".onnx graph of Gemm / MatMul+Add / Relu, replacing the system's default one; its input/output "
                    "sizes are checked against the map")
    _add_loop_flags(pt, per_run=False)
    pt.add_argument("--trust-code", action="store_true",
                    help="allow the map's [model] dynamics = \"module:function\" to be imported and run (from the "
                         "map's folder by file path, else an installed module; never the current folder); without "
                         "it such a map is rejected and nothing is imported")
    pt.add_argument("--animate", action="store_true",
                    help="also write track.gif: the certified boxes appearing step by step, the true states and "
                         "the body (at most 200 frames)")
    pt.set_defaults(func=cmd_plan_and_track)


def _add_train(sub) -> None:
    tr = sub.add_parser("train", help="train the car's 8-4 ReLU network and bound its error eps_x",
                        description="Sample transitions of the kinematic car over X x U, train an 8-4 ReLU network "
                        "with PyTorch, and bound its error eps_x over all of X x U; writes an .npz model with eps_x.")
    tr.add_argument("system", choices=["car", "robot"], help="which system (only car has a learned model)")
    tr.add_argument("--out", required=True, metavar="FILE", help="where to write the .npz model")
    tr.add_argument("--samples", type=int, default=200_000, help="training samples (default 200000)")
    tr.add_argument("--epochs", type=int, default=300, help="training epochs (default 300)")
    tr.add_argument("--seed", type=int, default=0)
    tr.set_defaults(func=cmd_train)


def _add_fit(sub) -> None:
    from .learning.fit import DEFAULT_STEPS

    fi = sub.add_parser("fit", help="fit a ReLU network to transitions (x, u, x_next) and bound its eps_x",
                        description="Fit f~(x, u) ~ x_next to the arrays x (N, n_x), u (N, n_u), x_next (N, n_x) of "
                        "DATA.npz: an exact part (least squares affine in x, u and in any clipped output found in the "
                        "data, on pass-through and clip neurons) plus a ReLU residual trained with a minimax loss "
                        "(PyTorch, fixed seed), normalisation folded into the weights. eps_x: the k-th largest error "
                        "of a held-out fraction (k = 1 by default) bounds the (1 - alpha) quantile of a fresh "
                        "transition's error with confidence 1 - delta (transitions drawn i.i.d. like the data; not a "
                        "bound on the largest error), times a safety factor; with --truth, a rigorous bound over the "
                        "data's range instead. Writes an .npz model with eps_x, how it was obtained and the data's "
                        "range. Exit code 2 on bad data or options (nothing written).")
    fi.add_argument("data", metavar="DATA.npz", help=".npz file with arrays x, u, x_next (real numbers)")
    fi.add_argument("--hidden", default="16,16", help="hidden layer sizes of the residual (default 16,16)")
    fi.add_argument("--out", required=True, metavar="FILE.npz", help="where to write the .npz model")
    fi.add_argument("--val-frac", type=float, default=0.2, metavar="F",
                    help="held-out fraction that measures eps_x, never trained on (default 0.2; at least 20 "
                         "held-out and 50 training transitions)")
    fi.add_argument("--safety-factor", type=float, default=2.0, metavar="S",
                    help="eps_x = S x the quantile bound (default 2; a finite number >= 1)")
    fi.add_argument("--alpha", type=float, metavar="A",
                    help="the quantile level: bound the (1 - A) quantile by the k-th largest held-out error, the "
                         "largest k the held-out count allows (default: k = 1, the held-out maximum, and the "
                         "smallest A it supports, about ln(1/delta) / n_held_out)")
    fi.add_argument("--delta", type=float, default=0.01, metavar="D",
                    help="the bound holds with confidence 1 - D over the held-out draw (default 0.01)")
    fi.add_argument("--truth", metavar="MODULE:FUNCTION",
                    help="the true step f(x, u) -> x+ as numpy code (a module next to DATA or installed, or "
                         "path/file.py:function): eps_x becomes a rigorous bound over the data's range box "
                         "(interval arithmetic on cells; needs --trust-code)")
    fi.add_argument("--trust-code", action="store_true",
                    help="allow --truth's module to be imported and run")
    fi.add_argument("--steps", type=int, default=DEFAULT_STEPS, help=f"optimiser steps (default {DEFAULT_STEPS})")
    fi.add_argument("--seed", type=int, default=0, help="seed of the held-out split and the training (default 0)")
    fi.set_defaults(func=cmd_fit)


def _add_campaign(sub) -> None:
    from .systems.base import MODES

    ca = sub.add_parser("campaign", help="many closed-loop runs (map x seed x disturbance mode), resumable",
                        description="Run every MAP x seed x disturbance mode as an independent closed-loop run "
                        "(plan with that seed, then track), locally in a process pool or on a Dask cluster. "
                        "Each finished run is appended to DIR/runs.jsonl at once; rerunning the same command "
                        "skips finished runs. Writes DIR/campaign.json (aggregates) and DIR/campaign.png. Exit "
                        "code 0 when no run collided or left its certified box; 1 otherwise; 3 when a run's guard "
                        "failed (status error, named on stderr); 4 when a run stopped at a model breach (a "
                        "measurement missed the box certified for it); 2 on bad input.")
    ca.add_argument("maps", nargs="+", metavar="MAP", help="TOML map files")
    ca.add_argument("--seeds", type=int, default=3, metavar="N", help="seeds 0..N-1 per map and mode (default 3)")
    ca.add_argument("--disturbance", default=",".join(MODES), metavar="MODES",
                    help=f"comma-separated modes from {', '.join(MODES)} (default: all three)")
    ca.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="K",
                    help="local worker processes (default: one per CPU core; 1 runs in this process)")
    ca.add_argument("--scheduler", metavar="ADDRESS", help="run on the Dask cluster whose scheduler is at "
                    "ADDRESS (e.g. tcp://host:8786) instead of locally; needs the 'cluster' extra")
    ca.add_argument("--out", default="runs/campaign", metavar="DIR", help="output folder (default runs/campaign)")
    _add_loop_flags(ca, per_run=True)
    ca.add_argument("--trust-code", action="store_true",
                    help="allow the maps' [model] dynamics to be imported, here and in every worker (see "
                         "plan-and-track --trust-code)")
    ca.add_argument("--model", metavar="FILE", help="network file replacing every map's own (as for plan-and-track "
                    "--model: .npz, .pt/.pth or .onnx, checked against each map before any run); part of each "
                    "run's digest")
    ca.set_defaults(func=cmd_campaign)


def _add_invariant(sub) -> None:
    iv = sub.add_parser("invariant", help="compute the map's recurrent safe set C (for [guard] invariant)",
                        description="Grid X into cells and drop, until nothing changes, every cell from which no "
                        "control sequence of a small family (one grid control, then another) certifies boxes that "
                        "stay in X and off every obstacle and return into the remaining cells within --steps steps "
                        "(for every measurement within eps_y); then split the cells at C's boundary and repeat "
                        "(--levels).  Every cell of C is re-checked.  From every state of C a guard that follows the "
                        "witnesses and their certified tails always finds a certified control (README, 'Safe for "
                        "good').  Writes FILE (.npz) and a plot FILE.png; an existing FILE computed for the same "
                        "model, boxes, eps, obstacles and options is re-checked and reused.  Use it with the map key "
                        "[guard] invariant = \"FILE\" (relative to the map).  Warns when C is under half of X minus "
                        "the obstacles or misses the map's start.  At the default cells, a set that is empty or "
                        "misses the start is followed by a proven polytope around the net's equilibrium nearest the "
                        "start, written instead when it holds the start (--around-equilibrium).  Exit 2 on bad input "
                        "or a budget exceeded.")
    iv.add_argument("map", help="TOML map file")
    iv.add_argument("--out", required=True, metavar="FILE.npz", help="where to write the set (.npz)")
    iv.add_argument("--model", metavar="FILE", help="network file replacing the system's default one (as for "
                    "plan-and-track)")
    iv.add_argument("--trust-code", action="store_true",
                    help="accepted for symmetry with plan-and-track; never needed here: a map's [model] dynamics "
                         "(the true system) is not used by this command and is not imported")
    iv.add_argument("--cells", metavar="N[,N...]", help="base cells per state dimension, one number or one per "
                    "dimension (default: proportional to X's width over what one step can change in each "
                    "dimension, about 1,000 cells in 2-D, 20,000 in 4-D; when that set is under half of X minus "
                    "the obstacles or misses the start, it is computed once more with twice the cells in the "
                    "dimensions the obstacles end in, and the better set is kept)")
    iv.add_argument("--levels", type=int, metavar="L", help="times the cells at C's boundary are split in 2^n "
                    "(default with the default cells: 2 in 2-D, 1 in 3-D and 4-D, 0 above; with --cells: 0)")
    iv.add_argument("--steps", type=int, metavar="K", help="the state must return into C within K steps, safe in "
                    "between (1: a control-invariant set, which today's horizon-1 guard holds; default: 1 when that "
                    "set, on the base cells, is at least half of X minus the obstacles and holds the map's start, "
                    "else 10)")
    iv.add_argument("--controls", metavar="K[,K...]", help="grid controls per control dimension, U's corners "
                    "included (default 7 for one control dimension, 3 each for more)")
    iv.add_argument("--eps-y", metavar="A,B,...", help="the fixed measurement bound C is computed for, one per state "
                    "dimension, for maps whose sensor reports eps_y per step (the car); a step whose measured box "
                    "is wider breaks the theorem's assumption A2 (plan-and-track and campaign count those steps: "
                    "a2_broken_steps)")
    iv.add_argument("--hull", choices=("measured", "in-c"), default="measured", help="what a cell's witness chain "
                    "starts from: measured (default) every measured box meeting the cell; in-c only their part "
                    "inside C (the guard's box cut by a prior in C): a somewhat larger set, whose guarantee also "
                    "needs the run's first measured box to lie in C")
    iv.add_argument("--max-cells", type=int, default=2_000_000, metavar="N", help="refuse, before computing, more "
                    "cells than this (default 2,000,000)")
    iv.add_argument("--time-limit", type=float, default=600.0, metavar="S", help="seconds of witness search "
                    "(default 600); past them a cell that needs a new witness leaves C, so the set stays sound but "
                    "may be smaller (the summary says how many cells were cut)")
    iv.add_argument("--around-equilibrium", action="store_true", help="instead of cells: a polytope P around the "
                    "net's equilibrium nearest the map's start, kept by a linear feedback on the measured centre and "
                    "proven by one MILP per face on the certificate's own interval image (for unstable systems whose "
                    "cells erode, such as the cart-pole; P must miss the obstacles and hold the start).  The "
                    "defaults try it by themselves when the cells' set is empty or misses the start.  Writes FILE.npz "
                    "and a plot, for [guard] invariant like a cell set; exit 1 when no design is proven")
    iv.set_defaults(func=cmd_invariant)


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

    _add_plan_and_track(sub)
    _add_train(sub)
    _add_fit(sub)
    _add_campaign(sub)
    _add_invariant(sub)
    for sp in sub.choices.values():   # global flags also after the command (rrtguard campaign ... --quiet)
        sp.add_argument("--quiet", action="store_true", default=argparse.SUPPRESS, help="no progress bars")
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    for name in ("max_steps", "samples", "epochs", "steps", "max_cells"):
        if getattr(args, name, 1) is not None and getattr(args, name, 1) < 1:
            print(f"rrtguard: error: --{name.replace('_', '-')} must be >= 1", file=sys.stderr)
            return EXIT_BAD_INPUT
    from .fit_range import ModelRangeWarning

    try:
        with warnings.catch_warnings():   # _checked prints it as one line of ours, once per map
            warnings.simplefilter("ignore", ModelRangeWarning)
            return args.func(args)
    except InputError as exc:
        print(f"rrtguard: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("rrtguard: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
