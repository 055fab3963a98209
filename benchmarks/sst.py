"""SST (Li, Littlefield, Bekris 2016, "Asymptotically optimal sampling-based kinodynamic planning", Alg. 3-6) in
Python, as an ``ob.Planner``: a baseline for ``planner_compare.py`` only, not part of the library.

OMPL has SST in C++ (``oc.SST``), but its 2.0.1 Python bindings define no constructor for it ("no constructor
defined"), so this is our own implementation on the same propagator (the net's ``step``, one model step per
call) and the same validity (a ``SafeSet``'s ``contains_point``) as every other planner of the comparison.

Each iteration: sample a state q uniformly over X; **best-near selection** -- among the active nodes within
``delta_bn`` of q the one of least cost (model steps from the start), else the nearest active node; propagate a
uniformly random control of U for a uniformly random number of steps in [1, ``max_steps``], every step inside the
safe set; **witness pruning** -- the new node x_new is kept only if it is locally best: its nearest witness s
(within ``delta_s``; else x_new becomes a new witness) has no representative, or one of higher cost.  The beaten
representative becomes inactive, and inactive leaves are removed from the tree, recursively upward.  Distances
are l2 over the metric coordinates ``scale(x)`` (the same scaled coordinates as the RG-RRT's metric).  The search
stops at the first node in the goal region (feasibility, as for the other planners).
"""
from __future__ import annotations

import numpy as np
from ompl import base as ob


class PythonSST(ob.Planner):
    """SST with ``delta_bn`` (best-near radius), ``delta_s`` (witness radius), ``max_steps`` (propagation steps)
    in the metric coordinates.  ``goal(x) -> bool``; after ``solve``: ``path`` (list of states, one per model
    step, start first), ``n_nodes`` (nodes ever added), ``n_tree`` (nodes in the tree at the end)."""

    def __init__(self, si, model, control_box, safe, scale, goal, rng, delta_bn: float, delta_s: float,
                 max_steps: int = 10):
        super().__init__(si, "SST (Python)")
        self.model, self.U, self.safe, self.scale, self.goal, self.rng = model, control_box, safe, scale, goal, rng
        self.delta_bn, self.delta_s, self.max_steps = float(delta_bn), float(delta_s), int(max_steps)
        b = si.getStateSpace().getBounds()
        self.lo, self.hi = np.array(list(b.low)), np.array(list(b.high))
        self.path, self.n_nodes, self.n_tree = None, 0, 0

    def solve(self, ptc):
        pis = self.getPlannerInputStates()
        st = pis.nextStart()
        if st is None:
            return ob.PlannerStatus(ob.PlannerStatus.INVALID_START)
        n_x = self.lo.size
        x0 = np.array([st[m] for m in range(n_x)], dtype=np.float64)
        cap = 1024
        X, Z = np.zeros((cap, n_x)), np.zeros((cap, self.scale(x0).size))
        cost, parent = np.zeros(cap), -np.ones(cap, dtype=np.int64)
        seg = [None] * cap                      # the model states of the edge into each node (parent excluded)
        active, alive, children = np.zeros(cap, bool), np.zeros(cap, bool), np.zeros(cap, np.int64)
        X[0], Z[0], active[0], alive[0] = x0, self.scale(x0), True, True
        n = 1
        W, rep = np.zeros((cap, Z.shape[1])), -np.ones(cap, dtype=np.int64)   # witnesses and representatives
        W[0], rep[0], n_w = Z[0], 0, 1
        goal_node = -1 if not self.goal(x0) else 0
        while goal_node < 0 and not ptc():
            q = self.scale(self.rng.uniform(self.lo, self.hi))
            idx = np.flatnonzero(active[:n])
            d = np.sqrt(((Z[idx] - q) ** 2).sum(axis=1))
            near = d <= self.delta_bn
            i = int(idx[np.argmin(np.where(near, cost[idx], np.inf))] if near.any() else idx[np.argmin(d)])
            u = self.rng.uniform(self.U.lower, self.U.upper)
            steps, x = [], X[i]
            for _ in range(int(self.rng.integers(1, self.max_steps + 1))):
                x = self.model.step(x, u)
                if not self.safe.contains_point(x):
                    steps = []
                    break
                steps.append(x)
            if not steps:
                continue
            xn, zn, cn = steps[-1], self.scale(steps[-1]), cost[i] + len(steps)
            dw = np.sqrt(((W[:n_w] - zn) ** 2).sum(axis=1))
            w = int(np.argmin(dw))
            if dw[w] > self.delta_s:            # a new witness, its representative still to come
                if n_w == W.shape[0]:
                    W, rep = np.vstack([W, np.zeros_like(W)]), np.r_[rep, -np.ones(len(rep), np.int64)]
                W[n_w], rep[n_w], w = zn, -1, n_w
                n_w += 1
            peer = int(rep[w])
            if peer >= 0 and cost[peer] <= cn:  # not locally best: dropped
                continue
            if n == cap:
                cap *= 2
                X, Z = np.vstack([X, np.zeros_like(X)]), np.vstack([Z, np.zeros_like(Z)])
                cost, parent = np.r_[cost, np.zeros(n)], np.r_[parent, -np.ones(n, np.int64)]
                active, alive = np.r_[active, np.zeros(n, bool)], np.r_[alive, np.zeros(n, bool)]
                children, seg = np.r_[children, np.zeros(n, np.int64)], seg + [None] * n
            X[n], Z[n], cost[n], parent[n], seg[n] = xn, zn, cn, i, steps
            active[n], alive[n] = True, True
            children[i] += 1
            rep[w] = n
            self.n_nodes += 1
            if peer >= 0:                       # the beaten representative: inactive, pruned while a leaf
                active[peer] = False
                while peer >= 0 and not active[peer] and children[peer] == 0 and alive[peer]:
                    alive[peer] = False
                    p = int(parent[peer])
                    if p >= 0:
                        children[p] -= 1
                    peer = p
            if self.goal(xn):
                goal_node = n
            n += 1
        self.n_tree = int(alive[:n].sum())
        if goal_node < 0:
            return ob.PlannerStatus(False, False)
        chain = [goal_node]
        while parent[chain[-1]] >= 0:
            chain.append(int(parent[chain[-1]]))
        path = [X[0]]
        for k in reversed(chain[:-1]):
            path.extend(seg[k])
        self.path = np.array(path)
        return ob.PlannerStatus(True, False)

