"""Lever 5 of issue 23 on the cart-pole, as a measurement (a prototype, *not sound*): linear feedback on the measured
centre and the set of estimates it keeps inside X and U for good under worst-case noise.

Linearise the map's net at the upright state (finite differences: x+ ~ f0 + A x + B u), take an LQR gain K, and
follow the guard's estimate y^ (the measured centre) under u = K y^:

    y^_{j+1} = A_cl y^_j + d_j + e_{j+1},   A_cl = A + B K,   |d_j| <= |A| eps_y + |B| eps_u + eps_x,   |e| <= eps_y

(d: the measured box's interval image about its centre plus model error, e: the next measurement). Its worst-case
spread after j steps is s_j = sum_{i<j} |A_cl^i| (|d| + eps_y) per dimension (the l1 gain of the closed loop), and
the set kept for good is the polytope {y^ : |A_cl^j y^| + s_j + eps_y <= X's half-widths and |K A_cl^j y^| + s_j^u +
eps_u <= 10 N for every j} (a maximal robust positively invariant set of the linear loop, sampled). Printed:
per noise scaling the best gain of a small search (the largest s_inf / X half-width, lower is better), the set's
sampled volume fraction of X, and rollouts from states of the set with the net plus model error at the corners and
with Gymnasium's own step as the true system (measurements and actuator noise at the corners of their boxes).

What it leaves out (why it is a prototype): the net's nonlinearity over the set -- printed as its sampled distance
from the linearisation over X x U, and the set recomputed with that distance added to eps_x (a global remainder; a
sound version needs it bounded, not sampled) --, outward rounding, and the guard side (a certified box inside a
polytope is a linear constraint, not yet a tier).

    python benchmarks/cartpole_mrpi.py [--rollouts 300] [--steps 1000]
"""
from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

import numpy as np
import scipy.linalg

from rrtguard.io import load_model

ROOT = Path(__file__).resolve().parent.parent
HI = np.array([2.4, 2.0, 0.21, 1.5])            # maps/cartpole.toml: X symmetric about the upright state
EX = np.array([2.41e-06, 0.000303, 1.85e-05, 0.00246])
EY = np.array([0.005, 0.01, 0.001, 0.005])
EU, U_MAX = 0.1, 10.0
GAINS = [((a, b, 1, d), r) for a in (0.3, 1, 3, 10) for b in (0.03, 0.1, 0.3, 1) for d in (0.1, 1, 10)
         for r in (0.003, 0.01, 0.1, 1)]


def linearise(net):
    h, x0, u0 = 1e-5, np.zeros((1, 4)), np.zeros((1, 1))
    f0 = net.step(x0, u0)[0]
    A = np.stack([(net.step(h * e[None], u0)[0] - f0) / h for e in np.eye(4)], 1)
    B = ((net.step(x0, np.full((1, 1), h))[0] - f0) / h)[:, None]
    return A, B


def lqr(A, B, q, r):
    Q, R = np.diag(np.array(q) / HI ** 2), np.array([[r / U_MAX ** 2]])
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def spread(A, B, K, ey, steps=2000, ex=EX):
    """Per step j: the powers A_cl^j and the worst-case spreads s_j (state) and s_j^u (control), j = 0..steps-1."""
    Acl, noise = A + B @ K, np.abs(A) @ ey + np.abs(B).ravel() * EU + ex + ey
    M, sx, su = np.eye(4), np.zeros(4), 0.0
    for _ in range(steps):
        yield M, sx.copy(), su
        sx, su, M = sx + np.abs(M) @ noise, su + (np.abs(K @ M) @ noise).item(), Acl @ M


def spread_ratio(A, B, K, ey):
    """The worst-case spread for good over X's half-width, worst dimension (the control's over U's with it)."""
    *_, (_, sx, su) = spread(A, B, K, ey)
    return max((sx / HI).max(), (su + EU) / U_MAX)


def best_gain(A, B, ey):
    """The gain of ``GAINS`` whose spread ratio is least, and that ratio."""
    return min(((g, spread_ratio(A, B, lqr(A, B, *g), ey)) for g in GAINS), key=lambda t: t[1])


def kept(A, B, K, ey, pts, ex=EX):
    ok = np.ones(len(pts), bool)
    for M, sx, su in spread(A, B, K, ey, 1500, ex):
        ok &= (np.abs(pts @ M.T) + sx + ey <= HI).all(1) & (np.abs(pts @ (K @ M).T).ravel() + su + EU <= U_MAX)
    return ok


def linearisation_gap(net, A, B, states, rng):
    """The net's largest distance from its linearisation over sampled states and controls (all of U): what a sound
    version would have to add to the noise, bounded instead of sampled."""
    u = rng.uniform(-U_MAX, U_MAX, (len(states), 1))
    f0 = net.step(np.zeros((1, 4)), np.zeros((1, 1)))[0]
    return np.abs(net.step(states, u) - (f0 + states @ A.T + u @ B.T)).max(0)


def rollouts(net, K, starts, steps, rng, gym_step=None):
    left = 0
    for x in starts:
        x = x.copy()
        for _ in range(steps):
            u = np.clip(K @ (x + EY * rng.choice([-1, 1], 4)), -U_MAX, U_MAX)
            ua = np.clip(u + EU * rng.choice([-1, 1]), -U_MAX, U_MAX)
            x = gym_step(x, ua) if gym_step else net.step(x[None], ua[None])[0] + EX * rng.choice([-1, 1], 4)
            if (np.abs(x) > HI).any():
                left += 1
                break
    return left


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rollouts", type=int, default=300)
    ap.add_argument("--steps", type=int, default=1000)
    a = ap.parse_args()
    net = load_model(ROOT / "maps" / "cartpole.npz")
    A, B = linearise(net)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-HI, HI, (400_000, 4))
    gap = linearisation_gap(net, A, B, pts, rng)   # over all of X x U: the loop stays in X
    print(f"the net's distance from its linearisation over X x U (sampled): {np.array2string(gap, precision=5)}\n")
    print("| eps_y | gain (Q weights, R) | s_inf / X half-width, worst dim | set, linearised | set, that distance "
          "added to eps_x |\n|---|---|---|---|---|")
    sets = {}
    for scale in (1.0, 0.5):
        best, _ = best_gain(A, B, EY * scale)
        for g in (best, ((1, 1, 1, 1), 0.01)):
            K = lqr(A, B, *g)
            ok = kept(A, B, K, EY * scale, pts)
            sets.setdefault(scale, (K, pts[ok]))
            with_gap = kept(A, B, K, EY * scale, pts, EX + gap).mean()
            print(f"| x {scale} | {g[0]}, {g[1]} | {spread_ratio(A, B, K, EY * scale):.3f} | {ok.mean():.4f} | "
                  f"{with_gap:.4f} |", flush=True)
    K, inside = sets[1.0]
    starts = inside[: a.rollouts]
    spec = importlib.util.spec_from_file_location("cartpole_gym", ROOT / "maps" / "cartpole_gym.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for name, step in (("the net, model error at the corners", None), ("Gymnasium's step", mod.step)):
        n = rollouts(net, K, starts, a.steps, rng, step)
        print(f"map's eps_y, {len(starts)} starts in the set x {a.steps} steps, {name}: {n} left X")


if __name__ == "__main__":
    main()
