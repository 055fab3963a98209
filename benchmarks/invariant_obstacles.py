"""The invariant search's obstacle test on the car maze, side by side in one run.

- All pairs: every box against every obstacle. This is how ``Images.safe`` tested before, and how it still tests
  up to 16 obstacles.
- Grouped (``Images._clear``): the boxes are sorted into nearby groups, and each group is tested only against the
  obstacles within s of its hull.

The car's obstacles are its 252 heading-binned body boxes, 756 with their periodic copies. The heading wraps (a copy
of ``maps/car_maze.toml`` with ``[bounds] periodic = [2]``).

1. One call: batches of 4,096 boxes of real witness chains (Y^(c) of 36 x 36 x 26 cells, 1-10 steps of random grid
   controls), ms per call (median / p90 / max), and whether the two answers agree on every box.
2. The whole fixed point (``Recursion.run``, 12 x 12 x 9 cells, k = 10, 3 x 3 controls) with each test: seconds,
   cells kept.

    python benchmarks/invariant_obstacles.py [--batches 30] [--cells 12,12,9]
"""
from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rrtguard.control import invariant_image  # noqa: E402
from rrtguard.control.invariant_cells import Cells  # noqa: E402
from rrtguard.control.invariant_compute import Recursion, control_grid, measured_hulls  # noqa: E402
from rrtguard.control.invariant_image import Images  # noqa: E402
from rrtguard.systems import load_scenario, make_platform  # noqa: E402

EPS_Y = np.array([0.3, 0.3, 0.01])


class all_pairs:   # noqa: N801 -- a context, read as a mode: `with all_pairs(): ...`
    """The test as it was, one pass over the boxes per obstacle copy: ``Images._clear``'s own path for few obstacles,
    taken for any number while the context is open."""

    def __enter__(self):
        self.few, invariant_image._FEW = invariant_image._FEW, 10**9

    def __exit__(self, *exc):
        invariant_image._FEW = self.few


def car_maze():
    text = (ROOT / "maps" / "car_maze.toml").read_text()
    text = text.replace("state_upper   = [50.0, 50.0, 3.141592653589793]\n",
                        "state_upper   = [50.0, 50.0, 3.141592653589793]\nperiodic = [2]\n", 1)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "car_maze_periodic.toml"
        path.write_text(text)
        sc = load_scenario(path)
    assert sc.periodic == (2,), "the map copy did not take periodic = [2]"
    pf = make_platform(sc)
    lo = np.array([o.lower for o in pf.guard_obstacles])
    hi = np.array([o.upper for o in pf.guard_obstacles])
    return sc, pf, lo, hi


def ms(v):
    v = 1e3 * np.asarray(v)
    return f"{np.median(v):8.2f} {np.percentile(v, 90):8.2f} {v.max():8.2f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=30)
    ap.add_argument("--cells", default="12,12,9")
    a = ap.parse_args()
    sc, pf, obs_lo, obs_hi = car_maze()
    s = 4e-5
    img = Images(pf.model, sc.state_box, sc.control_box, pf.eps_x, pf.eps_u, periodic=(2,))
    u_grid = control_grid(sc.control_box, [3, 3])
    img.use_grid(u_grid)
    print(f"car maze, heading wrapped: {len(obs_lo)} body boxes ({3 * len(obs_lo)} with their periodic copies)")

    rng = np.random.default_rng(0)
    cells = Cells(sc.state_box, [36, 36, 26], periodic=(2,))
    ylo, yhi = measured_hulls(cells, EPS_Y)
    t_old, t_new, agree, total, clear = [], [], 0, 0, 0
    for _ in range(a.batches):
        pick = rng.integers(0, len(cells), 4096)
        lo, hi = ylo[:, pick], yhi[:, pick]
        for _ in range(int(rng.integers(1, 11))):
            lo, hi = img.image(lo, hi, rng.integers(0, len(u_grid), 4096))
        t = time.perf_counter()
        with all_pairs():
            old = img._clear(lo, hi, obs_lo, obs_hi, s)
        t_old.append(time.perf_counter() - t)
        t = time.perf_counter()
        new = img._clear(lo, hi, obs_lo, obs_hi, s)
        t_new.append(time.perf_counter() - t)
        agree += int((old == new).sum())
        total += old.size
        clear += int(new.sum())
    print(f"\n1. one call, 4,096 chain boxes, {a.batches} batches: ms median / p90 / max")
    print(f"   all pairs {ms(t_old)}")
    print(f"   grouped   {ms(t_new)}")
    print(f"   same answer on {agree:,} of {total:,} boxes ({clear:,} clear)")

    base = [int(c) for c in a.cells.split(",")]
    print(f"\n2. the fixed point, {' x '.join(map(str, base))} cells, k = 10, 3 x 3 controls")
    for name, mode in (("all pairs", all_pairs), ("grouped", contextlib.nullcontext)):
        with mode():
            img2 = Images(pf.model, sc.state_box, sc.control_box, pf.eps_x, pf.eps_u, periodic=(2,))
            rec = Recursion(img2, Cells(sc.state_box, base, periodic=(2,)), EPS_Y, obs_lo, obs_hi, u_grid, 10, s)
            t = time.perf_counter()
            rec.run()
            dt = time.perf_counter() - t
        print(f"   {name:9s} {dt:8.1f} s, {int(rec.alive.sum()):,} of {len(rec.cells):,} cells kept, "
              f"{rec.iterations} iterations")


if __name__ == "__main__":
    main()
