"""The theorem's policy on the car maze's k-step set, on the true kinematic car (README, "The car maze").

    python benchmarks/car_maze_theorem.py SET.npz [--model rrtguard/data/car_pwl.npz] [--starts 10] [--steps 300]

SET.npz: from ``rrtguard invariant maps/car_maze_wrapped.toml --model rrtguard/data/car_pwl.npz --eps-y 0.1,0.1,0.012
--cells 81,81,58 --levels 0 --steps 10 --controls 3,3``.  From states sampled in C: measurements anywhere within
eps_y (uniform, then at the corners), the true car (``CarKinematics``), the heading wrapped; ``WitnessPolicy`` with
the project's certificate.  Prints the counts of ``tests/invariant_rollouts.py`` per noise mode.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from invariant_obstacles import car_maze  # noqa: E402
from invariant_rollouts import rollouts  # noqa: E402

from rrtguard.boxes import Box  # noqa: E402
from rrtguard.control.invariant import InvariantSet  # noqa: E402
from rrtguard.io import load_model_with_extras, model_eps_x  # noqa: E402
from rrtguard.periodic import wrap_point  # noqa: E402
from rrtguard.systems import CarKinematics  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("set")
    ap.add_argument("--model", default=str(ROOT / "rrtguard" / "data" / "car_pwl.npz"))
    ap.add_argument("--starts", type=int, default=10)
    ap.add_argument("--steps", type=int, default=300)
    a = ap.parse_args()
    sc, pf, lo, hi = car_maze()
    model, extras = load_model_with_extras(a.model)
    ex = model_eps_x(a.model, extras, sc.state_box)
    C = InvariantSet.load(a.set)
    obs = [Box(p, q) for p, q in zip(lo, hi, strict=True)]
    car = CarKinematics()
    for mode, seed in (("uniform", 1), ("corners", 2)):
        t = time.time()
        out = rollouts(C, model, sc.state_box, sc.control_box, ex, pf.eps_u, C.eps_y, obs, np.random.default_rng(seed),
                       a.starts, a.steps, mode=mode, truth=lambda x, u, wx: car.step(x, u),
                       wrap=lambda x: wrap_point(x, sc.state_box, (2,)))
        print(f"{mode}: {out} ({time.time() - t:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
