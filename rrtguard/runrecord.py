"""The record of one closed-loop run, built in one place for ``plan-and-track``'s summary.json and for each
line of a campaign's runs.jsonl (both used to assemble it themselves).

A record is plain JSON: every number finite or ``None`` (``min_clearance`` of a map without obstacles is
``None``, never ``inf``, which JSON cannot hold; ``json_ready`` makes any value so before it is written),
statistics as ``{median, p90, p99, p99.9, max, n}``.  One key name per fact in both files (issue 25):
``reached_goal`` (never ``reached``), ``disturbance`` (never ``mode``); ``upgrade`` reads records written under
the old names.  ``record_problem`` says what is wrong with a record read back from a file (a campaign's resume
trusts no line it did not check).  Also here: the adversary a disturbance mode needs, so the two callers build
it alike.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["empty_record", "plan_fields", "track_fields", "make_adversary", "finite_or_none", "value_stats",
           "json_ready", "upgrade", "record_problem", "LEGACY_NAMES", "STAT_KEYS"]

#: the statistics of a list of times: ``value_stats``'s default keys
STAT_KEYS = ("median", "p90", "p99", "p99.9", "max")
#: old key -> its one name now (records written before issue 25)
LEGACY_NAMES = {"reached": "reached_goal", "mode": "disturbance"}


def finite_or_none(v) -> float | None:
    """``v`` as a float, or None when it is missing or not finite (JSON has no inf or nan)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def value_stats(values, keys=STAT_KEYS) -> dict | None:
    """``{key: statistic}`` of ``values`` (and ``n``), rounded to 4 decimals; None when there are none.  Keys:
    ``median``, ``max``, ``pQ`` the Q-th percentile (``p90``, ``p99``, ``p99.9``; numpy's linear interpolation)."""
    if len(values) == 0:
        return None
    v = np.asarray(values, dtype=float)

    def stat(k):
        if k == "median":
            return np.median(v)
        if k == "max":
            return np.max(v)
        return np.percentile(v, float(k[1:]))

    return {k: round(float(stat(k)), 4) for k in keys} | {"n": int(v.size)}


def empty_record(**fields) -> dict:
    """A run's record before (or without) tracking: status ``error`` until a caller says otherwise."""
    base = {"status": "error", "reached_goal": False, "message": "", "steps": 0, "collisions": 0, "box_escapes": 0,
            "infeasible_steps": 0, "fallback_steps": 0, "short_steps": 0, "witness_steps": 0, "deadline_steps": 0,
            "model_breaches": 0, "a2_broken_steps": 0, "replans": 0, "min_clearance": None,
            "guard_ms": None,
            "guard_binaries": None, "tracking_error": {"mean": None, "max": None}, "plan_s": 0.0,
            "path_waypoints": 0}
    return base | fields


def plan_fields(result, plan_s: float) -> dict:
    """What the plan contributes: its time, tree size and reference length."""
    return {"plan_s": float(plan_s), "tree_nodes": int(result.n_nodes), "path_waypoints": len(result.reference)}


def track_fields(platform, tr) -> dict:
    """What a finished ``track`` run contributes (``TrackResult``): outcome, safety counts, clearance (of the
    point or the body, ``clearance_of``), tracking error, guard times and binaries, where the run ended."""
    last = tr.records[-1] if tr.records else None
    return {
        "status": str(tr.status), "reached_goal": bool(tr.reached_goal), "message": tr.message, "steps": int(tr.steps),
        "collisions": int(tr.collisions), "box_escapes": int(tr.box_escapes),
        "infeasible_steps": int(tr.infeasible_steps), "fallback_steps": int(tr.fallback_steps),
        "short_steps": int(tr.short_steps), "witness_steps": int(tr.witness_steps),
        "deadline_steps": int(tr.deadline_steps),
        "model_breaches": int(tr.model_breaches), "a2_broken_steps": int(tr.a2_broken_steps),
        "replans": len(tr.replans),
        "replan_steps": list(tr.replans),
        "min_clearance": finite_or_none(tr.min_clearance), "clearance_of": platform.truth.clearance_of,
        "tracking_error": tr.tracking_error_stats(),
        "guard_ms": value_stats(tr.guard_ms),
        "guard_binaries": value_stats([r.n_binaries for r in tr.records], ("median", "max")),
        # where the run ended and what it aimed at: enough to find a stuck run's spot again
        "x_final": last.x_next if last else np.asarray(platform.scenario.start, float).tolist(),
        "x_ref_final": last.x_ref if last else None,
        # the true final state's error to the goal per state dimension (None: a dimension the goal leaves free)
        "goal_error": platform.goal_error(last.x_next if last else platform.scenario.start),
    }


def json_ready(obj):
    """``obj`` as plain JSON values: numpy arrays and scalars as lists and numbers, tuples as lists, every float that
    is not finite as ``None`` (JSON has no inf or nan: a writer with ``allow_nan=False`` can then never fail on
    one).  Anything else that JSON cannot hold is a TypeError, as ``json.dumps`` would raise."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, np.generic):
        return json_ready(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def upgrade(rec: dict) -> dict:
    """A record read back from a file, with the old key names (``LEGACY_NAMES``; ``guard_binaries_median`` of the
    flat records before the shared run record) under their one name now; a record without them is returned as
    it is."""
    if not isinstance(rec, dict) or not (LEGACY_NAMES.keys() | {"guard_binaries_median"}) & rec.keys():
        return rec
    out = dict(rec)
    for old, new in LEGACY_NAMES.items():
        if old in out and new not in out:
            out[new] = out.pop(old)
    if "guard_binaries_median" in out and out.get("guard_binaries") is None:
        out["guard_binaries"] = {"median": out.pop("guard_binaries_median")}
    return out


#: the counts of a record: integers >= 0, each counted at most once per applied step except ``replans``
_COUNTS = ("steps", "collisions", "box_escapes", "infeasible_steps", "fallback_steps", "short_steps", "witness_steps",
           "a2_broken_steps", "replans")
_REQUIRED = ("map", "seed", "disturbance", "status", "reached_goal", "steps", "collisions", "box_escapes",
             "infeasible_steps")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def record_problem(rec) -> str | None:
    """What is wrong with a run record read back from a file (after ``upgrade``), or None when nothing is: the
    key fields present and typed (``map`` text, ``seed`` an integer >= 0, ``disturbance`` a mode), ``status`` one
    of the run statuses with ``reached_goal`` true exactly when it is ``reached``, every count an integer >= 0,
    no more collisions or box escapes than steps and no more steps than ``max_steps``, clearance and times
    finite (``None`` where allowed), guard times a list of numbers >= 0.  A consistent record can still be
    forged; this finds the damaged and the hand-made that do not add up."""
    from .systems.truth import MODES
    from .tracking import RunStatus

    if not isinstance(rec, dict):
        return "is not a JSON object"
    for k in _REQUIRED:
        if k not in rec:
            return f"has no {k!r}"
    if not isinstance(rec["map"], str) or not rec["map"]:
        return f"map is {rec['map']!r}, expected a map path"
    if not _is_int(rec["seed"]) or rec["seed"] < 0:
        return f"seed is {rec['seed']!r}, expected an integer >= 0"
    if rec["disturbance"] not in MODES:
        return f"disturbance is {rec['disturbance']!r}, expected one of {', '.join(MODES)}"
    statuses = [s.value for s in RunStatus]
    if rec["status"] not in statuses:
        return f"status is {rec['status']!r}, expected one of {', '.join(statuses)}"
    if rec["reached_goal"] is not (rec["status"] == "reached"):
        return f"reached_goal is {rec['reached_goal']!r} but status is {rec['status']!r}"
    for k in _COUNTS:
        if k in rec and not (_is_int(rec[k]) and rec[k] >= 0):
            return f"{k} is {rec[k]!r}, expected a count (an integer >= 0)"
    for k in ("collisions", "box_escapes", "a2_broken_steps"):
        if rec.get(k, 0) > rec["steps"]:
            return f"{k} is {rec[k]} but the run made only {rec['steps']} steps"
    if "max_steps" in rec:
        if not (_is_int(rec["max_steps"]) and rec["max_steps"] >= 1):
            return f"max_steps is {rec['max_steps']!r}, expected an integer >= 1"
        if rec["steps"] > rec["max_steps"]:
            return f"steps is {rec['steps']} but max_steps is {rec['max_steps']}"
    if rec.get("min_clearance") is not None and not _is_number(rec["min_clearance"]):
        return f"min_clearance is {rec['min_clearance']!r}, expected a finite number or null"
    for k in ("plan_s", "wall_s"):
        if rec.get(k) is not None and not (_is_number(rec[k]) and rec[k] >= 0):
            return f"{k} is {rec[k]!r}, expected a number of seconds >= 0"
    g = rec.get("guard_ms_samples")
    if g is not None and not (isinstance(g, list) and all(_is_number(v) and v >= 0 for v in g)):
        return "guard_ms_samples is not a list of times >= 0"
    for k in ("message", "digest"):
        if k in rec and not isinstance(rec[k], str):
            return f"{k} is {rec[k]!r}, expected text"
    return None


def make_adversary(platform, mode: str):
    """The ``Adversary`` of the ``adversarial`` mode (a fresh one per run: it keeps state), else None."""
    if mode != "adversarial":
        return None
    from .adversary import Adversary

    return Adversary(platform)
