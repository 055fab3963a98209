"""rrtguard.fit against a plain MLP of the same size, on data from two known systems.

For each system: N transitions sampled uniformly over X x U; ``rrtguard.fit`` (affine part on pass-through neurons +
a ReLU residual, hidden 16,16) and a plain MLP n_in-16-16-n_x (inputs and outputs normalised, folded in; Adam, the
same number of steps, MSE then the p-norm phase, its own learning rate 1e-2 one-cycle) -- both given eps_x the same
way (held-out max x 1.5, the factor of the README's figures; rrtguard.fit now defaults to 2). Prints the training
time, eps_x, the error on 20k fresh samples, and the width of interval boxes propagated 3 steps from a box of half-
width 0.01 around a state (the control fixed; box_{k+1} = interval image of box_k x {u}, grown by eps_x) -- what the
guard's certified boxes grow like.

    .venv/bin/python benchmarks/fit_compare.py [--n 4000] [--steps 4000]

"""
from __future__ import annotations

import argparse
import time

import numpy as np

from rrtguard.boxes import Box
from rrtguard.learning.fit import fit_result
from rrtguard.learning.training import max_error_loss
from rrtguard.model import ReluMLP

DT = 0.1


def drag_di(x, u):
    """Planar double integrator with quadratic drag a = u - 0.3 v|v| (examples/double_integrator.py)."""
    v = x[:, 2:]
    a = u - 0.3 * v * np.abs(v)
    return np.hstack([x[:, :2] + DT * v + DT * DT / 2 * a, v + DT * a])


def unicycle(x, u):
    """Unicycle with speed: x = (p_x, p_y, theta, v), u = (omega, a)."""
    th, v = x[:, 2], x[:, 3]
    return np.stack([x[:, 0] + DT * v * np.cos(th), x[:, 1] + DT * v * np.sin(th), th + DT * u[:, 0],
                     v + DT * u[:, 1]], axis=1)


SYSTEMS = {
    "double integrator + drag": (drag_di, Box([-1, -1, -1, -1], [4, 1.5, 1, 1]), Box([-5, -5], [5, 5])),
    "unicycle with speed": (unicycle, Box([0, 0, -np.pi, 0], [10, 10, np.pi, 1]), Box([-1, -1], [1, 1])),
}


def plain_mlp(x, u, xn, hidden, steps, seed, val_frac=0.2, factor=1.5):
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    z = np.hstack([x, u])
    perm = rng.permutation(len(z))
    n_val = int(round(val_frac * len(z)))
    val, tr = perm[:n_val], perm[n_val:]
    zm, zs = z[tr].mean(0), z[tr].std(0) + 1e-12
    ym, ys = xn[tr].mean(0), xn[tr].std(0) + 1e-12
    sizes = (z.shape[1],) + tuple(hidden) + (x.shape[1],)
    mods = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        mods += [torch.nn.Linear(a, b).double(), torch.nn.ReLU()]
    net = torch.nn.Sequential(*mods[:-1])
    s = torch.as_tensor((z[tr] - zm) / zs)
    y = torch.as_tensor((xn[tr] - ym) / ys)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=1e-2, total_steps=steps, pct_start=0.1)
    batch = min(1024, len(s))
    for it in range(steps):
        idx = torch.randint(0, len(s), (batch,))
        err = net(s[idx]) - y[idx]
        if it < 0.6 * steps:
            loss = (err ** 2).mean()
        else:
            loss = max_error_loss(err, 8)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    layers = [(m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy()) for m in lin]
    W0, b0 = layers[0]
    layers[0] = (W0 / zs, b0 - (W0 / zs) @ zm)            # fold the input normalisation
    Wk, bk = layers[-1]
    layers[-1] = (ys[:, None] * Wk, ys * bk + ym)          # and the output's
    model = ReluMLP(layers, name="plain MLP")
    eps = factor * np.abs(model.step(x[val], u[val]) - xn[val]).max(0)
    return model, eps


def box_growth(model: ReluMLP, eps_x, x0, u, steps=3, r=0.01) -> list[float]:
    lo, hi = x0 - r, x0 + r
    widths = [float(np.max(hi - lo))]
    for _ in range(steps):
        lo, hi = model.interval_bounds(np.r_[lo, u], np.r_[hi, u]).output
        lo, hi = lo - eps_x, hi + eps_x
        widths.append(float(np.max(hi - lo)))
    return widths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4000)
    ap.add_argument("--steps", type=int, default=4000)
    args = ap.parse_args()
    for name, (f, X, U) in SYSTEMS.items():
        rng = np.random.default_rng(0)
        x, u = X.sample(rng, args.n), U.sample(rng, args.n)
        xn = f(x, u)
        xt, ut = X.sample(rng, 20_000), U.sample(rng, 20_000)
        t0 = time.perf_counter()
        r = fit_result(x, u, xn, (16, 16), steps=args.steps, seed=0, safety_factor=1.5)
        t_fit = time.perf_counter() - t0
        t0 = time.perf_counter()
        plain, eps_plain = plain_mlp(x, u, xn, (16, 16), args.steps, 0)
        t_plain = time.perf_counter() - t0
        x0, u0 = X.center, U.center + 0.3 * U.half_width
        print(f"\n{name}: {args.n} transitions, {args.steps} steps")
        runs = (("rrtguard.fit", r.model, r.eps_x, t_fit), ("plain MLP", plain, eps_plain, t_plain))
        for label, model, eps, t in runs:
            fresh = np.abs(model.step(xt, ut) - f(xt, ut)).max(0)
            w = box_growth(model, eps, x0, u0)
            ok = "<= eps_x" if np.all(fresh <= eps) else "> eps_x!"
            grow = ' -> '.join(f'{v:.3g}' for v in w)
            print(f"  {label:13s} {str(model):22s} train {t:6.1f} s  eps_x {np.array2string(eps, precision=4)}  "
                  f"fresh max {np.array2string(fresh, precision=4)} {ok}  box width {grow}")


if __name__ == "__main__":
    main()
