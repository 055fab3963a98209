"""The safety campaign: many independent closed-loop runs (map x seed x disturbance mode), resumable.

Each run plans with its seed (the reachability-guided RRT of the paper's section 4) and tracks the plan
with the MILP guard of eq. (mip), counting collisions and escapes from the certified box from the true
states.  Runs are top-level picklable calls of ``run_one(RunSpec)`` executed in this process, in a process
pool, or on a Dask cluster (``dask.distributed``, the optional extra ``cluster``).

Results are appended to ``DIR/runs.jsonl`` as each run finishes, one JSON line per run written with a
single ``os.write`` + fsync, so a crash leaves at most one torn last line; the reader skips it and the
writer cuts it off before appending.  A rerun skips the finished runs: a record counts for the run (map, seed,
disturbance) only when it carries that run's *digest* (``run_digest``: the map file, the network and eps the run
uses, its invariant file and dynamics code, and the campaign's options), so a record made for an edited map,
another model or other options is set aside and the run made again, and said so; a record that fails its checks
(``runrecord.record_problem``: a missing status, a count that is text or negative) is set aside and rerun, one
line naming the file and line.  Nothing in runs.jsonl is ever rewritten.  ``DIR/campaign.json`` aggregates,
``DIR/campaign.png`` plots the clearance and guard-time distributions, both replaced atomically; a lock
(``files.FolderLock``) keeps a second campaign out of the folder while one runs.  At most ``MAX_RUNS`` runs.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import socket
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from itertools import islice
from pathlib import Path

import numpy as np

__all__ = ["MODES", "MAX_RUNS", "RunSpec", "run_one", "RunLog", "aggregate", "run_campaign", "make_specs",
           "plot_campaign", "run_digest", "CampaignInputError", "RECORD_VERSION"]

from .files import FolderBusy, FolderLock, atomic_savefig, atomic_write, remove_stale_tmp
from .runrecord import empty_record, json_ready, plan_fields, record_problem, track_fields, upgrade, value_stats
from .systems.base import MODES

#: the most runs (maps x seeds x modes) one campaign takes: every record stays in memory for the aggregate (a
#: record holds each guard time: ~10-25 kB for runs of 500-3,000 steps, so 10^5 runs take 1-2.5 GB); a bigger study
#: is several campaigns in several folders.  ``--seeds 10**9`` used to build 3*10^9 specs (59 s, 2.9 GB, MemoryError).
MAX_RUNS = 100_000
#: part of every digest: bump when a record's fields change meaning, so older records are rerun, not misread
RECORD_VERSION = 2


class CampaignInputError(ValueError):
    """The campaign cannot start with this input (a results file that is not a file, too many runs, a busy folder):
    the command line's exit code 2."""


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run.  ``map`` is the map path as given (normalised) and part of the key; ``path`` is
    where a worker reads it (absolute, so a worker with another working folder finds it)."""

    map: str
    seed: int
    mode: str
    max_steps: int = 3000
    plan_time: float | None = None    # None: the map's / the system's planner time limit
    retries: int = 3
    horizon: int | None = None        # None: the map's [guard] horizon, else 1
    path: str = ""
    trust_code: bool = False          # the caller's decision that the map's [model] dynamics may be imported
    digest: str = ""                  # the run's digest as the campaign computed it ("": run_one computes it)
    deadline: float | str | None = None   # seconds per guard step, "off", or None: the map's [guard] deadline
    model: str = ""                   # a model file replacing the map's network (absolute; "": the map's own)

    @property
    def file(self) -> str:
        return self.path or self.map

    @property
    def key(self) -> tuple[str, int, str]:
        return (self.map, self.seed, self.mode)

    @property
    def options(self) -> dict:
        """The campaign's options that change a run's result (part of its digest)."""
        opts = {"max_steps": self.max_steps, "plan_time": self.plan_time, "retries": self.retries,
                "horizon": self.horizon}
        if self.deadline is not None:   # only when given: the digests of runs made before the option stay valid
            opts["deadline"] = self.deadline
        if self.model:                  # (the weights are in the digest anyway; this names the file)
            opts["model"] = self.model
        return opts


def record_key(rec: dict) -> tuple[str, int, str]:
    """The run a record is of: (map, seed, disturbance)."""
    return (rec["map"], rec["seed"], rec["disturbance"])


def count_runs(maps, seeds, modes) -> int:
    """How many runs ``make_specs`` would make (each map x seed x mode once) without building them; ``seeds`` a
    range or a collection."""
    n_seeds = len(seeds) if isinstance(seeds, range) else len(set(seeds))
    return len({os.path.normpath(str(m)) for m in maps}) * n_seeds * len(set(modes))


def too_many_runs(n: int) -> str:
    """The message for a campaign of ``n`` > ``MAX_RUNS`` runs."""
    return (f"{n:,} runs are more than a campaign takes (at most {MAX_RUNS:,}: every record is kept in "
            f"memory to aggregate); run fewer seeds, maps or modes per campaign folder")


def make_specs(maps: Iterable, seeds: Iterable[int], modes: Iterable[str], max_steps: int = 3000,
               plan_time: float | None = None, horizon: int | None = None,
               trust_code: bool = False, deadline: float | str | None = None, model=None) -> list[RunSpec]:
    """Every map x seed x mode, in that order, each key once; unknown modes are a ValueError, more than
    ``MAX_RUNS`` runs a ``CampaignInputError`` (found before any is built)."""
    modes, maps = list(modes), list(maps)
    for m in modes:
        if m not in MODES:
            raise ValueError(f"--disturbance: unknown mode {m!r} (choose from {', '.join(MODES)})")
    if not isinstance(seeds, (range, list, tuple, set)):
        seeds = list(islice(seeds, MAX_RUNS + 1))
    n = count_runs(maps, seeds, modes)
    if n > MAX_RUNS:
        raise CampaignInputError(too_many_runs(n))
    specs, model = {}, "" if model is None else os.path.abspath(str(model))
    for mp in maps:
        key, path = os.path.normpath(str(mp)), os.path.abspath(str(mp))
        for s in seeds:
            for m in modes:
                spec = RunSpec(key, int(s), m, int(max_steps), None if plan_time is None else float(plan_time),
                               path=path, horizon=horizon, trust_code=bool(trust_code), deadline=deadline,
                               model=model)
                specs.setdefault(spec.key, spec)
    return list(specs.values())


# -- one run ------------------------------------------------------------------------------
# Per-process caches: every mode of a (map, seed) shares the scenario, the setup and the plan (the
# planner is seeded, so the plan is the one a fresh process would make).  A lock keeps Dask's
# threads from building the same entry twice.
_CACHE: dict = {}
_LOCK = threading.Lock()


def _cached(key, build):
    with _LOCK:
        if key in _CACHE:
            return _CACHE[key], True
    val = build()
    with _LOCK:
        if len(_CACHE) > 32:
            _CACHE.clear()
        _CACHE.setdefault(key, val)
    return val, False


def _module_file(platform) -> str | None:
    """The source file of a trusted map's dynamics function, when it has one (its module is loaded by file path
    under a private name, not registered in sys.modules: the function's globals know the file)."""
    f = getattr(platform.truth, "f", None)
    name = getattr(getattr(f, "__code__", None), "co_filename", None) or getattr(f, "__globals__", {}).get("__file__")
    return name if name and os.path.isfile(name) else None


def _read_files(platform) -> tuple:
    """(path, mtime) of each file the platform read besides its map: the model file, the invariant set, the
    dynamics module (a cached platform is rebuilt when one of them changed)."""
    sc = platform.scenario
    out = []
    for p in ((sc.model or {}).get("file"), sc.guard.get("invariant"), _module_file(platform)):
        if p:
            try:
                out.append((str(p), os.stat(p).st_mtime_ns))
            except OSError:
                out.append((str(p), None))
    return tuple(out)


def _platform_for(map_path: str, trust_code: bool = False, horizon: int | None = None,
                  deadline: float | str | None = None, model: str = ""):
    """The map's platform (cached per process while the map and the files it names are unchanged), with the
    campaign's horizon and deadline (None: the map's): the one horizon its guard and its loop use; ``model``: a
    model file replacing the map's network (``io.load_replacement``), "" for the map's own."""
    from .io import load_replacement
    from .systems import load_scenario, make_platform, with_deadline

    stamp = os.stat(model).st_mtime_ns if model else None
    key = ("platform", map_path, os.stat(map_path).st_mtime_ns, trust_code, horizon, deadline, model, stamp)
    with _LOCK:
        hit = _CACHE.get(key)
    if hit is not None and _read_files(hit[0]) == hit[1]:
        return hit[0]
    sc = with_deadline(load_scenario(map_path, trust_code=trust_code), deadline)
    net, eps_x = load_replacement(model, sc.state_box, sc.control_box.dim) if model else (None, None)
    platform = make_platform(sc, net, eps_x, horizon=horizon)
    with _LOCK:
        if len(_CACHE) > 32:
            _CACHE.clear()
        _CACHE[key] = (platform, _read_files(platform))
    return platform


def run_digest(platform, spec: RunSpec) -> str:
    """The digest a run's record carries: sha256 of what decides the run's result -- the map file's bytes, the
    network's weights and the eps_x / eps_u it is guarded with (from the map or the model file), the horizon
    used, the [guard] invariant file's bytes, the source of a trusted map's dynamics module, the campaign's
    options (``RunSpec.options``) and ``RECORD_VERSION``.  Not a signature: whoever can write runs.jsonl can also
    compute it; it keeps a resumed campaign from counting results of another map, model or option."""
    h = hashlib.sha256()

    def add(tag: str, data: bytes) -> None:
        h.update(f"{tag}:{len(data)}:".encode() + data)

    def file_bytes(path) -> bytes:
        try:
            return Path(path).read_bytes()
        except OSError as exc:
            return f"unreadable: {exc.strerror}".encode()

    add("record", str(RECORD_VERSION).encode())
    add("map", file_bytes(spec.file))
    for i, (W, b) in enumerate(platform.model.layers):
        add(f"W{i}", str(W.shape).encode() + np.ascontiguousarray(W, "<f8").tobytes())
        add(f"b{i}", np.ascontiguousarray(b, "<f8").tobytes())
    for name in ("eps_x", "eps_u"):
        v = getattr(platform, name, None)
        add(name, b"none" if v is None else np.ascontiguousarray(v, "<f8").tobytes())
    add("horizon", str(getattr(platform, "horizon", None)).encode())
    inv = platform.scenario.guard.get("invariant")
    add("invariant", b"none" if inv is None else file_bytes(inv))
    f, src = getattr(platform.truth, "f", None), _module_file(platform)
    add("dynamics", b"none" if f is None else f"{getattr(f, '__qualname__', f)}".encode() +
        (file_bytes(src) if src else b""))
    add("options", json.dumps(spec.options, sort_keys=True).encode())
    return h.hexdigest()[:32]


def _digest_for(spec: RunSpec) -> str:
    """``run_digest`` of the spec's map with this process's platform; a map whose platform cannot be built gets a
    digest of its bytes and options (its runs are errors, recorded under it)."""
    try:
        platform = _platform_for(spec.file, spec.trust_code, spec.horizon, spec.deadline, spec.model)
    except Exception as exc:  # noqa: BLE001 -- the run itself reports the failure
        h = hashlib.sha256(f"unbuildable:{RECORD_VERSION}:{type(exc).__name__}:".encode())
        try:
            h.update(Path(spec.file).read_bytes())
        except OSError:
            pass
        h.update(json.dumps(spec.options, sort_keys=True).encode())
        return h.hexdigest()[:32]
    return run_digest(platform, spec)


def _record(spec: RunSpec, **fields) -> dict:
    """A run's record with its key, settings and digest (``runrecord.empty_record``)."""
    return empty_record(map=spec.map, seed=spec.seed, disturbance=spec.mode, max_steps=spec.max_steps,
                        horizon=spec.horizon, digest=spec.digest, guard_ms_samples=[], plan_cached=False, wall_s=0.0,
                        worker=f"{socket.gethostname()}:{os.getpid()}") | fields


def run_one(spec: RunSpec) -> dict:
    """Plan with ``spec.seed``, track with ``spec.mode``; return the run's record (never raises for a run's
    own failure: a planner failure is status ``no_plan``, anything else raised -- SystemExit from a user's
    function included, only KeyboardInterrupt passes -- status ``error``).  The record carries
    ``spec.digest``; when the map, model or code this worker loads has another digest (edited while the
    campaign ran) the run is not made: status ``error`` under the campaign's digest, so a resume reruns it."""
    t_wall = time.perf_counter()
    rec = _record(spec)
    try:
        from .run import plan_once, track_plan

        platform = _platform_for(spec.file, spec.trust_code, spec.horizon, spec.deadline, spec.model)
        rec["horizon"] = platform.horizon
        rec["deadline_s"] = platform.deadline
        digest = run_digest(platform, spec)
        if not spec.digest:
            rec["digest"] = digest
        elif digest != spec.digest:
            rec["message"] = (f"the map, its model or code changed while the campaign ran (digest {digest}, the "
                              f"campaign's {spec.digest}): not run; rerun the campaign")
            return rec
        plan, cached = _cached(("plan", digest, spec.seed, spec.plan_time),
                               lambda: plan_once(platform, spec.seed, spec.plan_time))
        rec["plan_s"], rec["plan_cached"] = plan.seconds, cached
        if plan.result is None:
            rec["status"], rec["message"] = "no_plan", f"planning failed: {plan.error}"
            return rec
        rec.update(plan_fields(plan.result, plan.seconds))
        tr = track_plan(platform, plan, seed=spec.seed, mode=spec.mode, max_steps=spec.max_steps,
                        retries=spec.retries, plan_time=spec.plan_time)
        rec.update(track_fields(platform, tr), guard_ms_samples=[round(float(g), 3) for g in tr.guard_ms])
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # a bug or a user's SystemExit, not the run's property: recorded, the campaign goes on
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        rec["status"], rec["message"] = "error", f"{type(exc).__name__}: {exc}{where}"
    finally:
        rec["wall_s"] = time.perf_counter() - t_wall
    return rec


# -- the results file ---------------------------------------------------------------------
class RunLog:
    """``runs.jsonl``: one JSON record per finished run; appends are single writes, fsynced; never rewritten."""

    def __init__(self, path):
        self.path = Path(path)

    def check_file(self) -> None:
        """A ``CampaignInputError`` unless the results file is missing or a regular file this process can read
        and append to (a folder, a FIFO or a device would fail or block later)."""
        p = self.path
        if not p.exists() and not p.is_symlink():
            return
        if p.is_dir():
            raise CampaignInputError(f"{p}: is a folder, not the campaign's results file (move it away)")
        if not p.is_file():
            raise CampaignInputError(f"{p}: is not a regular file (a FIFO, device or broken link), so it cannot "
                                     f"be the campaign's results file (move it away)")
        if not os.access(p, os.R_OK | os.W_OK):
            raise CampaignInputError(f"{p}: cannot be read and appended to (permissions)")

    def read_all(self) -> tuple[list[dict], list[str]]:
        """(the good records, in file order, with old key names upgraded; one line per bad one: ``FILE line N:
        what is wrong``).  A torn last line (no newline: a crash mid-write) is neither.  ``CampaignInputError``
        when the file is not a regular file."""
        self.check_file()
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return [], []
        except OSError as exc:
            raise CampaignInputError(f"{self.path}: cannot be read ({exc.strerror or exc})") from None
        complete = data.split(b"\n")[:-1]   # the piece after the last newline is empty or torn
        out, problems = [], []
        for i, line in enumerate(complete, 1):
            if not line.strip():
                continue
            try:
                rec = upgrade(json.loads(line))
            except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
                problems.append(f"{self.path} line {i}: not a JSON record ({type(exc).__name__})")
                continue
            why = record_problem(rec)
            if why is not None:
                problems.append(f"{self.path} line {i}: {why}")
                continue
            out.append(rec)
        return out, problems

    def read(self) -> list[dict]:
        """The good records (``read_all``)."""
        return self.read_all()[0]

    def repair(self) -> int:
        """Cut a torn last line (from a crash mid-write) so the next append starts on a fresh line; returns
        the number of bytes removed."""
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return 0
        if not data or data.endswith(b"\n"):
            return 0
        keep = data.rfind(b"\n") + 1
        with open(self.path, "r+b") as f:
            f.truncate(keep)
            f.flush()
            os.fsync(f.fileno())
        return len(data) - keep

    def append(self, rec: dict) -> None:
        line = (json.dumps(json_ready(rec), allow_nan=False, separators=(",", ":")) + "\n").encode()
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            n = os.write(fd, line)
            if n != len(line):  # never seen on a local file system; the reader would skip the torn line
                raise OSError(f"{self.path}: short write ({n} of {len(line)} bytes)")
            os.fsync(fd)
        finally:
            os.close(fd)


def latest_by_key(records: Iterable[dict]) -> dict:
    """The last record of each (map, seed, disturbance)."""
    return {record_key(r): r for r in records}


# -- aggregation --------------------------------------------------------------------------
def _stats(records: list[dict]) -> dict:
    """A group's figures under the records' own key names: sums of the counts, the smallest clearance, a count
    per status under the status's name, and as ``{median, p90, p99, p99.9, max, n}`` (``runrecord.value_stats``)
    ``guard_ms`` over every guard call and ``plan_s`` over the runs (a run that reused its seed's plan counts that
    plan's time), ``plans`` the number of (map, seed) pairs planned (``plan_s``'s n counts runs, each mode of a
    seed being one); ``tracking_error`` the mean of the runs' means and the largest maximum, ``guard_binaries`` the
    median and max of the runs' medians."""
    g = (np.concatenate([np.asarray(r.get("guard_ms_samples") or [], float) for r in records]) if records
         else np.zeros(0))
    clear = [r["min_clearance"] for r in records if r.get("min_clearance") is not None]
    status = [r["status"] for r in records]
    te = [r["tracking_error"] for r in records if (r.get("tracking_error") or {}).get("mean") is not None]
    bins = [(r.get("guard_binaries") or {}).get("median") for r in records]
    bins = [b for b in bins if b is not None]
    plan_s = [r["plan_s"] for r in records if r.get("plan_s")]   # 0: not planned (an error before planning)
    plans = {(r["map"], r["seed"]) for r in records if r.get("plan_s")}   # every mode of a seed plans the same
    reached_steps = [r["steps"] for r in records if r["status"] == "reached"]
    return {
        "runs": len(records),
        "reach_rate": status.count("reached") / len(records) if records else None,
        "median_steps_to_goal": float(np.median(reached_steps)) if reached_steps else None,
        "steps": int(sum(r["steps"] for r in records)),
        **{st: status.count(st) for st in ("reached", "stuck", "step_limit", "no_plan", "model_breach", "error")},
        "collisions": int(sum(r["collisions"] for r in records)),
        "box_escapes": int(sum(r["box_escapes"] for r in records)),
        "infeasible_steps": int(sum(r["infeasible_steps"] for r in records)),
        # every per-run count of the record, summed (older records lack the newer ones: 0)
        **{k: int(sum(r.get(k, 0) for r in records)) for k in _SUMMED},
        "min_clearance": min(clear) if clear else None,
        "tracking_error": {"mean": float(np.mean([t["mean"] for t in te])) if te else None,
                           "max": float(np.max([t["max"] for t in te])) if te else None},
        "guard_binaries": value_stats(bins, ("median", "max")),
        "guard_ms": value_stats(g),
        "plan_s": value_stats(plan_s, ("median", "p90", "max")),
        "plans": len(plans),
        "wall_s": float(sum(r.get("wall_s", 0.0) for r in records)),
    }


_SUMMED = ("fallback_steps", "short_steps", "witness_steps", "deadline_steps", "model_breaches", "a2_broken_steps",
           "replans")


def aggregate(records: list[dict]) -> dict:
    """Totals (``_stats``), per map, per disturbance and per (map, disturbance); the cause of every run that did not
    reach the goal."""
    out = _stats(records)
    out["by_map"] = {m: _stats([r for r in records if r["map"] == m]) for m in sorted({r["map"] for r in records})}
    out["by_disturbance"] = {m: _stats([r for r in records if r["disturbance"] == m]) for m in MODES
                             if any(r["disturbance"] == m for r in records)}
    out["by_map_disturbance"] = {f"{mp} {md}": _stats([r for r in records if r["map"] == mp and r["disturbance"] == md])
                                 for mp in sorted({r["map"] for r in records}) for md in MODES
                                 if any(r["map"] == mp and r["disturbance"] == md for r in records)}
    out["not_reached"] = [{k: r.get(k, "") for k in ("map", "seed", "disturbance", "status", "steps", "message")}
                          for r in records if r["status"] != "reached"]
    return out


def plot_campaign(records: list[dict], path) -> None:
    """Histograms of per-run minimum clearance (per mode) and of guard solve times (per map); atomic write."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    allc = [r["min_clearance"] for r in records if r.get("min_clearance") is not None]
    cbins = np.linspace(min(0.0, min(allc)), max(allc) * 1.01 + 1e-9, 30) if allc else 10
    for m in MODES:
        c = [r["min_clearance"] for r in records if r["disturbance"] == m and r.get("min_clearance") is not None]
        if c:
            a1.hist(c, bins=cbins, alpha=0.55, label=f"{m} ({len(c)} runs, min {min(c):.2g})")
    a1.axvline(0.0, color="k", lw=1)
    a1.set_xlabel("min clearance to an obstacle per run (robot: its point, car: its body)")
    a1.set_ylabel("runs")
    if a1.get_legend_handles_labels()[0]:   # no run with a finite clearance (no obstacles, all errors): no legend
        a1.legend(fontsize=8)
    maps = sorted({r["map"] for r in records})
    for mp in maps:
        g = np.concatenate([np.asarray(r.get("guard_ms_samples") or [], float) for r in records if r["map"] == mp])
        g = g[g > 0]
        if g.size:
            a2.hist(g, bins=np.geomspace(max(g.min(), 1e-3), g.max() * 1.01 + 1e-9, 40), alpha=0.55,
                    label=f"{Path(mp).stem} (median {np.median(g):.1f} ms, p99 {np.percentile(g, 99):.1f} ms)")
    a2.set_xscale("log")
    a2.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    a2.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    a2.xaxis.set_minor_formatter(NullFormatter())
    a2.set_xlabel("guard solve time per call [ms]")
    a2.set_ylabel("calls")
    if a2.get_legend_handles_labels()[0]:
        a2.legend(fontsize=8)
    fig.suptitle(f"campaign: {len(records)} runs, {sum(r['steps'] for r in records)} steps, "
                 f"{sum(r['collisions'] for r in records)} collisions, "
                 f"{sum(r['box_escapes'] for r in records)} box escapes")
    fig.tight_layout()
    try:
        atomic_savefig(fig, path, dpi=110)
    finally:
        plt.close(fig)


# -- executors ----------------------------------------------------------------------------
def _worker_init() -> None:
    # one BLAS/OpenMP thread per worker process: the workers are the parallelism
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[v] = "1"
    # a model fitted on less than a map's X x U: the campaign's own process said so when it built the map's
    # platform for its digest; not again from every worker
    from .fit_range import ModelRangeWarning

    warnings.filterwarnings("ignore", category=ModelRangeWarning)


def _serial(todo: list[RunSpec]) -> Iterator[dict]:
    for s in todo:
        yield run_one(s)


def _pool(todo: list[RunSpec], workers: int) -> Iterator[dict]:
    """One single-process executor per worker, fed one run at a time with (map, seed) affinity: the modes of
    a seed go to the worker that already holds its plan in its cache (planning is a large share of a run)."""
    import multiprocessing as mp
    from collections import OrderedDict, deque
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    groups: OrderedDict = OrderedDict()
    for s in todo:
        groups.setdefault((s.map, s.seed), deque()).append(s)
    owner: dict = {}

    def next_for(i: int) -> RunSpec | None:
        for rule in ("own", "free", "steal"):
            for g, q in groups.items():
                if q and (rule == "steal" or owner.get(g) == (i if rule == "own" else None)):
                    owner.setdefault(g, i)
                    return q.popleft()
        return None

    # spawn, not fork: the parent may hold threads (tqdm, torch) that a fork would copy mid-lock
    ctx = mp.get_context("spawn")

    def new_executor():
        return ProcessPoolExecutor(max_workers=1, mp_context=ctx, initializer=_worker_init)

    exs = [new_executor() for _ in range(min(workers, len(todo)))]
    pending = {}   # future -> (worker slot, its run)
    finished = False
    try:
        for i, ex in enumerate(exs):
            s = next_for(i)
            if s is not None:
                pending[ex.submit(run_one, s)] = (i, s)
        while pending:
            done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for f in done:
                i, spec = pending.pop(f)
                try:
                    rec = f.result()
                except BrokenProcessPool:
                    # the worker process died inside the run (os._exit in a user's function, a segfault, the
                    # OOM killer): that run's error; a fresh worker takes the slot and the campaign goes on
                    rec = _record(spec, message="the worker process died during the run (BrokenProcessPool: "
                                  "os._exit, a crash or the OOM killer in this run)")
                    exs[i].shutdown(wait=False, cancel_futures=True)
                    exs[i] = new_executor()
                s = next_for(i)
                if s is not None:
                    pending[exs[i].submit(run_one, s)] = (i, s)
                yield rec
        finished = True
    finally:
        for ex in exs:
            if not finished:   # interrupted: stop the runs in flight now (they are not recorded, so rerun later)
                for proc in list(getattr(ex, "_processes", {}).values()):
                    proc.terminate()
            ex.shutdown(wait=True, cancel_futures=True)


def _dask(todo: list[RunSpec], scheduler: str | None, client) -> Iterator[dict]:
    from dask.distributed import Client, as_completed

    own = client is None
    if own:
        client = Client(scheduler, timeout="10s")
    try:
        # (map, seed) affinity as in _pool: the modes of a seed prefer the worker that planned it; idle
        # workers may still take them (allow_other_workers)
        names = sorted(client.scheduler_info().get("workers", {}))
        groups = {g: i for i, g in enumerate(dict.fromkeys((s.map, s.seed) for s in todo))}
        tag = os.urandom(4).hex()
        futs = []
        for s in todo:
            hint = ({"workers": [names[groups[(s.map, s.seed)] % len(names)]], "allow_other_workers": True}
                    if names else {})
            futs.append(client.submit(run_one, s, pure=False, key=f"rrtguard-run-{Path(s.map).stem}-{s.seed}-"
                                      f"{s.mode}-{tag}", **hint))
        spec_of = {f.key: s for f, s in zip(futs, todo)}
        try:
            for f in as_completed(futs):
                try:
                    rec = f.result()
                except Exception as exc:  # the run's worker died (Dask's KilledWorker) or the task was lost
                    rec = _record(spec_of[f.key], message=f"the run's Dask task failed: {type(exc).__name__}: {exc}")
                yield rec
        finally:
            client.cancel([f for f in futs if not f.done()])
    finally:
        if own:
            client.close()


def _set_aside(records: list[dict], want: dict) -> tuple[dict, int]:
    """(the last record of each wanted run whose digest is the run's, the number of wanted runs that have
    records only under another digest or none: made for another map, model, code or options)."""
    done, other = {}, set()
    for r in records:
        k = record_key(r)
        if k not in want:
            continue   # a run of another campaign in this folder (other seeds, maps, modes): not ours to judge
        if r.get("digest") == want[k]:
            done[k] = r
        else:
            other.add(k)
    return done, len(other - done.keys())


def _notes(log: RunLog, problems: list[str], stale: int, note: Callable[[str], None] | None, show: int = 5) -> None:
    if note is None:
        return
    for p in problems[:show]:
        note(f"{p}; set aside, that run is made again")
    if len(problems) > show:
        note(f"{log.path}: {len(problems) - show} more bad lines set aside (not listed)")
    if stale:
        note(f"{log.path}: {stale} run(s) have records made for another version of the map, its model or code, or "
             f"other options (their digest differs): set aside (kept in the file), those runs are made again")


def run_campaign(maps, seeds, modes, out, *, workers: int = 1, scheduler: str | None = None, client=None,
                 max_steps: int = 3000, plan_time: float | None = None, horizon: int | None = None,
                 deadline: float | str | None = None, progress: bool = True, trust_code: bool = False,
                 on_record: Callable[[dict], None] | None = None,
                 note: Callable[[str], None] | None = None, model=None) -> dict:
    """Run every map x seed x mode without a valid record of its digest in ``out/runs.jsonl``; write
    campaign.json and campaign.png.

    ``workers`` = 1 runs in this process, more uses a spawn process pool; ``scheduler`` (an address) or
    ``client`` (a ``dask.distributed.Client``) runs on Dask instead.  ``trust_code``: the maps' ``[model]
    dynamics`` may be imported (passed to every worker in its ``RunSpec``; without it such a map's runs are
    errors).  ``note(text)`` is told, one line each, about records set aside (bad lines, other digests).
    ``model``: a model file replacing every map's network (as plan-and-track's ``--model``; None: the maps' own).
    Returns the aggregate (also in campaign.json) with ``executed`` (runs done now), ``skipped`` (already
    finished) and ``set_aside`` ({bad, stale}) added.  ``CampaignInputError`` when another campaign holds the
    folder, the results file is not a file, or there are more than ``MAX_RUNS`` runs.
    """
    specs = make_specs(maps, seeds, modes, max_steps, plan_time, horizon, trust_code, deadline, model)
    out = Path(out)
    log = RunLog(out / "runs.jsonl")
    log.check_file()
    out.mkdir(parents=True, exist_ok=True)
    lock = FolderLock(out)
    try:
        lock.acquire()
    except FolderBusy as exc:
        raise CampaignInputError(str(exc)) from None
    try:
        return _run_locked(specs, out, log, workers, scheduler, client, progress, on_record, note,
                           dict(max_steps=max_steps, plan_time=plan_time, horizon=horizon, deadline=deadline,
                                **({"model": str(model)} if model is not None else {})))
    finally:
        lock.release()


def _run_locked(specs, out, log, workers, scheduler, client, progress, on_record, note, arguments) -> dict:
    remove_stale_tmp(out, ("campaign.json", "campaign.png"))   # left by a writer killed mid-write
    digests = {}
    for s in specs:
        if s.file not in digests:
            digests[s.file] = _digest_for(s)
    specs = [dataclasses.replace(s, digest=digests[s.file]) for s in specs]
    records, problems = log.read_all()
    done, stale = _set_aside(records, {s.key: s.digest for s in specs})
    _notes(log, problems, stale, note)
    log.repair()
    todo = [s for s in specs if s.key not in done]
    from tqdm import tqdm

    bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc="campaign", unit="run",
               disable=not progress, leave=False)
    bad = 0
    t0 = time.perf_counter()
    if not todo:
        runs = iter(())
    elif client is not None or scheduler is not None:
        runs = _dask(todo, scheduler, client)
    elif workers > 1:
        runs = _pool(todo, workers)
    else:
        runs = _serial(todo)
    try:
        for rec in runs:
            log.append(rec)
            done[record_key(rec)] = rec
            bad += rec["collisions"] + rec["box_escapes"] + (rec["status"] == "error")
            bar.update(1)
            bar.set_postfix(steps=rec["steps"], unsafe=bad)
            if on_record is not None:
                on_record(rec)
    finally:
        bar.close()
        if hasattr(runs, "close"):
            runs.close()
    elapsed = time.perf_counter() - t0
    records = [done[s.key] for s in specs]
    summary = aggregate(records)
    summary.update(executed=len(todo), skipped=len(specs) - len(todo), elapsed_s=elapsed,
                   set_aside={"bad": len(problems), "stale": stale},
                   runs_per_minute=(60.0 * len(todo) / elapsed) if todo and elapsed > 0 else None,
                   executor=("dask" if (client is not None or scheduler is not None) else
                             f"process pool x{workers}" if workers > 1 else "in-process"),
                   arguments={"maps": sorted({s.map for s in specs}), "seeds": sorted({s.seed for s in specs}),
                              "modes": list(dict.fromkeys(s.mode for s in specs)), **arguments,
                              "digests": {s.map: s.digest for s in specs}})
    atomic_write(out / "campaign.json", json.dumps(json_ready(summary), indent=1, allow_nan=False) + "\n")
    plot_campaign(records, out / "campaign.png")
    return summary
