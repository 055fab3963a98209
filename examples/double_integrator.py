"""Bring your own system: a planar double integrator, a network trained here, and the certified safety filter.

    python examples/double_integrator.py [--out runs/double_integrator.png]

x = (p_x, p_y, v_x, v_y), u = (a_x, a_y), x+ = A x + B (u - 0.3 v|v|) with dt = 0.1 (the true system, with
quadratic drag, unknown to the guard).  A small ReLU net is fitted to ~2k sampled transitions with PyTorch
(a few seconds); its error bound eps_x is the largest error on 20k fresh samples times a safety factor 1.5 --
an EMPIRICAL bound, not a proof (``rrtguard.learning.bound`` shows how the car's eps_x is made rigorous).
A nominal controller heads straight for a goal behind a wall (p_x >= 3); ``SafetyGuard.filter`` with a horizon
long enough to brake replaces each of its actions by the closest certified one. Prints the interventions, the
minimum clearance to the wall and the time per filtered step, and plots where the filter intervened.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from rrtguard import Box, SafetyGuard
from rrtguard.model import ReluMLP

DT = 0.1
A = np.eye(4)
A[0, 2] = A[1, 3] = DT
B = np.zeros((4, 2))
B[0, 0] = B[1, 1] = DT * DT / 2
B[2, 0] = B[3, 1] = DT
X = Box([-1.0, -1.0, -1.0, -1.0], [4.0, 1.5, 1.0, 1.0])
U = Box([-5.0, -5.0], [5.0, 5.0])
WALL = Box([3.0, -1.0, -1.0, -1.0], [4.0, 1.5, 1.0, 1.0])     # p_x >= 3, every velocity
EPS_U, EPS_Y = np.full(2, 0.05), np.full(4, 0.005)


DRAG = 0.3


def true_step(x, u):
    """The double integrator with quadratic drag a = u - DRAG v |v| (the net does not know it)."""
    a = u - DRAG * x[..., 2:] * np.abs(x[..., 2:])
    return x @ A.T + a @ B.T


def train(n: int = 2000, hidden: int = 8, epochs: int = 400, seed: int = 0) -> ReluMLP:
    """Least squares for the affine part L z + l, then one hidden ReLU layer on the (normalised) residual;
    the affine part enters the net exactly through pass-through neurons ReLU(z + c) - c (stable on X x U,
    so they cost the guard no binaries)."""
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    z = np.hstack([X.sample(rng, n), U.sample(rng, n)])
    target = true_step(z[:, :4], z[:, 4:])
    Z1 = np.hstack([z, np.ones((n, 1))])
    L = np.linalg.lstsq(Z1, target, rcond=None)[0].T              # (4, 7): [L | l]
    res = target - Z1 @ L.T
    scale = np.maximum(res.std(axis=0), 1e-12)
    net = torch.nn.Sequential(torch.nn.Linear(6, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, 4)).double()
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    zt, yt = torch.from_numpy(z), torch.from_numpy(res / scale)
    for _ in range(epochs):
        opt.zero_grad()
        loss = torch.mean((net(zt) - yt) ** 2)
        loss.backward()
        opt.step()
    (W1, b1), (W2, b2) = [(m.weight.detach().numpy(), m.bias.detach().numpy()) for m in net if hasattr(m, "weight")]
    W2, b2 = W2 * scale[:, None], b2 * scale
    c = 50.0 * np.ones(6)
    Lz, l0 = L[:, :6], L[:, 6]
    return ReluMLP([(np.vstack([W1, np.eye(6)]), np.r_[b1, c]), (np.hstack([W2, Lz]), b2 + l0 - Lz @ c)],
                   name="double integrator (trained)")


def empirical_eps_x(model: ReluMLP, n: int = 20_000, factor: float = 1.5, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x, u = X.sample(rng, n), U.sample(rng, n)
    return factor * np.max(np.abs(model.step(x, u) - true_step(x, u)), axis=0)


GOAL = np.array([3.5, 0.5])


def nominal(x, goal=GOAL):
    """A PD controller toward a goal behind the wall: it drives straight into it."""
    return np.clip(4.0 * (goal - x[:2]) - 3.0 * x[2:], U.lower + EPS_U, U.upper - EPS_U)


def run(guard, eps_x, steps: int = 80, seed: int = 0):
    rng = np.random.default_rng(seed)
    x = np.array([0.0, 0.0, 0.0, 0.0])
    xs, hits, ms, clear = [x], [], [], np.inf
    for k in range(steps):
        y = x + rng.uniform(-EPS_Y, EPS_Y)
        u_nom = nominal(y)
        t0 = time.perf_counter()
        res = guard.filter(y, EPS_Y, u_nom)
        ms.append((time.perf_counter() - t0) * 1e3)
        if not res.ok:
            raise RuntimeError(f"step {k}: no certified control ({res.status}: {res.message})")
        if np.max(np.abs(res.u - u_nom)) > 1e-4:
            hits.append(x[:2])
        u = U.clip_point(res.u + rng.uniform(-EPS_U, EPS_U))
        x = true_step(x, u)
        assert res.box.contains(x), "the true next state left its certified box: eps_x was too small"
        clear = min(clear, WALL.lower[0] - x[0])
        xs.append(x)
    return np.array(xs), np.array(hits).reshape(-1, 2), np.array(ms), clear


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/double_integrator.png")
    ap.add_argument("--horizon", type=int, default=3)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    model = train()
    eps_x = empirical_eps_x(model)
    print(f"trained {model} in {time.perf_counter() - t0:.1f} s; eps_x (EMPIRICAL: 1.5 x the max error on 20k "
          f"samples, not a proof) = {np.round(eps_x, 5).tolist()}")
    guard = SafetyGuard(model, X, U, eps_x, EPS_U, [WALL], horizon=args.horizon)
    xs, hits, ms, clear = run(guard, eps_x)
    print(f"{len(xs) - 1} steps, horizon {args.horizon}: {len(hits)} interventions, min clearance to the wall "
          f"{clear:.4f} m, {np.median(ms):.1f} ms median / {np.max(ms):.1f} ms max per filtered step")
    plot(xs, hits, args.out)
    print(f"wrote {args.out}")


def plot(xs, hits, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from pathlib import Path

    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.add_patch(plt.Rectangle((3.0, -1.0), 1.0, 2.5, color="#f4a261", label="wall"))
    ax.plot(xs[:, 0], xs[:, 1], "-", color="#1d4ed8", lw=1, label="true path (filtered)")
    ax.plot(hits[:, 0], hits[:, 1], "x", color="#d62828", ms=4, label="filter intervened")
    ax.plot([3.5], [0.5], "*", color="#e63946", ms=12, label="nominal goal (behind the wall)")
    ax.set(xlim=(-1, 4), ylim=(-1, 1.5), aspect="equal", xlabel="$p_x$", ylabel="$p_y$")
    ax.legend(fontsize=7, loc="lower left")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")


if __name__ == "__main__":
    main()
