"""Random guard problems shared by the guard tests (helpers only, no tests): small ReLU nets, boxes,
obstacles, measurements, and samples of true next states."""
from __future__ import annotations

import numpy as np

from rrtguard.boxes import Box
from rrtguard.model import ReluMLP


def random_net(rng: np.random.Generator, n_x: int, n_u: int, hidden: list[int]) -> ReluMLP:
    """A random ReLU net (weights ~ N(0, 1/fan_in)), outputs of order 1 on the boxes below."""
    sizes = [n_x + n_u] + hidden + [n_x]
    layers = []
    for i in range(len(sizes) - 1):
        W = rng.normal(0.0, 1.0 / np.sqrt(sizes[i]), size=(sizes[i + 1], sizes[i]))
        b = rng.normal(0.0, 0.5, size=sizes[i + 1])
        layers.append((W, b))
    return ReluMLP(layers)


def random_problem(seed: int, n_x: int = 2, hidden=(4,), n_obs: int = 3):
    rng = np.random.default_rng(seed)
    n_u = 2
    model = random_net(rng, n_x, n_u, list(hidden))
    X = Box(-3 * np.ones(n_x), 3 * np.ones(n_x))
    U = Box(-np.ones(n_u), np.ones(n_u))
    eps_x = rng.uniform(0, 0.05, n_x)
    eps_u = rng.uniform(0, 0.1, n_u)
    y = rng.uniform(-2.5, 2.5, n_x)
    # obstacles near the next states the net can reach from y, so they constrain the MILP
    reach = model.forward(np.r_[y, np.zeros(n_u)])
    obstacles = []
    for k in range(n_obs):
        c = rng.uniform(-2.5, 2.5, n_x) if k % 2 else reach + rng.uniform(-1.0, 1.0, n_x)
        r = rng.uniform(0.05, 0.6, n_x)
        lo, hi = np.clip(c - r, -3, 3), np.clip(c + r, -3, 3)
        obstacles.append(Box(np.minimum(lo, hi), np.maximum(lo, hi)))
    eps_y = rng.uniform(0, 0.1, n_x)
    x_ref = rng.uniform(-3, 3, n_x)
    return dict(model=model, X=X, U=U, eps_x=eps_x, eps_u=eps_u, obstacles=obstacles, y=y, eps_y=eps_y,
                x_ref=x_ref)


def make_guard(p, **kw):
    from rrtguard.control.guard import SafetyGuard

    kw.setdefault("time_limit", None)  # the exactness tests compare optima: no default 10 s limit under load
    return SafetyGuard(p["model"], p["X"], p["U"], p["eps_x"], p["eps_u"], p["obstacles"], **kw)


def sample_next_states(p, u, rng, n=2000) -> np.ndarray:
    """True images f~(x, u') + w_x for x in the measured box, u' in (u + W_u) cap U, |w_x| <= eps_x."""
    X, U = p["X"], p["U"]
    lo_x = np.maximum(X.lower, p["y"] - p["eps_y"])
    hi_x = np.minimum(X.upper, p["y"] + p["eps_y"])
    lo_u = np.maximum(U.lower, u - p["eps_u"])
    hi_u = np.minimum(U.upper, u + p["eps_u"])
    # include the corners of the input box: the extreme cases of interval propagation
    xs = rng.uniform(lo_x, hi_x, size=(n, lo_x.size))
    us = rng.uniform(lo_u, hi_u, size=(n, lo_u.size))
    xs[: n // 4] = np.where(rng.random((n // 4, lo_x.size)) < 0.5, lo_x, hi_x)
    us[: n // 4] = np.where(rng.random((n // 4, lo_u.size)) < 0.5, lo_u, hi_u)
    wx = rng.uniform(-p["eps_x"], p["eps_x"], size=(n, lo_x.size))
    return p["model"].step(xs, us) + wx


def sample_trajectories(p, controls, rng, n=500) -> list[np.ndarray]:
    """True states x_1..x_N of n runs under ``controls`` (N, n_u): x_0 in the measured box, applied controls
    clip(u_i + w_u) with |w_u| <= eps_u, x_{i+1} = f~(x_i, applied) + w_x with |w_x| <= eps_x."""
    X, U = p["X"], p["U"]
    lo_x = np.maximum(X.lower, p["y"] - p["eps_y"])
    hi_x = np.minimum(X.upper, p["y"] + p["eps_y"])
    x = rng.uniform(lo_x, hi_x, size=(n, lo_x.size))
    x[: n // 4] = np.where(rng.random((n // 4, lo_x.size)) < 0.5, lo_x, hi_x)
    out = []
    for u in controls:
        w_u = rng.uniform(-p["eps_u"], p["eps_u"], size=(n, u.size))
        w_u[: n // 4] = np.where(rng.random((n // 4, u.size)) < 0.5, -p["eps_u"], p["eps_u"])
        applied = np.clip(u + w_u, U.lower, U.upper)
        x = p["model"].step(x, applied) + rng.uniform(-p["eps_x"], p["eps_x"], size=x.shape)
        out.append(x)
    return out
