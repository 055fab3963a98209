"""Safe for good on Gymnasium's Pendulum-v1: a learned model, its invariant set C, an energy-pumping policy filtered.

    python examples/pendulum_gym.py [--out runs/pendulum.png] [--retrain]

State (phi, thdot) with phi = theta - pi, the angle from hanging down (Pendulum-v1's theta = 0 is upright), safe
box |phi| <= 1.2 rad, |thdot| <= 4 rad/s, torque U = [-2, 2].  The model is a 3-19-2 ReLU net (three pass-through
neurons carry the least-squares affine part, sixteen fit the rest -- gravity's sin phi) trained here with PyTorch
on 20k transitions of Pendulum-v1's own equations; eps_x is 1.5 x its largest error on 50k held-out transitions
-- an EMPIRICAL bound, not a proof.  The net and eps_x are cached in examples/data/pendulum_3_19_2.npz.

C is computed by ``InvariantSet.compute`` (a 96 x 96 grid, about a minute on two busy cores); the pumping policy
u = 2 sign(thdot), which alone swings the pendulum out of the box in every episode, is wrapped in
``SafetyFilterWrapper`` with ``SafetyGuard(..., horizon=1, invariant=C)``: every applied torque is certified to
keep the next state's box inside C, for every measurement within eps_y, forever.  Prints steps outside the box,
infeasible steps and the filter's ms; plots C with the trajectories.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from rrtguard import Box, ReluMLP, SafetyGuard
from rrtguard.control.invariant import InvariantSet
from rrtguard.gym import SafetyFilterWrapper
from rrtguard.io import load_model_with_extras

X = Box([-1.2, -4.0], [1.2, 4.0])          # (phi, thdot)
U = Box([-2.0], [2.0])
EPS_U, EPS_Y = np.array([0.02]), np.array([0.005, 0.01])
G, DT = 10.0, 0.05                         # Pendulum-v1 (m = l = 1)
DATA = Path(__file__).resolve().parent / "data"
MODEL_FILE = DATA / "pendulum_3_19_2.npz"


def true_step(x, u):
    """Pendulum-v1's update in (phi, thdot): thdot+ = thdot + (3 g / 2 sin(theta) + 3 u) dt, theta+ = theta +
    thdot+ dt, with sin(theta) = -sin(phi) (no clipping inside X: |thdot+| < 8)."""
    phi, w = x[..., 0], x[..., 1]
    w1 = np.clip(w + (-1.5 * G * np.sin(phi) + 3.0 * np.clip(u[..., 0], -2, 2)) * DT, -8, 8)
    return np.stack([phi + w1 * DT, w1], axis=-1)


def train(n: int = 20_000, hidden: int = 16, epochs: int = 1500, seed: int = 0) -> ReluMLP:
    import torch

    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    z = np.hstack([X.sample(rng, n), U.sample(rng, n)])
    target = true_step(z[:, :2], z[:, 2:])
    Z1 = np.hstack([z, np.ones((n, 1))])
    L = np.linalg.lstsq(Z1, target, rcond=None)[0].T             # the affine part [L | l]
    res = target - Z1 @ L.T
    scale = np.maximum(res.std(axis=0), 1e-12)
    net = torch.nn.Sequential(torch.nn.Linear(3, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, 2)).double()
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    zt, yt = torch.from_numpy(z), torch.from_numpy(res / scale)
    for _ in range(epochs):
        opt.zero_grad()
        loss = torch.mean((net(zt) - yt) ** 2)
        loss.backward()
        opt.step()
        sched.step()
    (W1, b1), (W2, b2) = [(m.weight.detach().numpy(), m.bias.detach().numpy()) for m in net if hasattr(m, "weight")]
    W2, b2 = W2 * scale[:, None], b2 * scale
    c = 50.0 * np.ones(3)                                        # pass-through ReLU(z + c) - c, stable on X x U
    Lz, l0 = L[:, :3], L[:, 3]
    return ReluMLP([(np.vstack([W1, np.eye(3)]), np.r_[b1, c]), (np.hstack([W2, Lz]), b2 + l0 - Lz @ c)],
                   name="pendulum 3-19-2")


def held_out_eps_x(model: ReluMLP, n: int = 50_000, factor: float = 1.5, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x, u = X.sample(rng, n), U.sample(rng, n)
    return factor * np.max(np.abs(model.step(x, u) - true_step(x, u)), axis=0)


def load_model(retrain: bool = False) -> tuple[ReluMLP, np.ndarray]:
    if MODEL_FILE.exists() and not retrain:
        model, extras = load_model_with_extras(MODEL_FILE)
        return model, np.asarray(extras["eps_x"], float)
    model = train()
    eps_x = held_out_eps_x(model)
    DATA.mkdir(exist_ok=True)
    model.save(MODEL_FILE, eps_x=eps_x)
    return model, eps_x


def invariant_set(model, eps_x, cells=96, cache: Path | None = DATA / "pendulum_invariant.npz") -> InvariantSet:
    """C for the pendulum, reused from ``cache`` when its fingerprint matches."""
    if cache is not None and cache.exists():
        try:
            C = InvariantSet.load(cache)
            C.check_matches(str(cache), model, X, U, eps_x, EPS_U, eps_y=EPS_Y, obstacles=[])
            if C.mask.shape == (cells, cells):
                return C
        except ValueError:
            pass
    C = InvariantSet.compute(model, X, U, eps_x, EPS_U, EPS_Y, cells=cells, controls=21)
    if cache is not None:
        C.save(cache)
    return C


def state_of(obs) -> np.ndarray:
    """(cos theta, sin theta, thdot) -> (phi, thdot), phi = theta - pi wrapped into (-pi, pi]."""
    return np.array([np.arctan2(-obs[1], -obs[0]), obs[2]])


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


class Hanging(gym.Wrapper):
    """Pendulum-v1 started near hanging down (|phi| <= 0.3, |thdot| <= 0.5) and measured with noise |w_y| <= eps_y
    (returned as an observation of the same layout)."""

    def reset(self, seed=None, options=None):
        _, info = self.env.reset(seed=seed)
        rng = self.env.unwrapped.np_random
        self.env.unwrapped.state = np.array([np.pi + rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5)])
        return self._noisy(), info

    def _noisy(self):
        th, w = self.env.unwrapped.state
        rng = self.env.unwrapped.np_random
        phi = _wrap(th - np.pi) + rng.uniform(-EPS_Y[0], EPS_Y[0])
        return np.array([-np.cos(phi), -np.sin(phi), w + rng.uniform(-EPS_Y[1], EPS_Y[1])])

    def step(self, action):
        _, r, term, trunc, info = self.env.step(action)
        return self._noisy(), r, term, trunc, info

    def true_state(self) -> np.ndarray:
        th, w = self.env.unwrapped.state
        return np.array([_wrap(th - np.pi), w])


def pump(obs, rng=None) -> np.ndarray:
    """Energy pumping: full torque along the motion."""
    return np.array([2.0 if obs[2] >= 0 else -2.0])


def bang_bang(obs, rng) -> np.ndarray:
    """Random full torque each step."""
    return np.array([2.0 if rng.random() < 0.5 else -2.0])


def episodes(guard, policy, n: int = 10, steps: int = 200, seed: int = 0, use_prior: bool = True):
    """(steps outside X, episodes that left X, infeasible steps, filter ms, one trajectory per episode)."""
    outside, left, infeasible, ms, trajs = 0, 0, 0, [], []
    rng = np.random.default_rng(seed)
    for e in range(n):
        base = Hanging(gym.make("Pendulum-v1", max_episode_steps=steps))
        env = base if guard is None else SafetyFilterWrapper(base, guard, EPS_Y, state_of=state_of,
                                                              on_infeasible="nominal", use_prior=use_prior)
        obs, _ = env.reset(seed=seed + e)
        xs, was_out = [base.true_state()], False
        for _ in range(steps):
            obs, _, term, trunc, info = env.step(policy(obs, rng))
            if guard is not None:
                rec = info["rrtguard"]
                infeasible += rec["fallback"]
                ms.append(rec["ms"])
            x = base.true_state()
            xs.append(x)
            out = not X.contains(x)
            outside += out
            was_out |= out
            if term or trunc:
                break
        left += was_out
        trajs.append(np.array(xs))
        env.close()
    return outside, left, infeasible, np.array(ms), trajs


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/pendulum.png")
    ap.add_argument("--retrain", action="store_true", help="train the net again (else the cached file)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    model, eps_x = load_model(args.retrain)
    print(f"{model}: eps_x (EMPIRICAL: 1.5 x the max error on 50k held-out samples) = {np.round(eps_x, 5).tolist()} "
          f"({time.perf_counter() - t0:.1f} s)")
    C = invariant_set(model, eps_x)
    print(f"C: {C.n_cells} of {C.mask.size} cells, volume fraction {C.volume_fraction:.3f} of the safe box, "
          f"{len(C.complement_boxes())} boxes outside, computed in {C.seconds:.1f} s")
    guard = SafetyGuard(model, X, U, eps_x, EPS_U, invariant=C)
    outside, left, infeasible, ms, trajs = episodes(guard, pump)
    print(f"pumping policy, horizon 1 with C, 10 x 200 steps: {outside} steps outside the safe box, {left} episodes "
          f"left it, {infeasible} infeasible steps, filter {np.median(ms):.2f} ms median / "
          f"{np.percentile(ms, 90):.2f} ms p90")
    from rrtguard.plotting import plot_invariant

    plot_invariant(C, args.out, labels=("phi [rad]", "thdot [rad/s]"), trajectory=trajs[:3])
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
