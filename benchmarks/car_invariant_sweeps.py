"""The car maze's cell recursion sweep by sweep (issue 23: where its set erodes, and what erodes it).

The map is ``maps/car_maze.toml`` with the heading wrapped (``invariant_obstacles.car_maze``), on uniform cells, with
witnesses of ``--steps`` steps over 3 x 3 grid controls. It prints the cells left in C after each sweep of
``Recursion.run``, until the fixed point or ``--sweeps``. It is the search alone: no re-check, no file. It is meant for
what-ifs such as ``--eps-y 0,0,0``, or a model file whose eps_x was scaled. The sets that ``rrtguard invariant``
writes are the ones to use. The car's nets pass the state through, so the boxes come from their increment table
(``rrtguard.control.increments``), as in ``rrtguard invariant``; ``--model rrtguard/data/car_pwl.npz --cells 81,81,58``
reaches its fixed point.

    python benchmarks/car_invariant_sweeps.py [--model rrtguard/data/car_8_4.npz] [--cells 54,54,39] [--steps 10]
        [--eps-y 0.1,0.1,0.012] [--hull measured|in-c] [--sweeps 80]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from invariant_obstacles import car_maze  # noqa: E402

from rrtguard.control.invariant_cells import Cells  # noqa: E402
from rrtguard.control.invariant_compute import Recursion, control_grid  # noqa: E402
from rrtguard.control.invariant_image import Images  # noqa: E402
from rrtguard.io import load_model_with_extras, model_eps_x  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT / "rrtguard" / "data" / "car_8_4.npz"))
    ap.add_argument("--cells", default="54,54,39")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--eps-y", default="0.1,0.1,0.012", help="the localizer's largest per-step bound, two runs")
    ap.add_argument("--hull", choices=("measured", "in-c"), default="measured")
    ap.add_argument("--sweeps", type=int, default=80)
    a = ap.parse_args()
    sc, pf, obs_lo, obs_hi = car_maze()
    model, extras = load_model_with_extras(a.model)
    eps_x = model_eps_x(a.model, extras, sc.state_box)
    eps_y = np.array([float(v) for v in a.eps_y.split(",")])
    base = [int(c) for c in a.cells.split(",")]
    img = Images(model, sc.state_box, sc.control_box, eps_x, pf.eps_u, periodic=(2,))
    rec = Recursion(img, Cells(sc.state_box, base, periodic=(2,)), eps_y, obs_lo, obs_hi,
                    control_grid(sc.control_box, [3, 3]), a.steps, 4e-5, max_iter=1,
                    hull="in C" if a.hull == "in-c" else "measured")
    print(f"{a.model}: eps_x {np.round(eps_x, 5).tolist()}, eps_y {eps_y.tolist()}, {' x '.join(map(str, base))} "
          f"cells, k = {a.steps}, hulls {a.hull}; {int(rec.alive.sum()):,} free of {len(rec.cells):,}")
    t0 = time.perf_counter()
    for sweep in range(1, a.sweeps + 1):
        rec.max_iter, rec.stopped = sweep, False
        rec.run()
        print(f"sweep {sweep:3d}: {int(rec.alive.sum()):7,} cells in C, {time.perf_counter() - t0:7.1f} s", flush=True)
        if not rec.stopped:
            print(f"fixed point: {int(rec.alive.sum()):,} cells")
            return
    print(f"stopped after {a.sweeps} sweeps, still shrinking")


if __name__ == "__main__":
    main()
