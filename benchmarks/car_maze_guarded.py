"""The car maze tracked with its k-step set as ``[guard] invariant``, over seeds x disturbance modes (README, "The car
maze": the guard with the set).

    python benchmarks/car_maze_guarded.py SET.npz [--model rrtguard/data/car_pwl.npz] [--seeds 3] [--workers 2]

SET.npz: from ``rrtguard invariant maps/car_maze_wrapped.toml --model rrtguard/data/car_pwl.npz --eps-y 0.1,0.1,0.012
--cells 81,81,58 --levels 0 --steps 10 --controls 3,3``.  Each run is ``rrtguard plan-and-track`` on
``maps/car_maze_wrapped.toml`` with ``[guard] invariant = SET`` and ``--model`` (the campaign command takes no model
for the car), seeds 0.. x uniform, corners, adversarial; prints one line per run and the reach count with the guard's
milliseconds (median of run medians, max of run p90s and maxima).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rrtguard.cli import main as cli  # noqa: E402

MODES = ("uniform", "corners", "adversarial")


def _run(job) -> dict:
    map_path, model, seed, mode, out = job
    code = cli(["plan-and-track", map_path, "--model", model, "--seed", str(seed), "--disturbance", mode,
                "--out", out, "--quiet"])
    s = json.loads((Path(out) / "summary.json").read_text())
    return {"seed": seed, "mode": mode, "exit": code, **{k: s[k] for k in (
        "status", "steps", "collisions", "box_escapes", "infeasible_steps", "witness_steps", "fallback_steps",
        "a2_broken_steps", "replans")}, "guard_ms": s["guard_ms"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("set")
    ap.add_argument("--model", default=str(ROOT / "rrtguard" / "data" / "car_pwl.npz"))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="car_maze_guarded_"))
    text = (ROOT / "maps" / "car_maze_wrapped.toml").read_text()
    map_path = tmp / "map.toml"
    map_path.write_text(text + f'\n[guard]\ninvariant = "{Path(a.set).resolve()}"\n')
    jobs = [(str(map_path), a.model, s, m, str(tmp / f"run_{s}_{m}")) for s in range(a.seeds) for m in MODES]
    with ProcessPoolExecutor(a.workers) as pool:
        rows = []
        for r in pool.map(_run, jobs):
            rows.append(r)
            g = r["guard_ms"]
            print(f"seed {r['seed']} {r['mode']:<11} {r['status']:<10} {r['steps']:>5} steps, collisions "
                  f"{r['collisions']}, escapes {r['box_escapes']}, infeasible {r['infeasible_steps']}, witness "
                  f"{r['witness_steps']}, tail {r['fallback_steps']}, A2 broken {r['a2_broken_steps']}, replans "
                  f"{r['replans']}; guard {g['median']:.1f} / {g['p90']:.1f} / {g['max']:.1f} ms", flush=True)
    reached = sum(r["status"] == "reached" for r in rows)
    med = np.median([r["guard_ms"]["median"] for r in rows])
    print(f"reached {reached} / {len(rows)}; collisions {sum(r['collisions'] for r in rows)}, box escapes "
          f"{sum(r['box_escapes'] for r in rows)}, infeasible steps {sum(r['infeasible_steps'] for r in rows)}; "
          f"guard {med:.1f} ms median of run medians, {max(r['guard_ms']['p90'] for r in rows):.1f} max p90, "
          f"{max(r['guard_ms']['max'] for r in rows):.1f} max; runs in {tmp}")


if __name__ == "__main__":
    main()
