"""A validated scenario: one TOML map file -> boxes, uncertainty bounds, task, obstacles, beacons.

The sets are those of the paper's problem (eq. safeOptProblem): the state box X and control box U,
the uncertainty hypercubes W_x, W_y, W_u of eq. (bound_cube) given by their half-widths eps_x, eps_y,
eps_u, and the unsafe set X_u = union of boxes X_u^(i) (eq. x_unsafe_set): boxes in the plane (the two
state dimensions ``Scenario.plane``, default (0, 1)) or, for systems whose dimensions come from the map,
boxes of the full state space.
``load_scenario`` reads the schema of ``maps/*.toml``; every problem is a ``ScenarioError`` whose message
names the file, the table and the field.  Plain numpy and tomllib; no solver is imported here.
"""
from __future__ import annotations

import math
import os
import stat
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .boxes import Box
from .limits import horizon_problem
from .planning.settings import MAP_KEYS as PLANNER_KEYS
from .planning.settings import check_value

__all__ = ["GoalState", "Scenario", "ScenarioError", "SystemSpec", "load_scenario", "scenario_from_dict"]


class ScenarioError(ValueError):
    """A bad map file; the message names the file, the table and the field."""


@dataclass(frozen=True)
class GoalState:
    """``[task] goal_state``: a target, with a tolerance, for state dimensions outside the plane ("stopped at the
    goal": a speed 0 +- 0.1).  The goal test then wants the whole certified box within value +- tolerance in
    every listed dimension, as well as within the goal tolerance in the plane."""

    dims: tuple[int, ...]
    value: np.ndarray
    tolerance: np.ndarray


@dataclass(frozen=True)
class Scenario:
    path: Path | None            # the map file it came from (None when built in code)
    system: str                  # a name of the system registry (rrtguard.systems)
    state_box: Box               # X; robot (x, y), car (px, py, theta)
    control_box: Box             # U; robot (dx, dy), car (v, steer)
    eps_x: np.ndarray | None     # model error bound; None = the system takes it from its model file
    eps_y: np.ndarray | None     # measurement bound; None = the system's sensor gives it each step
    eps_u: np.ndarray            # actuator disturbance bound
    start: np.ndarray            # full start state (car: px, py, theta)
    goal: np.ndarray             # goal position (x, y) in the plane
    obstacles: list[Box] = field(default_factory=list)   # planar (x, y) boxes, clipped to X
    beacons: np.ndarray | None = None                    # (K, 2) beacon positions for the car, or None
    planner: dict = field(default_factory=dict)          # optional [planner] options (see PLANNER_KEYS)
    guard: dict = field(default_factory=dict)            # optional [guard] options (horizon; see _options)
    plane: tuple[int, int] = (0, 1)                      # the state dims of the plane (obstacles, goal, plots)
    #: per obstacle, its full-state box when the map gave one (n_x numbers), else None (a plane box)
    full_obstacles: tuple = ()
    model: dict | None = None                            # a validated [model] table (file: Path, dynamics: str)
    goal_state: GoalState | None = None                  # optional [task] goal_state (custom systems)
    #: optional [task] goal_box: a region of the full state, in its units; reached when the certified box lies in it
    goal_box: Box | None = None
    periodic: tuple[int, ...] = ()                       # [bounds] periodic: state dims that wrap (a heading)

    @property
    def name(self) -> str:
        return self.path.stem if self.path else self.system

    @property
    def plane_box(self) -> Box:
        """X projected on the plane (dims ``plane``)."""
        return self.state_box.project(list(self.plane))

    def state_obstacles(self) -> list[Box]:
        """Obstacles as boxes of the full state space: a plane box in the plane dims times the whole range of
        the other states, or the full-state box the map gave."""
        full = list(self.full_obstacles) + [None] * (len(self.obstacles) - len(self.full_obstacles))
        d = list(self.plane)
        out = []
        for o, f in zip(self.obstacles, full):
            if f is None:
                lo, hi = self.state_box.lower.copy(), self.state_box.upper.copy()
                lo[d], hi[d] = o.lower, o.upper
                f = Box(lo, hi)
            out.append(f)
        return out


@dataclass(frozen=True)
class SystemSpec:
    """What a map of one system must hold (given by the system registry, ``rrtguard.systems``, which is the
    only place that knows system names): the state and control dimensions and which bounds it cannot
    supply itself (``False``: the system's model file gives eps_x, its sensor gives eps_y).

    ``n_x`` / ``n_u`` of ``None``: the dimensions come from the map's ``[bounds]`` (state_lower and
    control_lower give them; n_x >= 2).  ``model``: the map must hold a ``[model]`` table (file, plane,
    dynamics; see ``_model_table``); for every other system a ``[model]`` table is an error, so a
    misplaced one is never silently ignored.  Obstacles may then also be full-state boxes (n_x numbers)."""

    n_x: int | None
    n_u: int | None
    needs_eps_x: bool = True
    needs_eps_y: bool = True
    model: bool = False

_TABLES = {  # top-level name -> (kind, allowed keys); kind "table", "array" (of tables) or "value"
    "system": ("value", None),
    "name": ("value", None),
    "description": ("value", None),
    "bounds": ("table", {"state_lower", "state_upper", "control_lower", "control_upper", "periodic"}),
    "uncertainty": ("table", {"eps_x", "eps_y", "eps_u"}),
    "task": ("table", {"start", "goal", "goal_state", "goal_box"}),
    "obstacles": ("array", {"lower", "upper"}),
    "beacons": ("array", {"position"}),
    "planner": ("table", set(PLANNER_KEYS)),
    "guard": ("table", {"horizon", "invariant", "deadline"}),
    "model": ("table", {"file", "plane", "dynamics", "state_names", "control_names", "dt"}),
}


class _Ctx:
    """Builds error messages of the form ``file: [table] field: problem``."""

    def __init__(self, path: Path):
        self.path = path

    def err(self, where: str, msg: str) -> ScenarioError:
        return ScenarioError(f"{self.path}: {where}: {msg}" if where else f"{self.path}: {msg}")


def _fmt(value) -> str:
    s = repr(value)
    return s if len(s) <= 80 else s[:77] + "..."


def _vector(ctx: _Ctx, where: str, value, n: int) -> np.ndarray:
    """A list of exactly n finite numbers (TOML ints or floats, never booleans)."""
    if not isinstance(value, list):
        raise ctx.err(where, f"expected a list of {n} numbers, got {_fmt(value)}")
    if len(value) != n:
        raise ctx.err(where, f"expected {n} numbers, got {len(value)}: {_fmt(value)}")
    out = np.empty(n)
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ctx.err(where, f"entry {i} must be a number, got {_fmt(v)}")
        try:
            f = float(v)
        except OverflowError:  # a TOML integer beyond the float range
            raise ctx.err(where, f"entry {i} is too large, got {_fmt(v)}") from None
        if not math.isfinite(f):
            raise ctx.err(where, f"every number must be finite, got {_fmt(value)}")
        out[i] = f
    out.setflags(write=False)
    return out


def _positive_seconds(v) -> float | None:
    """v as a float when it is a positive finite number (a TOML int or float, not a boolean), else None (a TOML
    integer past the float range too: ``float`` would raise)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        f = float(v)
    except OverflowError:
        return None
    return f if 0 < f < math.inf else None


def _setting(ctx: _Ctx, where: str, name: str, value):
    """One [planner] value, checked against ``PlannerSettings`` (its kinds live there, once)."""
    msg = check_value(name, value)
    if msg:
        raise ctx.err(where, msg)
    kind = PLANNER_KEYS[name][0]
    if kind == "vec":
        return tuple(float(v) for v in value) if isinstance(value, list) else float(value)
    return value if kind in ("bool", "count", "int0") or kind.startswith("choice:") else float(value)


def _box(ctx: _Ctx, table: str, lo_key: str, hi_key: str, lo, hi, strict: bool = False) -> Box:
    bad = np.flatnonzero(lo >= hi) if strict else np.flatnonzero(lo > hi)
    if bad.size:
        j = int(bad[0])
        rel = ">=" if strict else ">"
        raise ctx.err(f"{table} {lo_key}", f"{lo_key}[{j}] = {lo[j]} {rel} {hi_key}[{j}] = {hi[j]}"
                      + (" (the box must have positive width)" if strict else ""))
    return Box(lo, hi)


def _table(ctx: _Ctx, doc: dict, name: str, required: bool) -> dict | None:
    if name not in doc:
        if required:
            raise ctx.err(f"[{name}]", "missing table")
        return None
    t = doc[name]
    if not isinstance(t, dict):
        raise ctx.err(f"[{name}]", f"expected a table, got {_fmt(t)}")
    allowed = _TABLES[name][1]
    for k in t:
        if k not in allowed:
            raise ctx.err(f"[{name}] {k}", f"unknown key (allowed: {', '.join(sorted(allowed))})")
    return t


def _array(ctx: _Ctx, doc: dict, name: str) -> list[dict]:
    if name not in doc:
        return []
    arr = doc[name]
    if not isinstance(arr, list) or not all(isinstance(t, dict) for t in arr):
        raise ctx.err(f"[[{name}]]", f"expected an array of tables ([[{name}]] blocks), got {_fmt(arr)}")
    allowed = _TABLES[name][1]
    for i, t in enumerate(arr):
        for k in t:
            if k not in allowed:
                raise ctx.err(f"[[{name}]] #{i + 1} {k}", f"unknown key (allowed: {', '.join(sorted(allowed))})")
        for k in sorted(allowed):
            if k not in t:
                raise ctx.err(f"[[{name}]] #{i + 1} {k}", "missing key")
    return arr


def _get(ctx: _Ctx, table: dict, tname: str, key: str, n: int, required: bool = True) -> np.ndarray | None:
    if key not in table:
        if required:
            raise ctx.err(f"[{tname}] {key}", "missing key")
        return None
    return _vector(ctx, f"[{tname}] {key}", table[key], n)


def load_scenario(path, systems: dict[str, SystemSpec], *, trust_code: bool = False) -> Scenario:
    """Read and validate a TOML map file (schema in ``maps/robot_maze.toml``); raise ``ScenarioError`` on bad input.

    ``systems``: the system names a map may name, with what each needs (``rrtguard.systems.load_scenario``
    passes the registry's).  ``trust_code``: a map naming code (``[model] dynamics``) is accepted only when
    True (the caller's decision, never the map's: ``--trust-code`` on the command line); the code itself is
    imported later, by the platform.  The map must be a regular file (a FIFO or a device would block or
    never end), checked before anything is read.

    Obstacles reaching past X are clipped to it (walls at the border are normal); an obstacle entirely
    outside X, a start or goal outside X or inside a (closed) obstacle, and every malformed field are errors.
    """
    path = Path(path)
    ctx = _Ctx(path)
    try:  # O_NONBLOCK: opening a FIFO returns at once, and fstat of the open file has no race with a swap
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise ctx.err("", "no such map file") from None
    except IsADirectoryError:
        raise ctx.err("", "is a folder, not a map file") from None
    except OSError as exc:
        raise ctx.err("", f"cannot read the map file ({exc.strerror or exc})") from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        raise ctx.err("", "is a folder, not a map file" if stat.S_ISDIR(mode) else
                      "not a regular file (a map must be a TOML file, not a pipe or a device)")
    with os.fdopen(fd, "rb") as fh:
        try:
            raw = fh.read()
        except OSError as exc:
            raise ctx.err("", f"cannot read the map file ({exc.strerror or exc})") from None
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ctx.err("", f"not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ctx.err("", f"not valid TOML ({exc})") from None
    return scenario_from_dict(doc, systems, path, trust_code=trust_code)


def scenario_from_dict(doc: dict, systems: dict[str, SystemSpec], path=None, *, trust_code: bool = False) -> Scenario:
    """Validate an already-parsed map (the dict ``tomllib`` gives); ``path`` only names the source in errors;
    ``trust_code`` as in ``load_scenario``."""
    ctx = _Ctx(Path(path) if path is not None else Path("<map>"))
    system, spec = _system(ctx, doc, systems)

    # -- [bounds] (a system without fixed dimensions takes them from the lower bounds)
    b = _table(ctx, doc, "bounds", True)
    n_x, n_u = _dims(ctx, b, spec)
    xs = _box(ctx, "[bounds]", "state_lower", "state_upper", _get(ctx, b, "bounds", "state_lower", n_x),
              _get(ctx, b, "bounds", "state_upper", n_x), strict=True)
    us = _box(ctx, "[bounds]", "control_lower", "control_upper", _get(ctx, b, "bounds", "control_lower", n_u),
              _get(ctx, b, "bounds", "control_upper", n_u))
    periodic = _periodic(ctx, b, n_x)
    plane_dims, model = (0, 1), None
    if spec.model:
        plane_dims, model = _model_table(ctx, _table(ctx, doc, "model", True), n_x, n_u, trust_code)
    elif "model" in doc:
        raise ctx.err("[model]", f"the {system} system takes no [model] table (its model is its own; use --model "
                      f"FILE to replace it)")
    eps = _uncertainty(ctx, doc, spec, n_x, n_u)
    obstacles, full_obstacles = _obstacles(ctx, doc, spec, xs, plane_dims)
    start, goal, goal_box = _task(ctx, doc, xs, plane_dims, obstacles, full_obstacles)
    goal_state = _goal_state(ctx, doc["task"], system, spec, xs, plane_dims)

    # -- [[beacons]]
    beacons = None
    arr = _array(ctx, doc, "beacons")
    if arr:
        beacons = np.stack([_vector(ctx, f"[[beacons]] #{i + 1} position", t["position"], 2)
                            for i, t in enumerate(arr)])
        beacons.setflags(write=False)

    planner, guard = _options(ctx, doc)
    c = planner.get("clearance")
    if isinstance(c, tuple) and len(c) != n_x:
        raise ctx.err("[planner] clearance", f"expected one number (the plane's) or {n_x} (one per state "
                      f"dimension, each in its units), got {len(c)}")
    return Scenario(path=Path(path) if path is not None else None, system=system, state_box=xs, control_box=us,
                    eps_x=eps["eps_x"], eps_y=eps["eps_y"], eps_u=eps["eps_u"], start=start, goal=goal,
                    obstacles=obstacles, beacons=beacons, planner=planner, plane=plane_dims,
                    full_obstacles=tuple(full_obstacles), model=model, guard=guard, goal_state=goal_state,
                    periodic=periodic, goal_box=goal_box)


def _periodic(ctx: _Ctx, b: dict, n_x: int) -> tuple[int, ...]:
    """``[bounds] periodic = [2]``: state dims whose range [lower, upper] is one period (a heading wraps); used by
    the invariant set (``rrtguard invariant``)."""
    if "periodic" not in b:
        return ()
    v = b["periodic"]
    if not isinstance(v, list) or not all(isinstance(d, int) and not isinstance(d, bool) for d in v):
        raise ctx.err("[bounds] periodic", f"expected a list of state dimensions, got {_fmt(v)}")
    if any(not 0 <= d < n_x for d in v) or len(set(v)) != len(v):
        raise ctx.err("[bounds] periodic", f"expected distinct state dimensions in 0..{n_x - 1}, got {_fmt(v)}")
    return tuple(sorted(v))


def _system(ctx: _Ctx, doc: dict, systems: dict[str, SystemSpec]) -> tuple[str, SystemSpec]:
    """The top-level keys: only known tables, a registered ``system``, string ``name`` / ``description``."""
    for k, v in doc.items():
        if k not in _TABLES:
            raise ctx.err(f"[{k}]", f"unknown top-level {'table' if isinstance(v, (dict, list)) else 'key'} "
                          f"(allowed: {', '.join(sorted(_TABLES))})")
    if "system" not in doc:
        raise ctx.err("system", f"missing key (system = one of {', '.join(map(repr, systems))})")
    system = doc["system"]
    if not isinstance(system, str) or system not in systems:
        raise ctx.err("system", f"unknown system {_fmt(system)} (choose from {', '.join(map(repr, systems))})")
    for k in ("name", "description"):
        if k in doc and not isinstance(doc[k], str):
            raise ctx.err(k, f"expected a string, got {_fmt(doc[k])}")
    return system, systems[system]


def _uncertainty(ctx: _Ctx, doc: dict, spec: SystemSpec, n_x: int, n_u: int) -> dict:
    """[uncertainty]: eps_x, eps_y, eps_u >= 0; a system may leave eps_x / eps_y to its model file / sensor."""
    t = _table(ctx, doc, "uncertainty", True)
    eps = {}
    for key, n, req in (("eps_x", n_x, spec.needs_eps_x), ("eps_y", n_x, spec.needs_eps_y), ("eps_u", n_u, True)):
        v = _get(ctx, t, "uncertainty", key, n, required=req)
        if v is not None and np.any(v < 0):
            raise ctx.err(f"[uncertainty] {key}", f"must be >= 0, got {v.tolist()}")
        eps[key] = v
    return eps


def _obstacles(ctx: _Ctx, doc: dict, spec: SystemSpec, xs: Box, plane_dims) -> tuple[list, list]:
    """[[obstacles]]: plane boxes (clipped to X's plane) and, per obstacle, its full-state box or None."""
    n_x = xs.dim
    plane = xs.project(list(plane_dims))
    obstacles, full_obstacles = [], []
    for i, o in enumerate(_array(ctx, doc, "obstacles")):
        where = f"[[obstacles]] #{i + 1}"
        # a plane box (2 numbers) or, for systems with a [model] table, a full-state box (n_x numbers)
        n = n_x if spec.model and n_x != 2 and isinstance(o["lower"], list) and len(o["lower"]) == n_x else 2
        lo = _vector(ctx, f"{where} lower", o["lower"], n)
        hi = _vector(ctx, f"{where} upper", o["upper"], n)
        box = _box(ctx, where, "lower", "upper", lo, hi)
        clipped = box.intersect(plane if n == 2 else xs)
        if clipped is None:
            raise ctx.err(where, f"the obstacle {box} lies entirely outside the state box {plane if n == 2 else xs}")
        obstacles.append(clipped if n == 2 else clipped.project(list(plane_dims)))
        full_obstacles.append(None if n == 2 else clipped)
    return obstacles, full_obstacles


def _task(ctx: _Ctx, doc: dict, xs: Box, plane_dims, obstacles, full_obstacles):
    """[task]: a full start state in X and a goal point in the plane, neither inside an obstacle."""
    n_x = xs.dim
    plane = xs.project(list(plane_dims))
    t = _table(ctx, doc, "task", True)
    start = _get(ctx, t, "task", "start", n_x)
    gbox = _goal_box(ctx, t, xs)
    if gbox is not None and "goal" not in t:   # the planner aims at the region's centre
        goal = gbox.center[list(plane_dims)]
    else:
        goal = _get(ctx, t, "task", "goal", 2)
    if gbox is not None and not gbox.project(list(plane_dims)).contains(goal):
        raise ctx.err("[task] goal", f"{goal.tolist()} lies outside [task] goal_box's plane projection "
                      f"{gbox.project(list(plane_dims))} (leave goal out to aim at the box's centre)")
    for key, p, box in (("start", start, xs), ("goal", goal, plane)):
        if not box.contains(p):
            raise ctx.err(f"[task] {key}", f"{p.tolist()} lies outside the state box {box}")
        for i, (o, f) in enumerate(zip(obstacles, full_obstacles)):
            if f is None and o.contains(p if key == "goal" else p[list(plane_dims)]):
                raise ctx.err(f"[task] {key}", f"{p.tolist()} lies inside obstacle #{i + 1} {o}")
            if f is not None and key == "start" and f.contains(p):
                raise ctx.err(f"[task] {key}", f"{p.tolist()} lies inside obstacle #{i + 1} {f}")
    return start, goal, gbox


def _goal_box(ctx: _Ctx, t: dict, xs: Box) -> Box | None:
    """[task] goal_box = {lower = [...], upper = [...]}: n_x numbers each, in each dimension's units, lower <=
    upper, meeting X (cut to X: a bound past X's says "no limit" in that dimension)."""
    if "goal_box" not in t:
        return None
    where, g = "[task] goal_box", t["goal_box"]
    if not isinstance(g, dict):
        raise ctx.err(where, f"expected a table {{lower = [...], upper = [...]}}, got {_fmt(g)}")
    for k in g:
        if k not in ("lower", "upper"):
            raise ctx.err(f"{where} {k}", "unknown key (allowed: lower, upper)")
    for k in ("lower", "upper"):
        if k not in g:
            raise ctx.err(f"{where} {k}", "missing key")
    lo = _vector(ctx, f"{where} lower", g["lower"], xs.dim)
    hi = _vector(ctx, f"{where} upper", g["upper"], xs.dim)
    bad = np.flatnonzero(lo > hi)
    if bad.size:
        d = int(bad[0])
        raise ctx.err(f"{where} lower", f"{lo[d]:g} for state {d} is above its upper bound {hi[d]:g}")
    box = Box(lo, hi).intersect(xs)
    if box is None:
        raise ctx.err(where, f"{Box(lo, hi)} does not meet the state box {xs}")
    return box


_GOAL_STATE_KEYS = ("dims", "value", "tolerance")


def _goal_state(ctx: _Ctx, t: dict, system: str, spec: SystemSpec, xs: Box, plane_dims) -> GoalState | None:
    """[task] goal_state = {dims = [...], value = [...], tolerance = [...]}: state indices outside the plane, each
    with a target inside X's range and a tolerance >= 0 (a half-width, in that dimension's units)."""
    if "goal_state" not in t:
        return None
    where, g = "[task] goal_state", t["goal_state"]
    if not spec.model:
        raise ctx.err(where, f"the {system} system takes no goal_state (only systems whose map has a [model] "
                      f"table; its goal test is its own)")
    if not isinstance(g, dict):
        raise ctx.err(where, f"expected a table {{dims = [...], value = [...], tolerance = [...]}}, got {_fmt(g)}")
    for k in g:
        if k not in _GOAL_STATE_KEYS:
            raise ctx.err(f"{where} {k}", f"unknown key (allowed: {', '.join(_GOAL_STATE_KEYS)})")
    for k in _GOAL_STATE_KEYS:
        if k not in g:
            raise ctx.err(f"{where} {k}", "missing key")
    dims, n_x = g["dims"], xs.dim
    if not isinstance(dims, list) or not dims or not all(isinstance(d, int) and not isinstance(d, bool)
                                                         for d in dims):
        raise ctx.err(f"{where} dims", f"expected a non-empty list of state indices, got {_fmt(dims)}")
    for d in dims:
        if not 0 <= d < n_x:
            raise ctx.err(f"{where} dims", f"index {d} is out of range (the state has {n_x} dimensions, 0..{n_x - 1})")
        if d in plane_dims:
            raise ctx.err(f"{where} dims", f"index {d} is a plane dimension (the plane's goal is [task] goal, "
                          f"its tolerance [planner] goal_tolerance)")
    if len(set(dims)) != len(dims):
        raise ctx.err(f"{where} dims", f"repeated index in {_fmt(dims)}")
    value = _vector(ctx, f"{where} value", g["value"], len(dims))
    tol = _vector(ctx, f"{where} tolerance", g["tolerance"], len(dims))
    for d, v, e in zip(dims, value, tol):
        if not xs.lower[d] <= v <= xs.upper[d]:
            raise ctx.err(f"{where} value", f"{v:g} for state {d} lies outside the state box's range "
                          f"[{xs.lower[d]:g}, {xs.upper[d]:g}]")
        if e < 0:
            raise ctx.err(f"{where} tolerance", f"{e:g} for state {d} is negative")
    return GoalState(dims=tuple(dims), value=value, tolerance=tol)


def _options(ctx: _Ctx, doc: dict) -> tuple[dict, dict]:
    """The optional [planner] settings (kinds from ``PlannerSettings``), [guard] horizon (``rrtguard.limits``),
    [guard] invariant (a file name) and [guard] deadline (seconds per guard step)."""
    planner = {}
    t = _table(ctx, doc, "planner", False)
    for k, v in (t or {}).items():
        planner[k] = _setting(ctx, f"[planner] {k}", k, v)
    guard = {}
    t = _table(ctx, doc, "guard", False)
    if t and "horizon" in t:
        msg = horizon_problem(t["horizon"])
        if msg:
            raise ctx.err("[guard] horizon", msg)
        guard["horizon"] = int(t["horizon"])
    if t and "invariant" in t:  # a control-invariant set file (``rrtguard invariant``), relative to the map
        f = t["invariant"]
        if not isinstance(f, str) or not f:
            raise ctx.err("[guard] invariant", f"expected a file name, got {_fmt(f)}")
        guard["invariant"] = (ctx.path.parent if ctx.path.name != "<map>" else Path.cwd()) / f
    if t and "deadline" in t:  # seconds per guard step (the ladder stops there: ``control.ladder``), or "off"
        v = t["deadline"]
        if v == "off":
            guard["deadline"] = None
        elif _positive_seconds(v) is None:
            raise ctx.err("[guard] deadline", f"expected a positive number of seconds or \"off\", got {_fmt(v)}")
        else:
            guard["deadline"] = _positive_seconds(v)
    return planner, guard


def _dims(ctx: _Ctx, b: dict, spec: SystemSpec) -> tuple[int, int]:
    """(n_x, n_u): the system's own, or the lengths of [bounds] state_lower / control_lower."""
    out = []
    for key, n, least in (("state_lower", spec.n_x, 2), ("control_lower", spec.n_u, 1)):
        if n is None:
            v = b.get(key)
            if v is None:
                raise ctx.err(f"[bounds] {key}", "missing key")
            if not isinstance(v, list) or len(v) < least:
                raise ctx.err(f"[bounds] {key}", f"expected a list of at least {least} numbers (its length sets "
                              f"the dimension), got {_fmt(v)}")
            n = len(v)
        out.append(n)
    return out[0], out[1]


def _model_table(ctx: _Ctx, t: dict, n_x: int, n_u: int, trust_code: bool = False) -> tuple[tuple[int, int], dict]:
    """The [model] table: ``file`` (a model file, relative to the map's folder), ``plane`` (two distinct state
    indices, default [0, 1]) and an optional ``dynamics = "module:function"`` (the true system: code, so only
    with ``trust_code``; the table then records ``trusted``)."""
    if "file" not in t:
        raise ctx.err("[model] file", "missing key (a .npz, .pt or .onnx model file, relative to the map file)")
    f = t["file"]
    if not isinstance(f, str) or not f:
        raise ctx.err("[model] file", f"expected a file name, got {_fmt(f)}")
    base = ctx.path.parent if ctx.path.name != "<map>" else Path.cwd()
    plane = t.get("plane", [0, 1])
    if (not isinstance(plane, list) or len(plane) != 2
            or not all(isinstance(i, int) and not isinstance(i, bool) for i in plane)):
        raise ctx.err("[model] plane", f"expected two state indices, got {_fmt(plane)}")
    if not all(0 <= i < n_x for i in plane):
        raise ctx.err("[model] plane", f"indices must lie in 0..{n_x - 1} (the state has {n_x} entries), "
                      f"got {plane}")
    if plane[0] == plane[1]:
        raise ctx.err("[model] plane", f"the two indices must differ, got {plane}")
    dyn = t.get("dynamics")
    if dyn is not None:
        mod, _, fn = dyn.partition(":") if isinstance(dyn, str) else ("", "", "")
        if not (mod and fn and all(p.isidentifier() for p in mod.split(".")) and fn.isidentifier()):
            raise ctx.err("[model] dynamics", f"expected \"module:function\", got {_fmt(dyn)}")
        if not trust_code:
            raise ctx.err("[model] dynamics", f"{dyn!r} is code the map would run; it is imported only from a map "
                          f"you trust: pass --trust-code (Python: trust_code=True)")
    dt = t.get("dt")   # the control period: one step of the model, in seconds (the guard's default deadline)
    if dt is not None and _positive_seconds(dt) is None:
        raise ctx.err("[model] dt", f"expected the control period in seconds (a positive number), got {_fmt(dt)}")
    names = {}
    for key, n in (("state_names", n_x), ("control_names", n_u)):   # optional labels for plots and summaries
        v = t.get(key)
        if v is not None and (not isinstance(v, list) or len(v) != n or not all(isinstance(a, str) for a in v)):
            raise ctx.err(f"[model] {key}", f"expected {n} strings, got {_fmt(v)}")
        names[key] = tuple(v) if v is not None else None
    return (plane[0], plane[1]), {"file": base / f, "dynamics": dyn, "trusted": dyn is not None,
                                  "dt": None if dt is None else _positive_seconds(dt), **names}
