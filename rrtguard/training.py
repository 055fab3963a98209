"""The car's learned dynamics (paper section 5): an 8-4 ReLU net f~(x, u) and a rigorous bound eps_x on its error.

Architecture (a plain ``ReluMLP`` on raw z = [px, py, theta, v, delta]):

* hidden layer 1 = 8 learned neurons that see only (theta, v, delta) + 5 exact pass-through neurons
  ReLU(z_j + offset_j), offsets (100, 100, 2 pi, 10, 2) (``_PASS_OFFSET``): active on a wide margin around
  X x U, so they are the identity there, like the robot net's neurons (which pass x and u through too);
* hidden layer 2 = 4 learned neurons (fed by the 8 learned ones) + the 5 pass-through neurons copied;
* output = (px, py, theta) from the pass-through minus offsets + a linear read-out of the 4 learned
  neurons + a linear term in (theta, v, delta) read from the pass-through neurons.

The pass-through neurons are stable on the whole domain, so the guard's MILP needs no binaries for them.
The car is translation-invariant in (px, py) (x+ - x depends only on theta, v, delta), so the learned part
fits g(theta, v, delta) = x+ - x, and the error f - f~ is independent of (px, py): bounding it over
X x U is a 3-D problem (``bound_eps_x``).  Input/output normalisation is folded into the weights.
torch is imported inside the training function only.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from .boxes import Box
from .model import ReluMLP
from .systems import CarSystem

__all__ = ["TrainResult", "car_domain", "train_car_model", "save_car_model", "load_car_model",
           "load_shipped_car_model", "shipped_car_eps_x", "bound_eps_x", "empirical_error",
           "SHIPPED_MODEL"]

SHIPPED_MODEL = "car_8_4.npz"
#: paper's reported eps_x = [0.02 m, 0.02 m, 1.5 deg]; used to weight the training loss per output
PAPER_EPS_X = np.array([0.02, 0.02, np.deg2rad(1.5)])
#: pass-through neuron biases for (px, py, theta, v, delta): each ReLU(z_j + offset_j) is exactly z_j + offset_j
#: for z_j > -offset_j, a wide margin around X x U
_PASS_OFFSET = np.array([100.0, 100.0, 2.0 * np.pi, 10.0, 2.0])
_N_LEARNED = (8, 4)


def car_domain(eps_u=(0.01, np.deg2rad(0.5))) -> tuple[Box, Box]:
    """(X, U (+) W_u) of section 5: the state box, and the control box grown by the actuator bound.

    The actual control u~ + w_u may leave U by eps_u (the guard clips U_k to U, but a simulator that
    does not clip would still be covered), so training and the eps_x bound use the grown box.
    """
    X = Box([-50.0, -50.0, -np.pi], [50.0, 50.0, np.pi])
    U = Box([2.0, -0.6], [5.0, 0.6]).grow(np.asarray(eps_u, dtype=np.float64))
    return X, U


def _g_true(system: CarSystem, tvd: np.ndarray) -> np.ndarray:
    """x+ - x as a function of (theta, v, delta), shape (N, 3)."""
    th, v, d = tvd[:, 0], tvd[:, 1], tvd[:, 2]
    ds = v * system.dt * np.cos(d)
    return np.stack([ds * np.cos(th), ds * np.sin(th), v * system.dt / system.wheelbase * np.sin(d)], axis=-1)


def _full_input(tvd: np.ndarray) -> np.ndarray:
    """z = [px, py, theta, v, delta] with px = py = 0."""
    return np.concatenate([np.zeros((tvd.shape[0], 2)), tvd], axis=1)


def _net_g(model: ReluMLP, tvd: np.ndarray) -> np.ndarray:
    """f~(x, u) - x at px = py = 0: the net's estimate of g."""
    out = model.forward(_full_input(tvd))
    out[:, 2] -= tvd[:, 0]
    return out


def _err(model: ReluMLP, system: CarSystem, tvd: np.ndarray) -> np.ndarray:
    """|f(x, u) - f~(x, u)| at px = py = 0, computed as |x + g - f~| (no cancellation of theta)."""
    z = _full_input(tvd)
    return np.abs(z[:, :3] + _g_true(system, tvd) - model.forward(z))


def empirical_error(model: ReluMLP, system: CarSystem, n: int, rng: np.random.Generator,
                    X: Box | None = None, U: Box | None = None) -> np.ndarray:
    """Element-wise max |f(x, u) - f~(x, u)| over n uniform samples of X x U (the paper's eps_x estimate)."""
    Xd, Ud = car_domain()
    X = X or Xd
    U = U or Ud
    out = np.zeros(3)
    for start in range(0, n, 200_000):
        m = min(200_000, n - start)
        x = X.sample(rng, m)
        u = U.sample(rng, m)
        err = np.abs(system.step(x, u) - model.step(x, u))
        out = np.maximum(out, err.max(axis=0))
    return out


@dataclass
class TrainResult:
    model: ReluMLP
    eps_x: np.ndarray            # the rigorous bound over all of X x U (bound_eps_x); what the guard uses
    eps_x_train: np.ndarray      # max abs error on the training samples
    eps_x_test: np.ndarray       # max abs error on a fresh held-out set
    info: dict = field(default_factory=dict)


def _fold(A1, c1, A2, c2, A3, c3, B, in_mean, in_scale, out_scale) -> ReluMLP:
    """Fold normalisation and the pass-through neurons into one raw-input ReluMLP (see module docstring).

    Learned part in normalised units: s = (tvd - in_mean) / in_scale, h1 = relu(A1 s + c1),
    h2 = relu(A2 h1 + c2), g = out_scale * (A3 h2 + c3 + B s); B s is read from the pass-through neurons.
    """
    n1, n2, npt = A1.shape[0], A2.shape[0], _PASS_OFFSET.size
    W1 = np.zeros((n1 + npt, 5))
    W1[:n1, 2:5] = A1 / in_scale
    b1 = np.zeros(n1 + npt)
    b1[:n1] = c1 - (A1 / in_scale) @ in_mean
    W1[n1:, :] = np.eye(npt)
    b1[n1:] = _PASS_OFFSET
    W2 = np.zeros((n2 + npt, n1 + npt))
    W2[:n2, :n1] = A2
    b2 = np.zeros(n2 + npt)
    b2[:n2] = c2
    W2[n2:, n1:] = np.eye(npt)
    W3 = np.zeros((3, n2 + npt))
    W3[:, :n2] = out_scale[:, None] * A3
    W3[:, n2:n2 + 3] = np.eye(3)
    # s_j = (h_j - offset_j - in_mean_j) / in_scale_j on the pass-through neurons of theta, v, delta
    W3[:, n2 + 2:] += out_scale[:, None] * B / in_scale[None, :]
    b3 = (out_scale * c3 - _PASS_OFFSET[:3]
          - out_scale * (B @ ((_PASS_OFFSET[2:] + in_mean) / in_scale)))
    return ReluMLP([(W1, b1), (W2, b2), (W3, b3)], name="car 8-4 net")


def _revive(torch, lin, s, everything: bool = False) -> int:
    """Data-dependent (re)initialisation of the hidden neurons: a neuron that is never or always active on
    the batch ``s`` (or every neuron when ``everything``) gets a random direction and a bias that puts its
    kink through a random sample, so it bends inside the domain.  Returns how many were reset."""
    count = 0
    with torch.no_grad():
        h = s
        for layer in lin[:-1]:
            pre = layer(h)
            act = (pre > 0).float().mean(0)
            for j in range(pre.shape[1]):
                if everything or act[j] < 0.02 or act[j] > 0.98:
                    wj = torch.randn(h.shape[1], dtype=h.dtype)
                    wj = wj / wj.norm() * (1.0 if h is s else 1.0 / (h.std(0).mean() + 1e-6))
                    layer.weight[j] = wj
                    pick = h[torch.randint(0, h.shape[0], (1,))][0]
                    layer.bias[j] = -(wj @ pick)
                    count += 1
            h = torch.relu(layer(h))
    return count


def train_car_model(n_train: int = 400_000, epochs: int = 60, seed: int = 0, progress: bool = True,
                    restarts: int = 3, n_test: int = 1_000_000, bound_grid=(512, 16, 256),
                    system: CarSystem | None = None) -> TrainResult:
    """Train the 8-4 net on a dense uniform dataset of X x (U (+) W_u) and bound its error.

    Section 5: the paper minimises the MSE with SGD.  We use Adam on the MSE with the outputs weighted by
    1 / PAPER_EPS_X, then a second phase minimising the p-norm of err / PAPER_EPS_X over the batch, p = 8
    then 32 (a smooth stand-in for the max error, which is what eps_x measures).  Neurons that are dead or
    always active are re-initialised during the first 40 % (``_revive``).  ``restarts`` independent inits; the one with the smallest
    held-out max error (relative to PAPER_EPS_X) wins.  Tiny budgets (n_train ~ 2000, epochs ~ 2) run in a
    few seconds.  ``eps_x`` is the rigorous ``bound_eps_x`` (grid ``bound_grid``), not a sample maximum.
    """
    import torch
    from tqdm import tqdm

    system = system or CarSystem()
    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    X, U = car_domain()
    lo = np.r_[X.lower[2], U.lower]
    hi = np.r_[X.upper[2], U.upper]
    in_mean, in_scale = 0.5 * (lo + hi), 0.5 * (hi - lo)
    out_scale = PAPER_EPS_X * 25.0      # |g| / out_scale = O(1)
    # training set: dense uniform samples of (theta, v, delta) plus the box corners/edges
    tvd = rng.uniform(lo, hi, size=(n_train, 3))
    edge = rng.uniform(lo, hi, size=(max(n_train // 20, 8), 3))
    edge[:, 1:] = np.where(rng.random((edge.shape[0], 2)) < 0.5, lo[1:], hi[1:])
    tvd = np.concatenate([tvd, edge])
    s_all = torch.as_tensor((tvd - in_mean) / in_scale, dtype=torch.float32)
    y_all = torch.as_tensor(_g_true(system, tvd) / out_scale, dtype=torch.float32)
    w = torch.as_tensor(out_scale / PAPER_EPS_X, dtype=torch.float32)   # error in units of the paper's eps_x
    tvd_test = rng.uniform(lo, hi, size=(n_test, 3))

    best = None
    t0 = time.time()
    n = s_all.shape[0]
    batch = min(4096, n)
    steps_per_epoch = max(1, n // batch)
    for r in range(restarts):
        torch.manual_seed(seed * 1000 + r)
        net = torch.nn.Sequential(torch.nn.Linear(3, _N_LEARNED[0]), torch.nn.ReLU(),
                                  torch.nn.Linear(_N_LEARNED[0], _N_LEARNED[1]), torch.nn.ReLU(),
                                  torch.nn.Linear(_N_LEARNED[1], 3))
        skip = torch.nn.Linear(3, 3, bias=False)    # linear part, carried by the pass-through neurons
        torch.nn.init.zeros_(skip.weight)
        params = list(net.parameters()) + list(skip.parameters())
        lin = [m for m in net if isinstance(m, torch.nn.Linear)]
        _revive(torch, lin, s_all[torch.randint(0, n, (4096,))], everything=True)
        opt = torch.optim.Adam(params, lr=1e-2)
        total = epochs * steps_per_epoch
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=1e-2, total_steps=total, pct_start=0.1)
        bar = tqdm(range(total), desc=f"train car net {r + 1}/{restarts}", disable=not progress, mininterval=1.0)
        for it in bar:
            idx = torch.randint(0, n, (batch,))
            s, y = s_all[idx], y_all[idx]
            err = (net(s) + skip(s) - y) * w
            frac = it / total
            if frac < 0.5:
                loss = (err ** 2).mean()
            else:   # towards the max error (what eps_x measures): the p-norm, p = 8 then 32, scaled for range
                p = 8 if frac < 0.8 else 32
                a = err.abs()
                top = a.max().detach() + 1e-12
                loss = top * ((a / top) ** p).mean() ** (1.0 / p)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            if progress and it % 200 == 0:
                bar.set_postfix(loss=f"{loss.item():.3g}")
            if frac < 0.4 and it % 500 == 499:    # dead or always-on neurons waste the tiny net's capacity
                _revive(torch, lin, s_all[torch.randint(0, n, (4096,))])
        arr = [(m.weight.detach().double().numpy(), m.bias.detach().double().numpy()) for m in lin]
        model = _fold(arr[0][0], arr[0][1], arr[1][0], arr[1][1], arr[2][0], arr[2][1],
                      skip.weight.detach().double().numpy(), in_mean, in_scale, out_scale)
        test_err = _err(model, system, tvd_test).max(axis=0)
        score = float(np.max(test_err / PAPER_EPS_X))
        if best is None or score < best[0]:
            best = (score, model, test_err)
    _, model, test_err = best
    train_err = _err(model, system, tvd).max(axis=0)
    t_train = time.time() - t0
    bound, binfo = bound_eps_x(model, system, grid=bound_grid, progress=progress)
    info = {"seed": seed, "n_train": int(tvd.shape[0]), "epochs": epochs, "restarts": restarts,
            "train_seconds": t_train, **binfo}
    return TrainResult(model=model, eps_x=bound, eps_x_train=train_err, eps_x_test=test_err, info=info)


# -- rigorous error bound ---------------------------------------------------------------------------------

def _derivative_bounds(system: CarSystem, U: Box) -> tuple[np.ndarray, np.ndarray]:
    """(J, H): J(z)[i, j] = d g_i / dz_j at points z (a function), and H[i, j, k] >= sup |d^2 g_i / dz_j dz_k|
    over theta in R, (v, delta) in U, for z = (theta, v, delta) and
    g1 = dt v cos(d) cos(th), g2 = dt v cos(d) sin(th), g3 = dt/l v sin(d)."""
    vmax = max(abs(U.upper[0]), abs(U.lower[0]))
    dmax = min(max(abs(U.upper[1]), abs(U.lower[1])), np.pi / 2)
    a, b = system.dt, system.dt / system.wheelbase
    sd = np.sin(dmax)
    # g1, g2: |d2/dth2| <= a v, d2/dth dv <= a, d2/dth dd <= a v sin d, d2/dv2 = 0, d2/dv dd <= a sin d, d2/dd2 <= a v
    Hxy = np.array([[a * vmax, a, a * vmax * sd], [a, 0.0, a * sd], [a * vmax * sd, a * sd, a * vmax]])
    # g3: only v-d (b cos d <= b) and d-d (b v sin d)
    Ht = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, b], [0.0, b, b * vmax * sd]])
    H = np.stack([Hxy, Hxy, Ht])

    def J(tvd):
        th, v, d = tvd[:, 0], tvd[:, 1], tvd[:, 2]
        cd, sdd, ct, st = np.cos(d), np.sin(d), np.cos(th), np.sin(th)
        return np.stack([np.stack([-a * v * cd * st, a * cd * ct, -a * v * sdd * ct], -1),
                         np.stack([a * v * cd * ct, a * cd * st, -a * v * sdd * st], -1),
                         np.stack([0 * th, b * sdd, b * v * cd], -1)], axis=1)
    return J, H


def _check_pass_through(model: ReluMLP) -> None:
    """px, py must reach the output only through the exact pass-through neurons (so e ignores them)."""
    npt = _PASS_OFFSET.size
    if len(model.layers) != 3:
        raise ValueError(f"{model.name}: bound_eps_x needs a net with two hidden layers")
    (W1, b1), (W2, b2), (W3, b3) = model.layers
    n1, n2 = W1.shape[0] - npt, W2.shape[0] - npt
    ok = (W1.shape[1] == 5 and n1 >= 0 and n2 >= 0 and np.all(W1[:n1, :2] == 0)
          and np.array_equal(W1[n1:], np.eye(npt)) and np.array_equal(b1[n1:], _PASS_OFFSET)
          and np.all(W2[:n2, n1:] == 0) and np.all(W2[n2:, :n1] == 0)
          and np.array_equal(W2[n2:, n1:], np.eye(npt)) and np.all(b2[n2:] == 0)
          and np.array_equal(W3[:, n2:n2 + 2], np.eye(3)[:, :2]))
    if not ok:
        raise ValueError(f"{model.name}: not in the pass-through form bound_eps_x needs "
                         "(px, py must reach the output only through exact pass-through neurons)")


def _interval_jacobian(model: ReluMLP, pre, cols) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure [lo, hi] of every Clarke Jacobian entry d f~_i / d z_j (j in cols) over a cell, from the
    pre-activation bounds: a ReLU slope is 1 (stable active), 0 (stable inactive) or in [0, 1]."""
    W1 = model.layers[0][0][:, cols]
    lo = W1[None].repeat(pre[0][0].shape[0], 0)
    hi = lo.copy()
    for i, (W, _) in enumerate(model.layers[1:]):
        plo, phi = pre[i]
        dlo = (plo > 0).astype(float)[:, :, None]        # slope interval [dlo, dhi]
        dhi = (phi > 0).astype(float)[:, :, None]
        # [dlo, dhi] * [lo, hi], dlo, dhi >= 0
        mlo = np.minimum(dlo * lo, dhi * lo)
        mhi = np.maximum(dlo * hi, dhi * hi)
        mid, rad = 0.5 * (mlo + mhi), 0.5 * (mhi - mlo)
        c = np.einsum("mk,nkj->nmj", W, mid)
        r = np.einsum("mk,nkj->nmj", np.abs(W), rad)
        lo, hi = c - r, c + r
    return lo, hi


def _corners(clo: np.ndarray, chi: np.ndarray):
    for bits in range(8):
        pick = np.array([(bits >> j) & 1 for j in range(3)], dtype=bool)
        yield pick, np.where(pick, chi, clo)


def bound_eps_x(model: ReluMLP, system: CarSystem | None = None, grid=(512, 16, 256), max_depth: int = 2,
                X: Box | None = None, U: Box | None = None, margin: float = 1e-9,
                progress: bool = False) -> tuple[np.ndarray, dict]:
    """A rigorous bound eps_x >= sup over X x U of |f(x, u) - f~(x, u)|, so eq. (x_bound) holds everywhere.

    Argument.  (1) In the pass-through form (checked) px, py reach the output as (px + 100) - 100, exactly
    the identity for |px| < 100, and the learned neurons do not see them; the true f is x + g(theta, v, delta).
    So e = f - f~ depends only on z = (theta, v, delta), and it suffices to bound |e| on the 3-D box
    Z = [theta range of X] x U (U defaults to U grown by eps_u, see ``car_domain``).
    (2) Z is split into ``grid`` cells.  On each cell, outward-rounded interval propagation
    (``interval_bounds(outward=True)``) decides whether every hidden neuron is stable (sign fixed on the cell).
    If so the net is affine on the cell, e_i = g_i - affine, and the multilinear interpolant I e_i through the
    8 vertices satisfies |e_i - I e_i| = |g_i - I g_i| <= (1/8) sum_j H_ijj h_j^2 (tensor-product linear
    interpolation error; each 1-D interpolation is a convex combination, so the 1-D bounds add), h = cell
    widths, H_ijj >= sup |d^2 g_i / dz_j^2|.  As |I e_i| <= max over the vertices of |e_i|, the cell bound is
    max_vertices |e_i| + (1/8) sum_j H_ijj h_j^2, exceeding the true cell maximum by O(h^2) only.
    (3) A cell with an unstable neuron is halved along every axis, up to ``max_depth`` times; a cell still
    unstable then gets the mean-value bound (Clarke's mean value theorem for the Lipschitz e):
    |e_i(z)| <= |e_i(c)| + sum_j max|D_ij| r_j, c the centre, r the half widths, D_ij an interval holding
    d g_i/dz_j - d f~_i/dz_j on the cell: dg/dz(c) +- sum_k H_ijk r_k minus the interval Jacobian of the net
    (``_interval_jacobian``: each ReLU slope in {0}, {1} or [0, 1] from the outward pre-activation bounds).
    (4) Float: errors are evaluated in float64 on numbers of size <= 2 pi (relative error ~1e-15), so
    ``margin`` = 1e-9 covers them; the guard itself evaluates f~ with outward rounding.
    Returns (eps_x, info); info has the cell counts and ``vertex_max``, the largest error seen at a grid
    point (a lower bound on the true sup, to show how tight the bound is).
    """
    system = system or CarSystem()
    Xd, Ud = car_domain()
    X = X or Xd
    U = U or Ud
    _check_pass_through(model)
    if not (np.all(np.abs(X.lower[:2]) < 100) and np.all(np.abs(X.upper[:2]) < 100) and X.lower[2] > -2 * np.pi):
        raise ValueError("bound_eps_x: X must lie where the pass-through neurons are exact (|px|, |py| < 100)")
    lo = np.r_[X.lower[2], U.lower]
    hi = np.r_[X.upper[2], U.upper]
    Jg, H = _derivative_bounds(system, U)
    Hdiag = np.stack([np.diag(H[i]) for i in range(3)])      # (3 outputs, 3 inputs)
    edges = [np.linspace(lo[j], hi[j], int(grid[j]) + 1) for j in range(3)]
    bound = np.zeros(3)
    vertex_max = np.zeros(3)
    stats = {"cells": 0, "stable_cells": 0, "mean_value_cells": 0}
    ev, ed = edges[1], edges[2]
    V, D = np.meshgrid(np.arange(int(grid[1])), np.arange(int(grid[2])), indexing="ij")
    V, D = V.ravel(), D.ravel()
    slabs = range(int(grid[0]))
    if progress:
        from tqdm import tqdm
        slabs = tqdm(slabs, desc="bound eps_x", mininterval=1.0)
    for k in slabs:    # one theta slab at a time keeps memory small
        clo = np.stack([np.full(V.size, edges[0][k]), ev[V], ed[D]], axis=1)
        chi = np.stack([np.full(V.size, edges[0][k + 1]), ev[V + 1], ed[D + 1]], axis=1)
        for depth in range(max_depth + 1):
            stats["cells"] += clo.shape[0]
            pre = model.interval_bounds(_full_input(clo), _full_input(chi), outward=True).pre[:-1]
            stable = np.ones(clo.shape[0], dtype=bool)
            for plo, phi in pre:
                stable &= np.all((plo >= 0) | (phi <= 0), axis=1)
            if np.any(stable):
                slo, shi = clo[stable], chi[stable]
                stats["stable_cells"] += slo.shape[0]
                cmax = np.zeros((slo.shape[0], 3))
                for _, pts in _corners(slo, shi):
                    cmax = np.maximum(cmax, _err(model, system, pts))
                vertex_max = np.maximum(vertex_max, cmax.max(axis=0))
                cell = cmax + ((shi - slo) ** 2) @ Hdiag.T / 8.0
                bound = np.maximum(bound, cell.max(axis=0))
            unst = ~stable
            if not np.any(unst):
                break
            clo, chi = clo[unst], chi[unst]
            if depth == max_depth:
                stats["mean_value_cells"] += clo.shape[0]
                c, r = 0.5 * (clo + chi), 0.5 * (chi - clo)
                nlo, nhi = _interval_jacobian(model, [(p[0][unst], p[1][unst]) for p in pre], [2, 3, 4])
                nlo[:, 2, 0] -= 1.0    # f~_theta = theta + ...: remove the identity to compare with g
                nhi[:, 2, 0] -= 1.0
                gc = Jg(c)
                gr = np.einsum("ijk,nk->nij", H, r)
                dlo, dhi = gc - gr - nhi, gc + gr - nlo
                slope = np.maximum(np.abs(dlo), np.abs(dhi))
                cell = _err(model, system, c) + np.einsum("nij,nj->ni", slope, r)
                bound = np.maximum(bound, cell.max(axis=0))
                break
            mid = 0.5 * (clo + chi)
            kids = [(np.where(p, mid, clo), np.where(p, chi, mid)) for p, _ in _corners(clo, chi)]
            clo = np.concatenate([a for a, _ in kids])
            chi = np.concatenate([b for _, b in kids])
    eps = bound + margin
    return eps, {**stats, "vertex_max": vertex_max, "grid": tuple(int(g) for g in grid), "max_depth": max_depth}


# -- files ----------------------------------------------------------------------------------------------

def save_car_model(result: TrainResult, path) -> None:
    """Write the net (W0, b0, ...) plus eps_x (the rigorous bound) and the empirical maxima to an .npz."""
    result.model.save(path, eps_x=result.eps_x, eps_x_empirical_train=result.eps_x_train,
                      eps_x_empirical_test=result.eps_x_test)


def load_car_model(path) -> tuple[ReluMLP, np.ndarray]:
    """(model, eps_x) from a car model file; a ValueError names the file when eps_x is missing or bad."""
    model, extras = ReluMLP.load_with_extras(path)
    model.check_io(3, 2, where=str(path))
    if "eps_x" not in extras:
        raise ValueError(f"{path}: no array eps_x (the model error bound) in the car model file")
    eps = np.asarray(extras["eps_x"], dtype=np.float64).reshape(-1)
    if eps.shape != (3,) or not np.all(np.isfinite(eps)) or np.any(eps < 0):
        raise ValueError(f"{path}: eps_x must be 3 finite numbers >= 0, got {eps.tolist()}")
    return model, eps


def _shipped_path() -> Path:
    return Path(str(resources.files("rrtguard") / "data" / SHIPPED_MODEL))


def load_shipped_car_model() -> ReluMLP:
    """The trained 8-4 car net shipped in ``rrtguard/data/car_8_4.npz`` (made by ``scripts/train_car.py``)."""
    return load_car_model(_shipped_path())[0]


def shipped_car_eps_x() -> np.ndarray:
    """The rigorous eps_x stored with the shipped car net."""
    return load_car_model(_shipped_path())[1]
