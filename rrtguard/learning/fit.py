"""From transitions to a model the guard can use: ``fit(x, u, x_next, hidden=...) -> (model, eps_x)``.

The net has the form that keeps interval boxes tight (the car's ``car_model`` layout, for any n_x, n_u and
depth): f~(z) = L z + l + r(z), z = [x; u], where

* the affine part L z + l is the least-squares fit to x_next, carried through every hidden layer by exact
  pass-through neurons ReLU(z_j + c_j) - c_j (stable, so they cost the guard no binaries, and the state flows
  through with no interval widening);
* the residual r is a ReLU MLP (``hidden`` sizes) trained with PyTorch on x_next - (L z + l), inputs and
  outputs normalised, the normalisation folded into the weights (``fold_residual``).

eps_x is **a measured bound, not a proof**: the largest error per state dimension on a held-out fraction of the
data (``val_frac``, never seen in training) times ``safety_factor`` (default 2: on the unicycle of
benchmarks/fit_compare.py the max error on 20k fresh samples reached 1.61 times the held-out maximum of 800, so
1.5 was not enough).  It holds for the true
system only as far as the held-out data represent X x U; a rigorous bound needs the true system
(``rrtguard.learning.bound`` does it for the car).  The guard's soundness is conditional on it; the closed loop
counts box escapes, so a bound that is too small shows up there.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..model import ReluMLP

__all__ = ["FitResult", "fit", "fit_result", "fold_residual", "check_data", "load_data", "MIN_SAMPLES"]

#: at least this many transitions (so the held-out set has a few dozen)
MIN_SAMPLES = 100


@dataclass
class FitResult:
    model: ReluMLP
    eps_x: np.ndarray            # safety_factor * held-out max |x_next - f~(x, u)| per dimension
    val_max: np.ndarray          # the held-out max error itself
    train_max: np.ndarray        # the max error on the training part
    info: dict = field(default_factory=dict)


def check_data(x, u, x_next, where: str = "data") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, u, x_next) as float64 arrays of shapes (N, n_x), (N, n_u), (N, n_x), finite, N >= MIN_SAMPLES;
    a ValueError naming ``where`` and the array otherwise."""
    out = []
    for name, a in (("x", x), ("u", u), ("x_next", x_next)):
        try:
            a = np.asarray(a, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: {name}: expected an array of numbers") from None
        if a.ndim == 1:
            a = a[:, None]
        if a.ndim != 2 or a.shape[1] == 0:
            raise ValueError(f"{where}: {name}: expected shape (N, n), got {a.shape}")
        if not np.all(np.isfinite(a)):
            k = int(np.flatnonzero(~np.all(np.isfinite(a), axis=1))[0])
            raise ValueError(f"{where}: {name}: row {k} is not finite ({a[k].tolist()})")
        out.append(a)
    x, u, xn = out
    if not (x.shape[0] == u.shape[0] == xn.shape[0]):
        raise ValueError(f"{where}: x, u, x_next must have the same number of rows, got {x.shape[0]}, {u.shape[0]}, "
                         f"{xn.shape[0]}")
    if xn.shape[1] != x.shape[1]:
        raise ValueError(f"{where}: x_next: expected {x.shape[1]} columns (as x), got {xn.shape[1]}")
    if x.shape[0] < MIN_SAMPLES:
        raise ValueError(f"{where}: too few samples: {x.shape[0]} transitions, need at least {MIN_SAMPLES}")
    return x, u, xn


def load_data(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arrays ``x``, ``u``, ``x_next`` of an .npz file, checked (``check_data``)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as d:
            missing = [k for k in ("x", "u", "x_next") if k not in d.files]
            if missing:
                raise ValueError(f"{path}: missing array(s) {', '.join(missing)} (need x, u, x_next)")
            arrays = d["x"], d["u"], d["x_next"]
    except ValueError as exc:
        raise ValueError(str(exc) if str(path) in str(exc) else f"{path}: not a readable .npz file ({exc})") from None
    except Exception as exc:  # zipfile.BadZipFile, OSError, ...
        raise ValueError(f"{path}: not a readable .npz file ({type(exc).__name__})") from None
    return check_data(*arrays, where=str(path))


def fold_residual(layers, L: np.ndarray, l0: np.ndarray, in_mean, in_scale, out_scale, offset,
                  name: str = "fitted model") -> ReluMLP:
    """One raw-input ``ReluMLP`` computing L z + l0 + out_scale * g((z - in_mean) / in_scale), g the ReLU MLP
    ``layers`` = [(A1, c1), ..., (Ak, ck)] (ReLU after all but the last).  Every hidden layer carries the
    pass-through neurons ReLU(z + offset), the identity z + offset where z > -offset; the output reads the affine
    part from them (the car's ``car_model._fold`` is the same construction with a fixed layout)."""
    n_in = L.shape[1]
    S = np.diag(1.0 / np.asarray(in_scale, float))
    off = np.asarray(offset, float)
    A1, c1 = layers[0]
    Ws = [(np.vstack([A1 @ S, np.eye(n_in)]), np.r_[c1 - A1 @ S @ in_mean, off])]
    for A, c in layers[1:-1]:
        n_prev = A.shape[1]
        W = np.zeros((A.shape[0] + n_in, n_prev + n_in))
        W[: A.shape[0], :n_prev], W[A.shape[0]:, n_prev:] = A, np.eye(n_in)
        Ws.append((W, np.r_[c, np.zeros(n_in)]))
    Ak, ck = layers[-1]
    os_ = np.asarray(out_scale, float)
    # the pass-through neurons hold z + offset: L (h - offset) + l0
    Ws.append((np.hstack([os_[:, None] * Ak, L]), os_ * ck + l0 - L @ off))
    return ReluMLP(Ws, name=name)


def fit_result(x, u, x_next, hidden=(16, 16), *, val_frac: float = 0.2, safety_factor: float = 2.0,
               steps: int = 4000, seed: int = 0, progress: bool = False) -> FitResult:
    """Fit the model of the module docstring; ``FitResult`` with eps_x, the held-out and training maxima and
    info (sizes, seconds, how eps_x was obtained)."""
    x, u, xn = check_data(x, u, x_next)
    hidden = tuple(int(h) for h in hidden)
    if not hidden or any(h < 1 for h in hidden):
        raise ValueError(f"hidden: expected layer sizes >= 1, got {list(hidden)}")
    if not 0.0 < float(val_frac) < 1.0:
        raise ValueError(f"val_frac must be in (0, 1), got {val_frac}")
    if not float(safety_factor) >= 1.0:
        raise ValueError(f"safety_factor must be >= 1, got {safety_factor}")
    import torch
    from tqdm import tqdm

    from .training import _revive, max_error_loss, optimizer_step

    t0 = time.perf_counter()
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    n, n_x = x.shape
    z = np.hstack([x, u])
    perm = rng.permutation(n)
    n_val = max(20, int(round(val_frac * n)))
    val, tr = perm[:n_val], perm[n_val:]
    # the affine part: least squares on the training part
    Z1 = np.hstack([z[tr], np.ones((len(tr), 1))])
    sol = np.linalg.lstsq(Z1, xn[tr], rcond=None)[0].T
    L, l0 = sol[:, :-1], sol[:, -1]
    res = xn - (z @ L.T + l0)
    lo, hi = z.min(axis=0), z.max(axis=0)
    in_mean, in_scale = 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), 1e-12)
    out_scale = np.maximum(np.abs(res[tr]).max(axis=0), 1e-12)
    # pass-through offsets: the identity on the data's range widened by its width on each side
    offset = -lo + (hi - lo) + 1.0
    s = torch.as_tensor((z[tr] - in_mean) / in_scale, dtype=torch.float64)
    y = torch.as_tensor(res[tr] / out_scale, dtype=torch.float64)
    sizes = (z.shape[1],) + hidden + (n_x,)
    mods = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        mods += [torch.nn.Linear(a, b).double(), torch.nn.ReLU()]
    net = torch.nn.Sequential(*mods[:-1])
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    _revive(torch, lin, s[torch.randint(0, s.shape[0], (min(4096, s.shape[0]),))], everything=True)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    batch = min(1024, s.shape[0])
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=1e-2, total_steps=steps, pct_start=0.1)
    bar = tqdm(range(steps), desc="fit", disable=not progress, mininterval=0.5)
    for it in bar:
        idx = torch.randint(0, s.shape[0], (batch,))
        err = net(s[idx]) - y[idx]
        if it < 0.6 * steps:
            loss = (err ** 2).mean()
        else:   # toward the max error, which is what eps_x measures
            loss = max_error_loss(err, 8)
        optimizer_step(opt, sched, loss, bar if progress else None, it)
    layers = [(m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy()) for m in lin]
    model = fold_residual(layers, L, l0, in_mean, in_scale, out_scale, offset,
                          name=f"fitted {z.shape[1]}-{'-'.join(map(str, hidden))}-{n_x} model")
    err = np.abs(model.step(x, u) - xn)
    val_max, train_max = err[val].max(axis=0), err[tr].max(axis=0)
    # a floor of 1e-9 per dimension: a near-exact fit must not claim less than float rounding can keep
    eps_x = np.maximum(float(safety_factor) * val_max, 1e-9)
    info = {"n_samples": int(n), "n_val": int(n_val), "hidden": list(hidden), "steps": int(steps), "seed": int(seed),
            "safety_factor": float(safety_factor), "train_seconds": time.perf_counter() - t0,
            "eps_x_method": f"held-out max |x_next - f~(x, u)| over {n_val} transitions x {safety_factor:g} "
                            f"(a measured bound, not a proof)"}
    return FitResult(model=model, eps_x=eps_x, val_max=val_max, train_max=train_max, info=info)


def fit(x, u, x_next, hidden=(16, 16), **kw) -> tuple[ReluMLP, np.ndarray]:
    """``(model, eps_x)``: see ``fit_result`` (keywords val_frac, safety_factor, steps, seed, progress)."""
    r = fit_result(x, u, x_next, hidden, **kw)
    return r.model, r.eps_x


def save_fit(result: FitResult, path) -> None:
    """The model's arrays plus eps_x, the held-out / training maxima and how eps_x was obtained."""
    result.model.save(path, eps_x=result.eps_x, eps_x_val_max=result.val_max, eps_x_train_max=result.train_max,
                      eps_x_safety_factor=np.array(result.info["safety_factor"]),
                      eps_x_method=np.array(result.info["eps_x_method"]))
