"""The safe polytope around an equilibrium (issue 23, lever 5; ``rrtguard.control.polytope*``) on a map: the design
and its proof (seconds, faces, volume fraction of X, the proof's slack), then rollouts from states of P under a
nominal control that pushes with full force, switching sides every 20 steps, and under uniformly random forces:

* the theorem's policy (``PolytopePolicy``: the nominal when its certified box lies in P, else the witness; no
  MILP), and
* the guard (``SafetyGuard(invariant=P).filter``: every MILP with P's faces, the witness as the last rung),

each with the net plus model error at the corners of eps_x as the true system, and for the cart-pole and the
mountain car with Gymnasium's own step (``invariant_bench._truth``: the maps' dynamics modules).  Measurements
at the corners of eps_y (70 %) or uniform, the actuator at the corners of eps_u.  Per row: steps, steps whose true
state left P, left X, lay outside its certified box, had no certified control; the nominal's share; ms a step
(median / p90 / max).  The kernel estimate for comparison is ``invariant_bench.py``'s (brute force on the true
system, no noise).

Usage: python benchmarks/polytope_bench.py [--map maps/cartpole.toml] [--episodes 20] [--steps 300]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from rrtguard import PolytopePolicy, SafetyGuard, design_polytope  # noqa: E402
from rrtguard.systems import load_scenario, make_platform  # noqa: E402


def _noise(rng, eps):
    return np.where(rng.random(eps.shape) < 0.7, eps * rng.choice([-1, 1], eps.shape), rng.uniform(-eps, eps))


def rollouts(P, sc, p, step, nominal, filt, episodes, steps, seed=0):
    X, U = sc.state_box, sc.control_box
    ex, ey, eu = (np.asarray(e, float) for e in (p.eps_x, sc.eps_y, p.eps_u))
    rng = np.random.default_rng(seed)
    pts = X.sample(rng, 400_000)
    starts = pts[P.contains(pts)][:episodes]
    n = out_p = out_x = out_box = none = kept = 0
    ms = []
    for e, x in enumerate(starts):
        x, prior = x.copy(), None
        filt("reset")
        for k in range(steps):
            y = x + _noise(rng, ey)
            un = (U.sample(rng, 1)[0] if nominal == "random" else
                  np.where((k // 20 + e) % 2, U.upper, U.lower))
            t0 = time.perf_counter()
            u, box, source = filt(y, ey, un, prior)
            ms.append(1e3 * (time.perf_counter() - t0))
            n += 1
            if u is None:
                none += 1
                break
            kept += source == "nominal"
            ua = U.clip_point(u + _noise(rng, eu))
            x = step(x, ua)
            out_box += not box.contains(x)
            out_p += not P.contains(x)
            out_x += not X.contains(x)
            prior = box
    return n, out_p, out_x, out_box, none, kept, ms


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default="maps/cartpole.toml")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--steps", type=int, default=300)
    a = ap.parse_args(argv)
    sc = load_scenario(ROOT / a.map if not Path(a.map).is_absolute() else a.map)
    p = make_platform(sc)
    t0 = time.perf_counter()
    P = design_polytope(p.model, sc.state_box, sc.control_box, p.eps_x, sc.eps_y, p.eps_u, x_guess=sc.start)
    print(f"{sc.path.stem}: {P.summary()}; designed and proven in {time.perf_counter() - t0:.1f} s "
          f"({P.info['tries']} designs, {P.info['binaries']} binaries a face MILP); start inside: "
          f"{bool(P.contains(sc.start))}\n")
    ex = np.asarray(p.eps_x, float)
    rng = np.random.default_rng(1)
    steps = [("the net, model error at the corners", lambda x, u: p.model.step(x[None], u[None])[0] + _noise(rng, ex))]
    if sc.path.stem in ("cartpole", "mountain_car"):
        from invariant_bench import _truth

        gym_step = _truth(sc, p.model, p.eps_x)
        steps.append(("Gymnasium's step", lambda x, u: gym_step(x[None], u[None])[0]))
    pol = PolytopePolicy(P, p.model, sc.state_box, sc.control_box, p.eps_x, p.eps_u, sc.eps_y)
    guard = SafetyGuard(p.model, sc.state_box, sc.control_box, p.eps_x, p.eps_u, invariant=P)

    def policy(y, ey=None, un=None, prior=None):
        if isinstance(y, str):
            return pol.reset()
        s = pol.step(y, ey, un)
        return s.u, s.box, s.source

    def guarded(y, ey=None, un=None, prior=None):
        if isinstance(y, str):
            return None
        r = guard.filter(y, ey, un, prior=prior)
        src = "none" if not r.ok else ("witness" if "witness" in str(r.tier) else "nominal" if
                                       np.allclose(r.u, sc.control_box.clip_point(un)) else "guard")
        return (r.u if r.ok else None), r.box, src

    print("| filter | true system | nominal | steps | left P | left X | outside its certified box | no certified "
          "control | nominal kept | ms median / p90 / max |\n|---|---|---|---|---|---|---|---|---|---|")
    for fname, filt in (("theorem's policy", policy), ("guard (MILP with P's faces)", guarded)):
        for tname, step in steps:
            for nominal in ("push", "random"):
                n, op, ox, ob, none, kept, ms = rollouts(P, sc, p, step, nominal, filt, a.episodes, a.steps)
                print(f"| {fname} | {tname} | {nominal} | {n} | {op} | {ox} | {ob} | {none} | {kept} | "
                      f"{np.median(ms):.2f} / {np.percentile(ms, 90):.2f} / {np.max(ms):.2f} |", flush=True)


if __name__ == "__main__":
    main()
