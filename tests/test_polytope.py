"""The safe polytope around an equilibrium (``control.polytope*``, issue 23 lever 5): the theorem by sampling, the
proof against brute force, files that cannot lie, the guard with P, and the cart-pole it was built for."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rrtguard import PolytopePolicy, PolytopeSet, SafetyGuard, design_polytope
from rrtguard.boxes import Box, polytope_slack
from rrtguard.control.polytope_verify import verify
from rrtguard.model import ReluMLP

ROOT = Path(__file__).resolve().parents[1]
DT, G, KAPPA = 0.05, 8.0, -0.02


def unstable_net(kappa=KAPPA, b=DT) -> ReluMLP:
    """x+ = A x + B u + kappa (relu(x1 - 0.05) - relu(-x1 - 0.05)) e2 exactly on |x|, |u| < 50: an inverted-
    pendulum-like saddle (eigenvalues 1 -+ sqrt(G) DT) with a kink, identities through relu(z + 50) - 50."""
    A = np.array([[1.0, DT], [G * DT, 1.0]])
    Bm = np.array([[0.0], [b]])
    W1 = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 0], [-1, 0, 0]], float)
    b1 = np.array([50, 50, 50, -0.05, -0.05])
    W2 = np.hstack([A, Bm, kappa * np.array([[0, 0], [1, -1]])])
    b2 = -50.0 * np.hstack([A, Bm]).sum(axis=1)
    return ReluMLP([(W1, b1), (W2, b2)], name="saddle")


NET = unstable_net()
X = Box([-0.3, -1.0], [0.3, 1.0])
U = Box([-4.0], [4.0])
EX, EY, EU = np.array([1e-4, 1e-3]), np.array([2e-3, 5e-3]), np.array([0.05])


@pytest.fixture(scope="module")
def P():
    return design_polytope(NET, X, U, EX, EY, EU)


def _certified_box(model, y, u, ey=EY, eu=EU, ex=EX):
    lo, hi = model.output_bounds(np.concatenate([y - ey, u - eu]), np.concatenate([y + ey, u + eu]), outward=True)
    return lo - ex, hi + ex


def _noise(rng, eps, corner=0.7):
    return np.where(rng.random(eps.shape) < corner, eps * rng.choice([-1, 1], eps.shape), rng.uniform(-eps, eps))


def test_the_design_is_proven_and_holds_the_equilibrium(P):
    assert P.contains(P.x0) and np.abs(NET.step(P.x0[None], P.u0[None])[0] - P.x0).max() < 1e-9
    assert 0.05 < P.volume_fraction < 1 and P.slack > P.separation
    assert verify(NET, P).ok
    # P lies in X: its box hull (LPs) inside X shrunk by eps_y
    from rrtguard.control.polytope_verify import lp_range
    for d in range(2):
        lo, hi = lp_range(np.eye(2)[d], P.H, P.h)
        assert X.lower[d] + EY[d] - 1e-9 <= lo and hi <= X.upper[d] - EY[d] + 1e-9


@pytest.mark.parametrize("nominal", ["push", "random", "none"])
def test_the_theorem_by_sampling(P, nominal):
    """States in P, measurements anywhere within eps_y (corners and uniform), actuator and model error at their
    bounds, an adversarial, random or no nominal control: every step certified, the true next state inside its
    certified box, in P and in X."""
    pol = PolytopePolicy(P, NET, X, U, EX, EU, EY)
    rng = np.random.default_rng({"push": 1, "random": 2, "none": 3}[nominal])
    starts = X.sample(rng, 20000)
    starts = starts[P.contains(starts)][:40]
    sources = {"nominal": 0, "witness": 0}
    for i, x in enumerate(starts):
        pol.reset()
        for k in range(120):
            y = x + _noise(rng, EY)
            un = {"push": np.array([4.0 if (k // 30 + i) % 2 else -4.0]), "random": rng.uniform(-4, 4, 1),
                  "none": None}[nominal]
            s = pol.step(y, EY, un)
            assert s.u is not None, s.reason
            sources[s.source] += 1
            ua = np.clip(s.u + _noise(rng, EU), U.lower, U.upper)
            x = NET.step(x[None], ua[None])[0] + _noise(rng, EX)
            assert s.box.contains(x) and P.contains(x) and X.contains(x)
    assert sources["witness"] > 0 and (nominal == "none" or sources["nominal"] > 0)


def test_the_proof_bounds_every_sampled_face_value(P):
    """The MILP's face maxima (h - slack) are no lower than the certificate's own box at sampled centres of D."""
    proof = verify(NET, P)
    rng = np.random.default_rng(5)
    g = P.domain()
    pts = X.sample(rng, 40000)
    pts = pts[np.all(pts @ P.H.T <= g, axis=1)]
    Hp, Hn = np.maximum(P.H, 0), np.minimum(P.H, 0)
    worst = np.full(P.n_faces, -np.inf)
    for y in pts[:3000]:
        lo, hi = _certified_box(NET, y, P.witness(y))
        worst = np.maximum(worst, Hp @ hi + Hn @ lo)
    assert np.all(worst <= P.h - proof.slacks + 1e-9)
    # and not loose: on the face of least slack the samples come within 5 % of the face's reach from x0
    j = int(np.argmin(proof.slacks))
    assert (P.h[j] - proof.slacks[j]) - worst[j] <= 0.05 * (P.h[j] - P.x0 @ P.H[j])


def test_a_larger_polytope_or_another_gain_is_not_proven(P):
    bigger = PolytopeSet(**{**P.__dict__, "h": P.h + 0.3 * (P.h - P.H @ P.x0)})
    assert not verify(NET, bigger).ok
    weak = PolytopeSet(**{**P.__dict__, "K": 0.2 * P.K})
    assert not verify(NET, weak).ok


def test_no_design_without_a_stabilising_control():
    with pytest.raises(ValueError, match="no proven polytope|stabilis"):
        design_polytope(unstable_net(b=0.0), X, U, EX, EY, EU)


def test_no_design_where_the_net_has_no_equilibrium():
    """With u >= 3 the saddle's fixed points x1 = -u / G lie outside X: Newton stops at X's and U's edges, where the
    state still drifts (0.03 a step, more than one step's noise), and that point is not called an equilibrium."""
    with pytest.raises(ValueError, match="no equilibrium inside X and U.*still moves"):
        design_polytope(NET, X, Box([3.0], [4.0]), EX, EY, EU)
    z = np.zeros(2)   # without noise the saddle's own fixed point (0, 0) at u = 0 is still one
    try:
        design_polytope(NET, X, U, z, z, np.zeros(1))
    except ValueError as e:
        assert "no equilibrium" not in str(e)


def test_meets_and_extent(P):
    """P's bounding box holds every sampled state of P and each of its faces is touched (an LP optimum); a box beyond
    it in one dimension misses P, a box around the equilibrium meets it."""
    ext = P.extent()
    pts = X.sample(np.random.default_rng(1), 200_000)
    inside = pts[P.contains(pts)]
    assert inside.size and np.all((inside >= ext.lower - 1e-9) & (inside <= ext.upper + 1e-9))
    assert np.all(inside.min(axis=0) >= ext.lower - 1e-9) and np.all(ext.width > 0)
    assert P.meets(Box(P.x0 - 1e-6, P.x0 + 1e-6))
    for d in range(X.dim):
        lo, hi = X.lower.copy(), X.upper.copy()
        lo[d] = ext.upper[d] + 1e-6
        hi[d] = max(hi[d], lo[d])
        assert not P.meets(Box(lo, hi))
        lo[d] = ext.upper[d] - 1e-6
        assert P.meets(Box(lo, hi))   # the face is attained


def test_files_are_re_proven_and_edits_refused(P, tmp_path):
    f = tmp_path / "P.npz"
    P.save(f)
    Q = PolytopeSet.load(f, NET)
    assert np.array_equal(Q.H, P.H) and np.array_equal(Q.h, P.h) and Q.slack == pytest.approx(P.slack)
    with np.load(f) as z:
        a = {k: z[k] for k in z.files}
    cases = {"grown.npz": ({"h": a["h"] + 0.3 * np.abs(a["h"])}, "does not hold"),
             "nan.npz": ({"K": np.full_like(a["K"], np.nan)}, "field 'K'"),
             "shape.npz": ({"h": a["h"][:-1]}, "field 'h'"),
             "neg.npz": ({"eps_y": -a["eps_y"]}, "field 'eps_y'"),
             "kind.npz": ({"kind": np.array("something else")}, "field 'kind'"),
             "x0.npz": ({"x0": a["x0"][None]}, "field 'x0'"),
             "digest.npz": ({"model_digest": np.array(3.0)}, "field 'model_digest'")}
    for name, (edit, msg) in cases.items():
        np.savez(tmp_path / name, **{**a, **edit})
        with pytest.raises(ValueError, match=msg) as e:
            PolytopeSet.load(tmp_path / name, NET)
        assert name in str(e.value)
    import os

    os.mkfifo(tmp_path / "fifo.npz")           # never opened: a FIFO would block the reader
    (tmp_path / "empty.npz").write_bytes(b"")
    np.savez(tmp_path / "extra.npz", **a, code=np.zeros(1))
    for name, msg in (("fifo.npz", "not a regular file"), ("empty.npz", "the file is empty"),
                      ("extra.npz", "unknown member 'code.npy'")):
        with pytest.raises(ValueError, match=msg):
            PolytopeSet.load(tmp_path / name, NET)
    b = {k: v for k, v in a.items() if k != "K"}
    np.savez(tmp_path / "missing.npz", **b)
    with pytest.raises(ValueError, match="field 'K' is missing"):
        PolytopeSet.load(tmp_path / "missing.npz", NET)
    with pytest.raises(ValueError, match="another network"):
        PolytopeSet.load(f, unstable_net(kappa=-0.03))
    with pytest.raises(ValueError, match="eps_y"):
        PolytopePolicy(P, NET, X, U, EX, EU, 2 * EY)


def test_the_guard_keeps_every_box_in_P_and_is_no_worse_than_brute_force(P):
    g = SafetyGuard(NET, X, U, EX, EU, invariant=P)
    rng = np.random.default_rng(7)
    pts = X.sample(rng, 20000)
    pts = pts[P.contains(pts)][:25]
    grid = np.linspace(-4, 4, 801)
    m = 2 * g.solver_margin
    for x in pts:
        y = x + _noise(rng, EY)
        un = rng.uniform(-4, 4, 1)
        r = g.filter(y, EY, un)
        assert r.ok and P.box_slack(r.box.lower, r.box.upper) > 0
        # brute force over a fine control grid (boxes from the unclipped measured box: no larger a feasible set):
        # no u whose certified box lies in P and X by twice the solver margin is closer to u_nom
        ok = [abs(u - un[0]) for u in grid
              for lo, hi in [_certified_box(NET, y, np.array([u]))]
              if P.box_slack(lo, hi) > m and np.all(lo >= X.lower + m) and np.all(hi <= X.upper - m)]
        assert ok and abs(r.u[0] - un[0]) <= min(ok) + 1e-6


@pytest.mark.parametrize("backend", ["highs", "cvxpy", "bnb", "scip"])
def test_every_backend_keeps_the_faces(P, backend):
    """P's faces are rows of the MILP on every backend (vertex off: the MILP answers), every box inside P."""
    if backend == "scip":
        pytest.importorskip("pyscipopt")
    g = SafetyGuard(NET, X, U, EX, EU, invariant=P, backend=backend, vertex=False)
    rng = np.random.default_rng(3)
    pts = X.sample(rng, 5000)
    for x in pts[P.contains(pts)][:12]:
        r = g.filter(x + _noise(rng, EY), EY, rng.uniform(-4, 4, 1))
        assert r.ok and r.tier == "MILP" and P.box_slack(r.box.lower, r.box.upper) > 0


def test_the_guard_refuses_a_polytope_for_other_inputs(P):
    with pytest.raises(ValueError, match="network"):
        SafetyGuard(unstable_net(kappa=-0.03), X, U, EX, EU, invariant=P)
    with pytest.raises(ValueError, match="eps_x"):
        SafetyGuard(NET, X, U, 2 * EX, EU, invariant=P)
    post = Box(P.x0 - 0.01, P.x0 + 0.01)         # an obstacle inside P: its witness would not be certified there
    with pytest.raises(ValueError, match="meets obstacle 0"):
        SafetyGuard(NET, X, U, EX, EU, [post], invariant=P)
    with pytest.raises(ValueError, match="meets obstacle 1"):
        PolytopePolicy(P, NET, X, U, EX, EU, EY, obstacles=[Box(X.upper - 0.01, X.upper), post])
    SafetyGuard(NET, X, U, EX, EU, [Box(X.upper - 0.01, X.upper)], invariant=P)   # one P misses: accepted


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**6))
def test_polytope_slack_is_sound_and_tight(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 5)), int(rng.integers(1, 8))
    H, h = rng.normal(size=(m, n)), rng.normal(size=m)
    lo = rng.normal(size=n)
    hi = lo + rng.exponential(size=n)
    s = polytope_slack(H, h, lo, hi)
    corners = lo + (hi - lo) * np.array(np.meshgrid(*[[0, 1]] * n)).reshape(n, -1).T
    exact = np.min(h - (corners @ H.T).max(axis=0))
    assert s <= exact and exact - s <= 1e-12 * (1 + np.abs(H).sum() * np.abs(np.r_[lo, hi]).max() + np.abs(h).max())


# -- the cart-pole (maps/cartpole.toml): the set the cells could not find ------------------------------------
@pytest.fixture(scope="module")
def cartpole():
    from rrtguard.systems import load_scenario, make_platform

    sc = load_scenario(ROOT / "maps" / "cartpole.toml")
    p = make_platform(sc)
    P = design_polytope(p.model, sc.state_box, sc.control_box, p.eps_x, sc.eps_y, p.eps_u, x_guess=sc.start)
    spec = importlib.util.spec_from_file_location("cartpole_gym", ROOT / "maps" / "cartpole_gym.py")
    gym = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gym)
    return sc, p, P, gym.step


def test_the_cartpole_has_a_proven_polytope_that_random_forces_never_leave(cartpole):
    sc, p, P, gym_step = cartpole
    assert P.contains(sc.start) and P.volume_fraction > 0.02
    g = SafetyGuard(p.model, sc.state_box, sc.control_box, p.eps_x, p.eps_u, invariant=P)
    ex, ey, eu = np.asarray(p.eps_x), np.asarray(sc.eps_y), np.asarray(p.eps_u)
    rng = np.random.default_rng(11)
    pts = sc.state_box.sample(rng, 100000)
    starts = pts[P.contains(pts)][:6]
    for i, x in enumerate(starts):
        prior = None
        for k in range(80):
            y = x + _noise(rng, ey)
            un = rng.uniform(-10, 10, 1) if i % 2 else np.array([10.0 if (k // 20) % 2 else -10.0])
            r = g.filter(y, ey, un, prior=prior)
            assert r.ok, r.message
            ua = np.clip(r.u + _noise(rng, eu), -10, 10)
            x = gym_step(x, ua) if i < 3 else p.model.step(x[None], ua[None])[0] + _noise(rng, ex)
            assert r.box.contains(x) or i < 3        # Gymnasium's step: within the map's eps_x, not at its corners
            assert P.contains(x) and sc.state_box.contains(x)
            prior = r.box if i >= 3 else None


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "rrtguard.cli", "--quiet", "invariant", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


def test_the_cli_defaults_write_a_proven_polytope_where_the_cells_erode(tmp_path):
    out = tmp_path / "P.npz"
    r = _cli(ROOT / "maps" / "cartpole.toml", "--out", out)   # no flag: cells (empty), then the third try
    assert r.returncode == 0, r.stderr
    assert "the cells' set is empty; a polytope around the equilibrium" in r.stdout and "written instead" in r.stdout
    assert "faces" in r.stdout and "proven slack" in r.stdout and out.with_suffix(".png").exists()
    assert "HiGHS" not in r.stdout and "tmpSolver" not in r.stdout
    assert "warning: P is only" in r.stderr            # 0.05 of X: said, with what would make it larger
    bad = _cli(ROOT / "maps" / "cartpole.toml", "--around-equilibrium", "--steps", "3", "--out", tmp_path / "Q.npz")
    assert bad.returncode == 2 and "--steps do not apply" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "Q.npz").exists() and "Traceback" not in bad.stderr
    from rrtguard.systems import load_scenario, make_platform

    p = make_platform(load_scenario(ROOT / "maps" / "cartpole.toml"))
    assert PolytopeSet.load(out, p.model).contains(np.zeros(4))


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 10**6))
def test_the_proof_is_exact_on_random_deeper_nets(seed):
    """Two hidden layers (every ReLU encoded exactly but the last layer's, relaxed on the side that cannot raise the
    maximum): each face's bound is never below the certificate's box at sampled centres, and no more than 2 % of
    the face function's range above their maximum."""
    rng = np.random.default_rng(seed)
    layers = [(rng.normal(size=(5, 3)), rng.normal(size=5) * 0.3), (rng.normal(size=(5, 5)) * 0.6,
              rng.normal(size=5) * 0.3), (rng.normal(size=(2, 5)) * 0.5, rng.normal(size=2) * 0.1)]
    net = ReluMLP(layers, name="random")
    Xr, Ur = Box([-1.0, -1.0], [1.0, 1.0]), Box([-3.0], [3.0])
    ey, eu, ex = np.array([0.01, 0.02]), np.array([0.05]), np.array([0.001, 0.001])
    H = np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1], [0.5, 0.5]])
    P = PolytopeSet(H=H, h=np.array([0.5, 0.5, 0.5, 0.5, 0.4]), x0=np.zeros(2), u0=np.zeros(1),
                    K=rng.normal(size=(1, 2)), state_box=Xr, control_box=Ur, eps_x=ex, eps_y=ey, eps_u=eu,
                    model_digest="-", separation=1e-6)
    proof = verify(net, P)
    g = P.domain()
    pts = Xr.sample(rng, 40000)
    # D's boundary too (a face's maximum often sits on it): its vertices (feasible crossings of two rows) and 2,000
    # points along each edge between them
    cross = np.array([np.linalg.solve(H[[i, j]], g[[i, j]]) for i in range(len(H)) for j in range(i)
                      if abs(np.linalg.det(H[[i, j]])) > 1e-9])
    cross = cross[np.all(cross @ H.T <= g + 1e-9, axis=1)]
    edges = []
    for i in range(len(H)):
        on = cross[np.abs(cross @ H[i] - g[i]) < 1e-9]
        if len(on) >= 2:
            t = np.linspace(0, 1, 2000)[:, None]
            edges.append(on[0] + t * (on[-1] - on[0]))
    pts = np.vstack([pts, cross, *edges])
    pts = pts[np.all(pts @ H.T <= g + 1e-12, axis=1)]
    Hp, Hn = np.maximum(H, 0), np.minimum(H, 0)
    vals = np.array([Hp @ hi + Hn @ lo for lo, hi in (_certified_box(net, y, P.witness(y), ey, eu, ex) for y in pts)])
    bound = P.h - proof.slacks
    assert np.all(vals.max(axis=0) <= bound + 1e-9 * (1 + np.abs(bound)))
    spread = vals.max(axis=0) - vals.min(axis=0)
    assert np.all(bound - vals.max(axis=0) <= 0.02 * spread + 1e-9)
