"""Build the hand-built car net (rrtguard.learning.car_pwl) and write it as a car model file with its rigorous eps_x.

    .venv/bin/python scripts/build_car_pwl.py --out car_pwl.npz [--h-angle 0.15] [--h-delta 0.2] [--h-square 0.5]
        [--grid 256,8,64]

The file is read like the shipped 8-4 net's: ``rrtguard plan-and-track maps/car_maze.toml --model car_pwl.npz``,
``rrtguard invariant ... --model car_pwl.npz``.  Prints the net's size, the empirical maximum over 10^6 samples of X x U
and the rigorous bound (``bound_eps_x``), beside the shipped net's.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from rrtguard.learning import bound_eps_x, empirical_error, shipped_car_eps_x
from rrtguard.learning.car_pwl import a_priori_error, car_pwl_net
from rrtguard.systems import CarKinematics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--h-angle", type=float, default=0.15, help="node step of cos, sin on theta +- delta [rad]")
    ap.add_argument("--h-delta", type=float, default=0.2, help="node step of sin on delta [rad]")
    ap.add_argument("--h-square", type=float, default=0.5, help="node step of the squares in the products")
    ap.add_argument("--grid", default="256,8,64", help="bound grid cells over (theta, v, delta), each halved once "
                    "where a neuron is unstable")
    a = ap.parse_args()
    car = CarKinematics()
    t = time.time()
    try:
        parts = a.grid.split(",")
        if len(parts) != 3 or not all(p.strip().isdigit() and int(p) >= 1 for p in parts):
            raise ValueError(f"--grid must be three positive integers, got {a.grid!r}")
        grid = tuple(int(p) for p in parts)
        net = car_pwl_net(car, a.h_angle, a.h_delta, a.h_square)
    except ValueError as exc:   # one line, exit 2, nothing written
        print(f"build_car_pwl: {exc}", file=sys.stderr)
        sys.exit(2)
    emp = empirical_error(net, car, 1_000_000, np.random.default_rng(0))
    eps, info = bound_eps_x(net, car, grid=grid, max_depth=1, progress=True)
    net.save(a.out, eps_x=eps, eps_x_empirical_test=emp)
    fmt = lambda e: f"[{e[0]:.4f} m, {e[1]:.4f} m, {e[2]:.5f} rad]"   # noqa: E731
    print(f"wrote {a.out} ({net.name}) in {time.time() - t:.0f} s")
    prior = a_priori_error(car, a.h_angle, a.h_delta, a.h_square)
    print(f"eps_x empirical max {fmt(emp)}, a-priori bound {fmt(prior)} (real arithmetic, not used)")
    print(f"eps_x rigorous bound {fmt(eps)}; the shipped 8-4 net's {fmt(shipped_car_eps_x())}")
    print({k: v for k, v in info.items() if k != "vertex_max"})


if __name__ == "__main__":
    main()
