"""One typed object for the planner's settings: defaults per system, a map's ``[planner]`` table, CLI overrides.

``PlannerSettings`` declares every setting once: its default, its kind and what it means.  A system's
platform (``rrtguard.systems``) holds its own defaults as a ``PlannerSettings``; ``resolve`` lays the map's
table over them, then the overrides that were actually given (``None`` means "not given", so a CLI flag
left at its default never overrides the map).  Plain Python; no OMPL here.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace

__all__ = ["PlannerSettings", "MAP_KEYS", "check_value"]


def _opt(default, kind: str, doc: str, in_map: bool = True):
    return field(default=default, metadata={"kind": kind, "doc": doc, "map": in_map})


@dataclass(frozen=True)
class PlannerSettings:
    """Settings of the reachability-guided RRT (``rrtguard.planning.rrt.plan``).

    Kinds: ``pos`` number > 0, ``nonneg`` number >= 0, ``prob`` number in [0, 1], ``count`` integer >= 1,
    ``bool``; ``choice:a|b`` one of the listed strings.  Settings with ``map`` False are not map keys.
    """

    clearance: float = _opt(0.2, "nonneg", "distance every tree node keeps from obstacles and the border of X")
    goal_tolerance: float = _opt(1e-6, "pos", "l1 distance at which a reachable point counts as the goal")
    time_limit: float = _opt(60.0, "pos", "planning time limit in seconds")
    max_nodes: int = _opt(50_000, "count", "tree size limit")
    goal_bias: float = _opt(0.05, "prob", "probability that a sample is the goal itself")
    extend: int = _opt(10, "count", "steps a sample may extend the tree toward it")
    heading_weight: float = _opt(0.0, "nonneg", "weight of the heading in the planner's l1 metric (m per rad)")
    metric: str = _opt("plane", "choice:plane|full",
                        "plane: l1 over the plane (plus heading_weight); full: l1 over every state dimension, each "
                        "scaled by what one model step can change in it (for systems with inertia)")
    body: bool = _opt(False, "bool", "every tree node's whole body keeps the clearance from the obstacles")
    body_bins: int = _opt(36, "count", "heading bins of the body-grown obstacles (shared by planner and guard)")
    steer: str = _opt("grid", "choice:clip|grid", "clip: exact steering of x+ = x + u; grid: nearest grid control",
                      in_map=False)
    grid: int = _opt(5, "count", "controls per dimension of the reachable-point grid over U", in_map=False)
    hold: int = _opt(1, "count", "model steps each grid control is held for one reachable point (Shkolnik's time "
                     "step); the steps in between become tree nodes (grid steering only)")

    def resolve(self, table: dict | None = None, **overrides) -> PlannerSettings:
        """These settings with a map's (already validated) ``[planner]`` table, then the given overrides laid
        over them; an override of ``None`` is "not given"."""
        given = {k: v for k, v in overrides.items() if v is not None}
        unknown = set(given) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"PlannerSettings: unknown setting(s) {', '.join(sorted(unknown))}")
        for k, v in given.items():
            msg = check_value(k, v)
            if msg:
                raise ValueError(f"planner setting {k}: {msg}")
        return replace(self, **{**(table or {}), **given})

    def to_dict(self) -> dict:
        return asdict(self)


#: the keys a map's ``[planner]`` table may hold: name -> (kind, description)
MAP_KEYS = {f.name: (f.metadata["kind"], f.metadata["doc"]) for f in fields(PlannerSettings) if f.metadata["map"]}
_KINDS = {f.name: f.metadata["kind"] for f in fields(PlannerSettings)}


def check_value(name: str, value) -> str:
    """'' when ``value`` is valid for setting ``name``, else what is wrong (for an error message)."""
    kind = _KINDS[name]
    if kind == "bool":
        return "" if isinstance(value, bool) else f"expected true or false, got {value!r}"
    if kind.startswith("choice:"):
        options = kind.split(":", 1)[1].split("|")
        return "" if value in options else f"must be one of {', '.join(options)}, got {value!r}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"expected a number, got {value!r}"
    if kind == "count":
        return "" if isinstance(value, int) and value >= 1 else f"must be an integer >= 1, got {value!r}"
    try:
        f = float(value)
    except OverflowError:
        return f"too large, got {value!r}"
    if not math.isfinite(f):
        return f"must be finite, got {value!r}"
    if kind == "pos" and not f > 0:
        return f"must be > 0, got {value!r}"
    if kind == "nonneg" and not f >= 0:
        return f"must be >= 0, got {value!r}"
    if kind == "prob" and not 0 <= f <= 1:
        return f"must be in [0, 1], got {value!r}"
    return ""
