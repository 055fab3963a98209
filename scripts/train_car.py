"""Train the car's 8-4 net and write the shipped model file (rrtguard/data/car_8_4.npz by default).

    nice .venv/bin/python scripts/train_car.py [--out FILE] [--samples N] [--epochs E] [--restarts R] [--seed S]

Prints the empirical train / test maxima and the rigorous eps_x bound (see rrtguard.learning.bound.bound_eps_x).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from rrtguard.learning import SHIPPED_MODEL, save_car_model, train_car_model
from rrtguard.systems import CarKinematics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "rrtguard" / "data" / SHIPPED_MODEL))
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--epochs", type=int, default=200)
    ap.add_argument("--restarts", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--grid", default="512,16,256", help="bound grid cells over (theta, v, delta)")
    a = ap.parse_args()
    t = time.time()
    res = train_car_model(CarKinematics(), n_train=a.samples, epochs=a.epochs, seed=a.seed, restarts=a.restarts,
                          bound_grid=tuple(int(g) for g in a.grid.split(",")))
    save_car_model(res, a.out)
    deg = lambda e: f"[{e[0]:.4f} m, {e[1]:.4f} m, {np.rad2deg(e[2]):.3f} deg]"
    print(f"wrote {a.out} in {time.time() - t:.0f} s")
    print(f"eps_x empirical train max {deg(res.eps_x_train)}, test max {deg(res.eps_x_test)}")
    print(f"eps_x rigorous bound      {deg(res.eps_x)}")
    print(json.dumps({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in res.info.items()}))


if __name__ == "__main__":
    main()
