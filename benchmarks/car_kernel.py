"""A lower bound of the car maze's viability kernel (issue 23's "kernel estimate beside it" for the car): the share of
free states (p_x, p_y, theta) from which the *true* kinematic car, with no noise and no model error, keeps its body
off every wall and inside X for ``--steps`` steps under one of a few simple policies.

Free and safe mean: outside every box of the guard's body-grown obstacles (``body.guard_obstacles``: the walls and
X's plane edges grown by the body's extent per heading bin; the set C is computed against the same boxes).  The
rollouts test them on a raster (``--cell`` m a side, the guard's heading bins), a cell blocked when it meets any box:
a larger obstacle set, so the share stays a lower bound.  Heading: with ``--periodic`` (the copy of the map with
``[bounds] periodic = [2]`` that C was tried on) theta wraps; without it leaving [-pi, pi] leaves X, so a policy must
keep theta inside and circles do not count.

Policies (v = 2 m/s, the car's slowest, its tightest circle: 7.3 m about the rear axle): steer delta_1 for j steps,
then delta_2 for the rest, delta in {-0.6, -0.3, 0, 0.3, 0.6} rad, j in {0, 10, 25, 50, 100, 150}; without the wrap
also a closed figure-eight after the first phase (one turn each way at the steering that turns once in exactly 280
steps, so the pose repeats every 560 steps).  A constant steering keeps the car on one circle for ever, so a state
that survives a turn after its first phase survives for good, as does one that survives a whole figure-eight: the
default --steps (150 + 560 + 10) covers both.  An estimate, not a proof: only the poses at the steps are checked.

Usage: python benchmarks/car_kernel.py [--map maps/car_maze.toml] [--n 4000] [--steps 720] [--periodic] [--cell 0.5]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rrtguard.systems import load_scenario, make_platform  # noqa: E402
from rrtguard.systems.car import CarKinematics  # noqa: E402

STEERS = (-0.6, -0.3, 0.0, 0.3, 0.6)
FIRST = (0, 10, 25, 50, 100, 150)
# a figure-eight that closes: the steering whose heading rate makes one turn in exactly 280 steps at v = 2 m/s
# (sin delta = 2 pi / 280 x l / (v dt)), one turn left, one turn right: the pose repeats every 560 steps
EIGHT_T = 280
EIGHT_STEER = float(np.arcsin(2 * np.pi / EIGHT_T * 5.0 / (2.0 * 0.1)))


def raster(boxes, X, cell, n_bins):
    """Blocked cells of a (p_x, p_y, heading-bin) grid over X: a cell meeting any box (closed) is blocked."""
    nx, ny = (np.ceil(X.width[:2] / cell).astype(int))
    grid = np.zeros((nx, ny, n_bins), bool)
    t0, tw = X.lower[2], X.width[2] / n_bins
    for b in boxes:
        i0, j0 = np.floor((b.lower[:2] - X.lower[:2]) / cell).astype(int)
        i1, j1 = np.floor((b.upper[:2] - X.lower[:2]) / cell).astype(int)
        k0 = int(np.floor((b.lower[2] - t0) / tw - 1e-9))
        k1 = int(np.floor((b.upper[2] - t0) / tw + 1e-9))
        grid[max(i0, 0):min(i1, nx - 1) + 1, max(j0, 0):min(j1, ny - 1) + 1, max(k0, 0):min(k1, n_bins - 1) + 1] = True
    return grid


def blocked(grid, X, cell, n_bins, x, periodic):
    th = x[:, 2]
    if periodic:
        th = X.lower[2] + np.mod(th - X.lower[2], X.width[2])
    out = (x[:, 0] < X.lower[0]) | (x[:, 0] > X.upper[0]) | (x[:, 1] < X.lower[1]) | (x[:, 1] > X.upper[1]) | \
        (th < X.lower[2]) | (th > X.upper[2])
    i = np.clip(((x[:, 0] - X.lower[0]) / cell).astype(int), 0, grid.shape[0] - 1)
    j = np.clip(((x[:, 1] - X.lower[1]) / cell).astype(int), 0, grid.shape[1] - 1)
    k = np.clip(((th - X.lower[2]) / (X.width[2] / n_bins)).astype(int), 0, n_bins - 1)
    return out | grid[i, j, k]


def policies(periodic, steps):
    for d1 in STEERS:
        for j in FIRST:
            for d2 in STEERS:
                yield f"{d1} x {j}, then {d2}", lambda k, d1=d1, j=j, d2=d2: d1 if k < j else d2
            if not periodic:
                for s in (-EIGHT_STEER, EIGHT_STEER):
                    yield (f"{d1} x {j}, then a figure-eight starting {'right' if s > 0 else 'left'}",
                           lambda k, d1=d1, j=j, s=s: d1 if k < j else (-s if ((k - j) // EIGHT_T) % 2 else s))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default="maps/car_maze.toml")
    ap.add_argument("--n", type=int, default=4000)
    ap.add_argument("--steps", type=int, default=720)
    ap.add_argument("--periodic", action="store_true")
    ap.add_argument("--cell", type=float, default=0.5)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    sc = load_scenario(ROOT / a.map if not Path(a.map).is_absolute() else a.map)
    p = make_platform(sc)
    X, boxes = sc.state_box, p.guard_obstacles
    n_bins = 36
    grid = raster(boxes, X, a.cell, n_bins)
    rng = np.random.default_rng(0)
    pts = X.sample(rng, 20 * a.n)
    lo = np.stack([b.lower for b in boxes])
    hi = np.stack([b.upper for b in boxes])
    free = np.ones(len(pts), bool)
    for s in range(0, len(pts), 2000):   # exactly free: outside every box
        q = pts[s:s + 2000, None, :]
        free[s:s + 2000] = ~np.any(np.all((q >= lo) & (q <= hi), axis=2), axis=1)
    pts = np.vstack([sc.start[None], pts[free][:a.n]])   # the map's start first, outside the share
    car = CarKinematics()
    viable = np.zeros(len(pts), bool)
    wins = {}
    for name, pol in policies(a.periodic, a.steps):
        idx = np.flatnonzero(~viable)
        if idx.size == 0:
            break
        x, alive = pts[idx].copy(), np.ones(idx.size, bool)
        for k in range(a.steps):
            live = np.flatnonzero(alive)
            if live.size == 0:
                break
            u = np.column_stack([np.full(live.size, 2.0), np.full(live.size, pol(k))])
            x[live] = car.step(x[live], u)
            alive[live] &= ~blocked(grid, X, a.cell, n_bins, x[live], a.periodic)
        viable[idx[alive]] = True
        if alive.any():
            wins[name] = int(alive.sum())
    print(f"{sc.path.stem}{' (theta wraps)' if a.periodic else ''}: kernel estimate {viable[1:].mean():.3f} of "
          f"{len(pts) - 1} free states ({a.steps} steps, v = 2 m/s, raster {a.cell} m x {n_bins} heading bins); the "
          f"start is {'viable' if viable[0] else 'not shown viable'}; {time.perf_counter() - t0:.0f} s")
    for name, n in sorted(wins.items(), key=lambda t: -t[1])[:6]:
        print(f"  {name}: {n}")


if __name__ == "__main__":
    main()
