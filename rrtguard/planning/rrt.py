"""Reachability-guided RRT (Shkolnik, Walter, Tedrake 2009) over the ReLU model, as an OMPL planner (paper section 4).

The tree T({x^(i)}, {E^(ij)}) of the paper's section 4: every node lies in the safe set X_s = X \\ X_u and
every edge E^(ij) stores a control u in U with x^(j) = f~(x^(i), u), i.e. x^(j) in F~({x^(i)}, U) cap X_s.
Each node carries its one-step reachable set through the net, F~({x_i}, U), twice over: the interval box
of ``model.interval_bounds`` (Prop. 2 with the point x_i and the box U) and the points R_ik = f~(x_i, u_k)
for a fixed grid of controls u_k over U (corners included), trimmed to the safe set.  A sample q is
connected through the node whose reachable set comes closer to q than the node itself (Shkolnik's rule;
l1 over the position, plus a weighted heading term for the car).  For the robot (f~ = x + u) the new node
is f~(x_i, clip(q - x_i, U)), the exact nearest point of the box; otherwise it is the nearest reachable
point R_ik (then spent).  Each sample may extend the tree up to ``extend`` steps, each step again a single
edge from the newest node, while that node's reachable set still comes closer to q.
The search stops once the goal position is in some node's reachable set -- the robot: goal in the
interval box, reached exactly with u = goal - x_i; the car: a reachable point within ``goal_tolerance``
-- and that point becomes the final node.  Dijkstra (``paths.py``) then gives the reference path.
Nodes keep a ``clearance`` from the obstacles and X's border so the guard's certified box fits around a
waypoint; for the car, the whole body keeps it (through ``rrtguard.body.guard_obstacles``).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..boxes import Box
from ..model import ReluMLP
from ..scenario import Scenario
from ..step_scales import step_reach
from .paths import dijkstra_path, edge_weights_l1, path_length_l1
from .settings import PlannerSettings

__all__ = ["PlanResult", "PlanningError", "SafeSet", "ReachTree", "plan", "control_grid", "boxes_filter",
           "metric_weights", "tree_weights"]


class PlanningError(RuntimeError):
    """No path to the goal within the time / node budget (or an unusable planning problem).

    ``partial`` holds the unsolved tree (a ``PlanResult`` with ``solved=False``) when the search ran."""

    partial: PlanResult | None = None


@dataclass
class PlanResult:
    """The tree, the Dijkstra reference path and planning figures; ``to_json`` gives plan.json's fields."""

    nodes: np.ndarray          # (N, n_x) tree nodes; node 0 is the start
    parents: np.ndarray        # (N,) parent index, -1 at the root
    edges: np.ndarray          # (E, 2) parent -> child
    controls: np.ndarray       # (E, n_u) control of each edge: nodes[j] = f~(nodes[i], u)
    path: np.ndarray           # node indices start ... goal node
    reference: np.ndarray      # (P, n_x) waypoints nodes[path[1:]] (the start excluded)
    solved: bool
    plan_s: float
    n_nodes: int
    n_edges: int
    path_length_l1: float
    iterations: int = 0
    goal_error: float = 0.0    # l1 distance (positions) from the final node to the goal
    seed: int = 0
    settings: dict = field(default_factory=dict)

    @property
    def reference_controls(self) -> np.ndarray:
        """(P, n_u): row i is the control of the edge into waypoint i (``reference[i] = f~(previous, u)``)."""
        into = np.zeros(len(self.nodes), dtype=np.int64)   # every node but the root has one edge into it
        into[self.edges[:, 1]] = np.arange(len(self.edges))
        return self.controls[into[self.path[1:]]]

    def summary(self) -> str:
        """One line of planning figures: nodes, edges, time, waypoints, path length."""
        return (f"{self.n_nodes} nodes, {self.n_edges} edges, {self.plan_s:.2f} s, {len(self.reference)} waypoints, "
                f"l1 path length {self.path_length_l1:.2f}")

    def to_json(self) -> dict:
        return {"nodes": self.nodes.tolist(), "edges": self.edges.tolist(), "controls": self.controls.tolist(),
                "path": [int(i) for i in self.path], "reference": self.reference.tolist(),
                "solved": self.solved, "plan_s": self.plan_s, "n_nodes": self.n_nodes, "n_edges": self.n_edges,
                "path_length_l1": self.path_length_l1, "iterations": self.iterations,
                "goal_error": self.goal_error, "seed": self.seed, "settings": dict(self.settings)}

    @classmethod
    def from_json(cls, d: dict) -> PlanResult:
        nodes = np.asarray(d["nodes"], dtype=np.float64)
        edges = np.asarray(d["edges"], dtype=np.int64).reshape(-1, 2)
        parents = -np.ones(len(nodes), dtype=np.int64)
        parents[edges[:, 1]] = edges[:, 0]
        path = np.asarray(d["path"], dtype=np.int64)
        return cls(nodes, parents, edges, np.asarray(d["controls"], dtype=np.float64).reshape(len(edges), -1), path,
                   np.asarray(d["reference"], dtype=np.float64).reshape(-1, nodes.shape[1]),
                   bool(d.get("solved", True)),
                   float(d.get("plan_s", 0.0)), len(nodes), len(edges), float(d.get("path_length_l1", 0.0)),
                   int(d.get("iterations", 0)), float(d.get("goal_error", 0.0)), int(d.get("seed", 0)),
                   dict(d.get("settings", {})))


class SafeSet:
    """X_s = X minus X_u with a clearance c: inside X shrunk by c on the plane, outside every obstacle grown by c
    in the plane (l_inf, closed), so a node keeps room for the guard's certified box around it.  ``state_filter``
    (states (N, n_x) -> N booleans) can narrow it further, e.g. a body-shape collision test for the car.

    ``obstacles``: boxes of the plane ``plane`` (2-D) or of the full state space (n_x-D); with any full-state box
    every obstacle is tested in full dimension (a plane box spanning all of X in the other dims)."""

    def __init__(self, state_box: Box, obstacles: list[Box], clearance: float = 0.0,
                 state_filter: Callable[[np.ndarray], np.ndarray] | None = None, plane=(0, 1)):
        c = float(clearance)
        self.state_filter, self.plane = state_filter, [int(plane[0]), int(plane[1])]
        lo, hi = state_box.lower.copy(), state_box.upper.copy()
        lo[self.plane] += c
        hi[self.plane] -= c
        self.lower, self.upper, self.clearance = lo, hi, c
        full = any(o.dim != 2 for o in obstacles) and state_box.dim != 2
        self.dims = list(range(state_box.dim)) if full else self.plane
        grow = np.zeros(len(self.dims))
        grow[[self.dims.index(d) for d in self.plane]] = c
        boxes = [o if o.dim == len(self.dims) else _widen(o, state_box, self.plane) for o in obstacles]
        self.obs_lo = np.array([o.lower - grow for o in boxes]).reshape(-1, len(self.dims))
        self.obs_hi = np.array([o.upper + grow for o in boxes]).reshape(-1, len(self.dims))

    def contains(self, x) -> np.ndarray | bool:
        """Points (..., n_x) -> booleans (...)."""
        x = np.asarray(x, dtype=np.float64)
        ok = np.all((x >= self.lower) & (x <= self.upper), axis=-1)
        p = x[..., None, self.dims]
        hit = np.any(np.all((p >= self.obs_lo) & (p <= self.obs_hi), axis=-1), axis=-1)
        out = ok & ~hit
        if self.state_filter is not None and np.any(out):
            flat = out.reshape(-1)
            pts = x.reshape(-1, x.shape[-1])
            idx = np.flatnonzero(flat)
            flat[idx] = np.asarray(self.state_filter(pts[idx]), dtype=bool).reshape(-1)
        return bool(out) if out.ndim == 0 else out

    def room(self, x) -> float:
        """The largest clearance at which the state x would still be in this set (its state filter aside): the
        l_inf distance in the plane from x to X's border and to every obstacle (negative inside one)."""
        x = np.asarray(x, dtype=np.float64)
        c, P = self.clearance, self.plane
        r = float(np.min(np.r_[x[P] - (self.lower[P] - c), (self.upper[P] + c) - x[P]]))
        if len(self.obs_lo):
            on_plane = np.isin(self.dims, P)
            grow = np.where(on_plane, c, 0.0)
            gap = np.maximum(self.obs_lo + grow - x[self.dims], x[self.dims] - (self.obs_hi - grow))
            # an obstacle x misses in another state dimension is no hazard; else its l_inf plane distance
            d = np.where(np.any((gap > 0) & ~on_plane, axis=1), np.inf, np.max(np.where(on_plane, gap, -np.inf), 1))
            r = min(r, float(np.min(d)))
        return r

    def contains_point(self, x) -> bool:
        """``contains`` for one point, in plain Python (the planner's hot path)."""
        v = [float(t) for t in x]
        if any(a < lo or a > hi for a, lo, hi in zip(v, self.lower, self.upper)):
            return False
        if len(self.dims) == 2:
            px, py = v[self.dims[0]], v[self.dims[1]]
            for (a, b), (c, d) in zip(self.obs_lo.tolist(), self.obs_hi.tolist()):
                if a <= px <= c and b <= py <= d:
                    return False
        else:
            for lo, hi in zip(self.obs_lo.tolist(), self.obs_hi.tolist()):
                if all(a <= t <= b for a, t, b in zip(lo, v, hi)):
                    return False
        if self.state_filter is not None:
            return bool(np.asarray(self.state_filter(np.asarray(v)[None]), dtype=bool).reshape(-1)[0])
        return True


def _widen(o: Box, state_box: Box, plane) -> Box:
    """A plane box as a full-state box: the whole of X in the other dimensions."""
    lo, hi = state_box.lower.copy(), state_box.upper.copy()
    lo[list(plane)], hi[list(plane)] = o.lower, o.upper
    return Box(lo, hi)


def boxes_filter(boxes: list[Box], margin) -> Callable[[np.ndarray], np.ndarray]:
    """A ``state_filter``: True for states outside every (full-state) box grown by ``margin`` (closed boxes).

    With the car's heading-binned, body-grown boxes (``rrtguard.body.guard_obstacles``) it keeps the whole body
    off every obstacle -- the same boxes the guard's certified box must miss."""
    if not boxes:
        return lambda P: np.ones(np.asarray(P).shape[0], dtype=bool)
    m = np.asarray(margin, dtype=np.float64)
    lo = np.stack([b.lower for b in boxes]) - m
    hi = np.stack([b.upper for b in boxes]) + m

    def outside(P: np.ndarray) -> np.ndarray:
        P = np.asarray(P, dtype=np.float64)[:, None, :]
        return ~np.any(np.all((P >= lo) & (P <= hi), axis=-1), axis=-1)

    return outside


def metric_weights(reach: np.ndarray, plane) -> tuple[float, ...]:
    """The full-state metric's weights in the tree's order (the plane's two, then the other states): 1 on the
    plane, r_plane / r_d on another state d (r from ``rrtguard.step_scales.step_reach``), so one step moves every
    dimension about as far in the metric; a state no step changes gets weight 0."""
    reach = np.asarray(reach, dtype=np.float64)
    P = [int(plane[0]), int(plane[1])]
    r_plane = float(np.max(reach[P]))
    if not r_plane > 0:
        raise ValueError("metric 'full': one model step never moves the plane position")
    others = [d for d in range(reach.size) if d not in P]
    return (1.0, 1.0) + tuple(r_plane / reach[d] if reach[d] > 0 else 0.0 for d in others)



def tree_weights(scenario: Scenario, model: ReluMLP, st: PlannerSettings) -> tuple[float, ...]:
    """The tree metric's weights for ``st.metric``: "full" every state scaled by its one-step reach
    (``metric_weights``), "plane" the plane plus ``heading_weight`` on the third state when > 0."""
    if st.metric == "full":
        return metric_weights(step_reach(model, scenario.state_box, scenario.control_box), scenario.plane)
    hw = float(st.heading_weight)
    return (1.0, 1.0) + ((hw,) if scenario.state_box.dim >= 3 and hw > 0 else ())


def control_grid(control_box: Box, n: int = 5) -> np.ndarray:
    """An n^m grid over U including its corners, shape (n^m, m)."""
    axes = [np.linspace(lo, hi, n) for lo, hi in zip(control_box.lower, control_box.upper)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, control_box.dim)


class ReachTree:
    """The RG-RRT tree in plain numpy: nodes, edges with controls, and each node's reachable set.

    Distances are l1 over ``len(weights)`` state dimensions ``dims`` scaled by ``weights``: the plane's two
    (``plane``, default (0, 1)), then the first other ones (the robot: x, y; the car: p_x, p_y and a heading
    term); ``pos_only=True`` in ``select`` / ``steer_from`` drops everything but the plane (used for goal
    samples, whose other states are free).

    Every per-node quantity lives in a numpy array grown by doubling, among them the bounding box
    [blo, bhi] of each node's reachable set in the metric's coordinates (the interval box for ``clip``, the box
    around the safe unspent points R_ik for ``grid``): the l1 distance from a sample to that box is a lower
    bound on its distance to the reachable set, so ``select`` scans every node at once and evaluates the exact
    distance only for the few whose box can beat the best so far."""

    def __init__(self, model: ReluMLP, control_box: Box, safe: SafeSet, goal_safe: SafeSet, grid: np.ndarray,
                 steer: str = "grid", weights=(1.0, 1.0), capacity: int = 1024, plane=(0, 1), hold: int = 1):
        if steer not in ("clip", "grid"):
            raise ValueError(f"steer must be 'clip' or 'grid', got {steer!r}")
        self.model, self.U, self.safe, self.goal_safe = model, control_box, safe, goal_safe
        self.grid, self.steer = grid, steer
        self.n_x, self.n_u, self.K = model.n_out, control_box.dim, grid.shape[0]
        self.w = np.asarray(weights, dtype=np.float64)
        self.m = self.w.size
        if not (2 <= self.m <= self.n_x) or np.any(self.w[:2] != 1.0) or np.any(self.w < 0):
            raise ValueError(f"weights must be 1, 1 for the position then >= 0 per extra state, got {weights}")
        self.plane = [int(plane[0]), int(plane[1])]
        if sorted(self.plane) != sorted(set(self.plane)) or not all(0 <= d < self.n_x for d in self.plane):
            raise ValueError(f"plane must be two distinct state indices below {self.n_x}, got {plane}")
        self.dims = self.plane + [d for d in range(self.n_x) if d not in self.plane][: self.m - 2]
        if steer == "clip" and not (self.n_x == self.n_u == self.m == 2 and self.plane == [0, 1]):
            raise ValueError("steer='clip' needs a planar model x+ = x + u (n_x == n_u == 2, plane (0, 1))")
        self.hold = int(hold)
        if self.hold < 1 or (steer == "clip" and self.hold != 1):
            raise ValueError(f"hold must be an integer >= 1 (1 with steer='clip'), got {hold!r}")
        self.n = 0
        self._alloc(capacity)
        self.chunk = 16            # select: the exact distance first for this many candidates of least lb

    def _alloc(self, cap: int) -> None:
        def grow(name, shape, fill, dtype=np.float64):
            out = np.full(shape, fill, dtype=dtype)
            old = getattr(self, name, None)
            if old is not None:
                out[: old.shape[0]] = old
            setattr(self, name, out)
        grow("X", (cap, self.n_x), np.nan)
        grow("ctrl", (cap, self.n_u), np.nan)
        grow("parent", (cap,), -1, np.int64)
        grow("lo", (cap, 2), np.nan)                     # clip: the interval box of the plane
        grow("glo", (cap, 2), np.inf)                    # hold > 1: the plane box around every held trajectory
        grow("tk", (cap, self.K), 1, np.int64)           # hold > 1: steps of R_ik, u_k's longest safe prefix
        grow("ghi", (cap, 2), -np.inf)
        grow("hi", (cap, 2), np.nan)
        grow("valid", (cap, self.K), False, bool)        # R_ik safe and not yet spent
        grow("alive", (cap,), False, bool)               # some R_ik still valid
        # one row per metric dimension (numpy reduces a short last axis slowly): X scaled by the metric weights,
        # and the bounding box of each node's reachable set, scaled (an empty box: +inf, -inf)
        # and the reachable points R_ik scaled, RZt[d, i, k]
        for name, fill, tail in (("Zt", np.nan, ()), ("blo", np.inf, ()), ("bhi", -np.inf, ()),
                                 ("RZt", np.nan, (self.K,))):
            out = np.full((self.m, cap) + tail, fill)
            old = getattr(self, name, None)
            if old is not None:
                out[:, : old.shape[1]] = old
            setattr(self, name, out)
        self.cap = cap

    def add(self, x: np.ndarray, parent: int, u: np.ndarray | None, reach: bool = True) -> int:
        """Insert node x (reached from ``parent`` with ``u``) and compute its reachable set F~({x}, U) (with
        ``hold`` > 1: the points f~^hold(x, u_k), each control held ``hold`` steps); ``reach=False`` for a node
        inside a held motion, which gets no reachable set and is never selected."""
        if self.n == self.cap:
            self._alloc(2 * self.cap)
        i = self.n
        self.X[i], self.parent[i] = x, parent
        self.Zt[:, i] = x[self.dims] * self.w
        if u is not None:
            self.ctrl[i] = u
        if not reach:
            self.n += 1
            return i
        if self.hold == 1:
            R = self.model.step(np.broadcast_to(x, (self.K, self.n_x)), self.grid)   # one batched pass, all u_k
            ok = self.safe.contains(R)
        else:
            (Xs, traj), ok = self._held(x)
            if ok.any():
                self.glo[i], self.ghi[i] = traj[ok].min(axis=0), traj[ok].max(axis=0)
            t = ok.sum(axis=0)   # u_k held while every step stays safe (at most ``hold`` steps)
            self.tk[i] = np.maximum(t, 1)
            R, ok = Xs[self.tk[i] - 1, np.arange(self.K)], t >= 1
        self.RZt[:, i], self.valid[i] = (R[:, self.dims] * self.w).T, ok
        self.alive[i] = self.valid[i].any()
        if self.steer == "clip":   # the robot: the interval box f~({x}, U) (Prop. 2 with the point x)
            lo, hi = self.model.interval_bounds(np.concatenate([x, self.U.lower]),
                                                np.concatenate([x, self.U.upper])).output
            self.lo[i], self.hi[i] = lo[self.plane], hi[self.plane]
            if self.alive[i]:
                self.blo[:, i], self.bhi[:, i] = self.lo[i], self.hi[i]
        elif self.alive[i]:
            self._bound(i)
        self.n += 1
        return i

    def _held(self, x: np.ndarray):
        """((states (hold, K, n_x), plane trajectories (hold, K, 2)), safe prefixes (hold, K)): every grid control
        held ``hold`` steps from x, one batched pass per step; prefix t is safe when steps 1..t all are."""
        Xs = np.empty((self.hold, self.K, self.n_x))
        Xk = np.broadcast_to(x, (self.K, self.n_x))
        for t in range(self.hold):
            Xs[t] = Xk = self.model.step(Xk, self.grid)
        ok = np.logical_and.accumulate(self.safe.contains(Xs), axis=0)   # one safety test for all steps
        return (Xs, Xs[:, :, self.plane]), ok

    def _bound(self, i: int) -> None:
        """Node i's bounding box of its valid reachable points (empty, +-inf, when none is left)."""
        if self.steer == "clip":
            if not self.alive[i]:
                self.blo[:, i], self.bhi[:, i] = np.inf, -np.inf
            return
        v = self.valid[i]
        if v.any():
            pts = self.RZt[:, i, v]
            self.blo[:, i], self.bhi[:, i] = pts.min(axis=1), pts.max(axis=1)
        else:
            self.blo[:, i], self.bhi[:, i] = np.inf, -np.inf

    def _dims(self, pos_only: bool) -> int:
        return 2 if pos_only else self.m

    def _reach_dist(self, idx, qz: np.ndarray, pos_only: bool) -> np.ndarray:
        """l1 distance from qz to the reachable sets of nodes ``idx`` (inf for a dead end)."""
        if self.steer == "clip":
            d = np.maximum(np.maximum(self.lo[idx] - qz, qz - self.hi[idx]), 0.0).sum(axis=1)
            return np.where(self.alive[idx], d, np.inf)   # every sampled reachable point blocked or spent
        m = self._dims(pos_only)
        d = np.abs(self.RZt[0, idx] - qz[0])
        for j in range(1, m):
            d += np.abs(self.RZt[j, idx] - qz[j])
        return np.where(self.valid[idx], d, np.inf).min(axis=1)

    @staticmethod
    def _best(d_reach: np.ndarray, d_node: np.ndarray) -> int:
        """Index minimising (d_reach, d_node) among nodes with d_reach < d_node, or -1."""
        score = np.where(d_reach < d_node, d_reach, np.inf)
        m = score.min()
        if not np.isfinite(m):
            return -1
        return int(np.argmin(np.where(score == m, d_node, np.inf)))

    def scale(self, q: np.ndarray) -> np.ndarray:
        """A sample in the metric's state coordinates (dims ``dims``, in that order) -> metric coordinates."""
        return np.asarray(q, dtype=np.float64)[: self.m] * self.w

    def select(self, qz: np.ndarray, pos_only: bool = False) -> tuple[int, float, float]:
        """Shkolnik's rule: the node whose reachable set is l1-closest to the (scaled) sample qz among those whose
        set is closer to qz than the node itself; returns (i, d_reach, d_node) or (-1, inf, inf).

        Exact over the whole tree: the distance to a node's bounding box ``lb`` bounds its d_reach from below,
        so only nodes with lb < d_node can qualify, and they are evaluated in increasing lb, a chunk at a time,
        until the next lb exceeds the best d_reach found (ties in d_reach go to the nearer node)."""
        n, m = self.n, self._dims(pos_only)
        qz = np.asarray(qz, dtype=np.float64)[:m]
        d_node, lb = np.zeros(n), np.zeros(n)
        for d in range(m):   # per dimension over contiguous rows
            q = qz[d]
            d_node += np.abs(self.Zt[d, :n] - q)
            lb += np.maximum(np.maximum(self.blo[d, :n] - q, q - self.bhi[d, :n]), 0.0)
        cand = np.flatnonzero(lb < d_node)
        if cand.size == 0:
            return -1, np.inf, np.inf
        if self.steer == "clip":   # the box is the reachable set: lb is d_reach
            j = self._best(lb[cand], d_node[cand])
            i = int(cand[j])
            return i, float(lb[i]), float(d_node[i])
        # the chunk of smallest lb first, then every other candidate whose lb does not exceed the best found
        first = cand if cand.size <= self.chunk else cand[np.argpartition(lb[cand], self.chunk - 1)[: self.chunk]]
        best_i, best_r, best_n = self._best_of(first, qz, d_node, pos_only)
        if cand.size > self.chunk:
            rest = cand[lb[cand] <= best_r]   # may repeat some of ``first``: harmless
            if rest.size:
                i, r, dn = self._best_of(rest, qz, d_node, pos_only)
                if i >= 0 and (r, dn) < (best_r, best_n):
                    best_i, best_r, best_n = i, r, dn
        return best_i, best_r, best_n

    def _best_of(self, idx: np.ndarray, qz: np.ndarray, d_node: np.ndarray, pos_only: bool):
        """(i, d_reach, d_node) of ``_best`` among nodes ``idx``, or (-1, inf, inf)."""
        dr, dn = self._reach_dist(idx, qz, pos_only), d_node[idx]
        j = self._best(dr, dn)
        if j < 0:
            return -1, np.inf, np.inf
        return int(idx[j]), float(dr[j]), float(dn[j])

    def node_dist(self, i: int, qz: np.ndarray, pos_only: bool = False) -> float:
        m = self._dims(pos_only)
        return float(np.abs(self.Zt[:m, i] - qz[:m]).sum())

    def steer_from(self, i: int, qz: np.ndarray, d_node: float, pos_only: bool = False):
        """A new safe node f~(x_i, u) toward qz and its control u, or None."""
        x = self.X[i]
        if self.steer == "clip":
            u = np.clip(qz - x, self.U.lower, self.U.upper)
            xn = self.model.step(x, u)
            if self.safe.contains_point(xn) and not self._duplicate(xn):
                return xn, u
        k = self._take_nearest(i, qz, d_node, pos_only)
        if k is None:
            return None
        u = self.grid[k].copy()
        xn = self.model.step(x, u)   # recomputed alone: the edge is x_j = f~(x_i, u) exactly, not to BLAS rounding
        return (xn, u) if self.safe.contains_point(xn) else None

    def _duplicate(self, x: np.ndarray) -> bool:
        return bool(np.any(np.all(np.abs(self.X[: self.n] - x) <= 1e-12, axis=1)))

    def goal_step(self, i: int, goal: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(x_g, u) when the goal position is in node i's reachable set (within ``tol``), else None."""
        x = self.X[i]
        if self.steer == "clip":
            if np.all(goal >= self.lo[i]) and np.all(goal <= self.hi[i]):
                u = np.clip(goal - x, self.U.lower, self.U.upper)
                xg = self.model.step(x, u)
                if np.abs(xg[self.plane] - goal).sum() <= tol and self.goal_safe.contains_point(xg):
                    return xg, u
            return None
        d = np.where(self.valid[i], np.abs(self.RZt[:2, i] - goal[:, None]).sum(axis=0), np.inf)
        k = int(np.argmin(d))
        if not d[k] <= tol:
            return None
        u = self.grid[k].copy()
        xg = self.model.step(x, u)
        if np.abs(xg[self.plane] - goal).sum() <= tol and self.safe.contains_point(xg):
            return xg, u
        return None

    def _hold_from(self, i: int, u: np.ndarray, steps: int):
        """The states of u held ``steps`` steps from node i, each recomputed alone (one model step per edge,
        exactly) and in the safe set, or None."""
        x, out = self.X[i], []
        for _ in range(steps):
            x = self.model.step(x, u)
            if not self.safe.contains_point(x):
                return None
            out.append(x)
        return np.array(out), u

    def extend_from(self, i: int, qz: np.ndarray, d_node: float, pos_only: bool = False):
        """``steer_from`` for any ``hold``: (states (t, n_x), u) -- the motion from node i toward qz, u held t
        steps (``hold``, or fewer where the motion would leave the safe set), the last state a new node with its
        reachable set -- or None."""
        if self.hold == 1:
            new = self.steer_from(i, qz, d_node, pos_only)
            return None if new is None else (new[0][None], new[1])
        k = self._take_nearest(i, qz, d_node, pos_only)
        return None if k is None else self._hold_from(i, self.grid[k].copy(), int(self.tk[i, k]))

    def _take_nearest(self, i: int, qz: np.ndarray, d_node: float, pos_only: bool) -> int | None:
        """The grid index of node i's unspent reachable point nearest qz (closer than ``d_node``), marked spent so
        no later sample re-adds it; None when there is none."""
        m = self._dims(pos_only)
        d = np.where(self.valid[i], np.abs(self.RZt[:m, i] - qz[:m, None]).sum(axis=0), np.inf)
        k = int(np.argmin(d))
        if not d[k] < d_node:
            return None
        self.valid[i, k] = False
        self.alive[i] = self.valid[i].any()
        self._bound(i)
        return k

    def goal_steps(self, i: int, goal: np.ndarray, tol: float):
        """``goal_step`` for any ``hold``: (states (t, n_x), u) reaching the goal position within ``tol`` from
        node i along one of its unspent held motions (the earliest step t), else None."""
        if self.hold == 1:
            hit = self.goal_step(i, goal, tol)
            return None if hit is None else (hit[0][None], hit[1])
        if np.maximum(np.maximum(self.glo[i] - goal, goal - self.ghi[i]), 0.0).sum() > tol:
            return None   # no held trajectory of node i comes near the goal
        (_, traj), ok = self._held(self.X[i])
        near = ok & self.valid[i][None] & (np.abs(traj - goal).sum(axis=2) <= tol)
        if not near.any():
            return None
        t, k = np.argwhere(near)[0]   # the earliest step (rows are steps)
        hit = self._hold_from(i, self.grid[k].copy(), int(t) + 1)
        if hit is None or np.abs(hit[0][-1, self.plane] - goal).sum() > tol:
            return None
        return hit


def tree_obstacles(scenario: Scenario) -> list[Box]:
    """The obstacles the tree keeps clear of: the plane boxes, or every one in full state when any is."""
    full = any(f is not None for f in scenario.full_obstacles)
    return scenario.state_obstacles() if full else scenario.obstacles


def start_room(scenario: Scenario) -> float:
    """``SafeSet.room`` of the scenario's start among the obstacles the planner keeps clear of."""
    return SafeSet(scenario.state_box, tree_obstacles(scenario), plane=tuple(scenario.plane)).room(scenario.start)


def plan(scenario: Scenario, model: ReluMLP, settings: PlannerSettings | None = None, *, seed: int = 0,
         progress: Callable[[int, float], None] | None = None,
         state_filter: Callable[[np.ndarray], np.ndarray] | None = None) -> PlanResult:
    """Grow the reachability-guided RRT from ``scenario.start`` until the goal is reachable, then Dijkstra.

    ``settings``: the resolved ``PlannerSettings`` (a system's platform gives them: its defaults, the map's
    ``[planner]`` table and the overrides; ``None`` = the generic defaults with the map's table).
    ``progress(n_nodes, elapsed_s)`` is called every 200 nodes.  ``state_filter(states (N, n_x)) -> (N,) bool``
    adds a validity test every tree node must pass (a platform's body test, for instance).
    Sampling uses a numpy Generator seeded with ``seed``, so runs are reproducible within one process.
    Raises ``PlanningError`` (with ``.partial``, the unsolved tree) when the goal is not reached within
    the time / node limits.
    """
    n_x, n_u = scenario.state_box.dim, scenario.control_box.dim
    model.check_io(n_x, n_u, where=model.name)
    st = settings if settings is not None else PlannerSettings().resolve(scenario.planner)
    P = tuple(scenario.plane)
    obstacles = tree_obstacles(scenario)
    safe = SafeSet(scenario.state_box, obstacles, st.clearance, state_filter, plane=P)
    if np.any(safe.lower > safe.upper):
        raise PlanningError(f"clearance {st.clearance} leaves no room inside the state box {scenario.state_box}")
    weights = tree_weights(scenario, model, st)
    goal_safe = SafeSet(scenario.state_box, obstacles, 0.0, state_filter, plane=P)
    tree = ReachTree(model, scenario.control_box, safe, goal_safe,
                     control_grid(scenario.control_box, st.grid), steer=st.steer, weights=weights, plane=P,
                     hold=st.hold)

    from .ompl_planner import ReachabilityGuidedRRT, simple_setup, solve_quietly  # OMPL only when planning

    # OMPL's validity is X_s = X minus the obstacles; the planner's clearance and filters apply to the tree
    # only (the start is exempt from them, and OMPL skips a start its checker rejects)
    valid = SafeSet(scenario.state_box, obstacles, plane=P)
    ss = simple_setup(scenario, model, valid.contains_point, st.goal_tolerance)
    si = ss.getSpaceInformation()
    planner = ReachabilityGuidedRRT(si, tree, np.random.default_rng(seed), progress, goal_bias=st.goal_bias,
                                    extend=st.extend, max_nodes=st.max_nodes)
    ss.setPlanner(planner)
    status, plan_s = solve_quietly(ss, float(st.time_limit))
    if status == "invalid_start":
        raise PlanningError(f"{scenario.name}: the start {scenario.start.tolist()} is outside X or in an obstacle")
    if planner.goal_node < 0 or status != "solved":
        why = "node limit" if tree.n >= st.max_nodes else "time limit"
        err = PlanningError(f"{scenario.name}: no path to the goal {scenario.goal.tolist()} after {plan_s:.1f} s, "
                            f"{tree.n} tree nodes, {planner.iterations} samples ({why} reached; is the goal "
                            f"cut off, or the clearance {st.clearance} too large for a passage?)")
        err.partial = _result(tree, -1, np.asarray(scenario.goal, float), plan_s, planner.iterations, st, seed)
        raise err
    return _result(tree, planner.goal_node, np.asarray(scenario.goal, float), plan_s, planner.iterations, st, seed)


def _result(tree: ReachTree, goal_node: int, goal: np.ndarray, plan_s: float, iterations: int,
            st: PlannerSettings, seed: int) -> PlanResult:
    n = tree.n
    nodes = tree.X[:n].copy()
    parents = tree.parent[:n].copy()
    child = np.arange(1, n)
    edges = np.stack([parents[child], child], axis=1) if n > 1 else np.zeros((0, 2), np.int64)
    controls = tree.ctrl[child].copy() if n > 1 else np.zeros((0, tree.n_u))
    solved = goal_node >= 0   # an unsolved (partial) result keeps the tree with the path [start]
    P = tree.plane
    path = dijkstra_path(n, edges, edge_weights_l1(nodes, edges, P), 0, goal_node)[0] if solved else [0]
    path = np.asarray(path, dtype=np.int64)
    return PlanResult(nodes=nodes, parents=parents, edges=edges, controls=controls, path=path,
                      reference=nodes[path[1:]].copy(), solved=solved, plan_s=plan_s, n_nodes=n, n_edges=len(edges),
                      path_length_l1=path_length_l1(nodes, path, P), iterations=iterations,
                      goal_error=float(np.abs(nodes[path[-1], P] - goal).sum()), seed=int(seed),
                      settings=dict(sorted({**st.to_dict(), "seed": int(seed)}.items())))
