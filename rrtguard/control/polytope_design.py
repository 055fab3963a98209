"""Design a polytope set around an equilibrium (``polytope``) and prove it (``polytope_verify``): issue 23, lever 5.

1. An equilibrium (x0, u0) of the net near a guess (least-norm Newton steps on f(x, u) = x), and the net's exact
   local affine piece there: f(x, u) ~ f0 + A (x - x0) + B (u - u0).
2. The guard's estimate under the witness u = u0 + K (y - x0) follows, in deviations d = y - x0,

       d+ = A_cl d + w,   A_cl = A + B K,   |w| <= |A| eps_y + |B| eps_u + eps_x + eps_y + rho      (per dim)

   (the certified box's half-widths about its linear centre, the next measurement's noise, and rho: how far the
   certified box sticks out of the linear one -- the net's curvature and the interval image's looseness).  Its
   worst-case spread after j steps is s_j = sum_{i<j} |A_cl^i| |w| (exact for the box hull).  The gain K minimises
   the largest s_inf over its room in X (and in U) -- Nelder-Mead from the best of a few LQR gains: the l1 problem,
   where LQR is only a start (on the cart-pole 0.72 of the room against the best LQR gain's 0.85).
3. D, the estimates' maximal robust positively invariant set of that loop (Kolmanovsky & Gilbert): every
   |A_cl^j d| + s_j + eps_y within X, every |K A_cl^j d| + s_j^u + eps_u within U, j < J; rows implied by the others
   dropped (LPs).  P = D shrunk by eps_y (true states; then D is exactly P's measured centres).
4. rho: sampled over D; then the MILP proof.  A face it cannot prove grows rho where it points, by what it lacked,
   and the set is designed again.  When no design inside X is proven, the same inside X shrunk about x0
   (``SCALES``): the overshoot shrinks with the region.

The design is a heuristic; only the proof is relied on (``polytope`` states the theorem).
"""
from __future__ import annotations

import time

import numpy as np

from ..boxes import Box
from .invariant import fingerprints
from .invariant_certify import solver_margin
from .polytope import PolytopeSet
from .polytope_verify import lp_range, verify

__all__ = ["design", "design_polytope", "equilibrium", "local_affine", "spread_ratio"]


def local_affine(model, x0, u0):
    """f(x0, u0) and the Jacobians (A, B) of the net's affine piece at (x0, u0) (exact: its activation pattern)."""
    n = len(x0)
    z = np.concatenate([x0, u0])
    J = np.eye(len(z))
    for i, (W, b) in enumerate(model.layers):
        pre = W @ z + b
        J = W @ J
        if i < len(model.layers) - 1:
            act = pre > 0
            z, J = np.where(act, pre, 0.0), J * act[:, None]
        else:
            z = pre
    return z, J[:, :n], J[:, n:]


def equilibrium(model, state_box: Box, control_box: Box, x_guess, u_guess=None, iters: int = 8):
    """(x0, u0) with f(x0, u0) ~ x0, from least-norm Newton steps on [A - I, B] from the guess (kept in X and U)."""
    x = np.asarray(x_guess, float).copy()
    u = control_box.center.copy() if u_guess is None else np.asarray(u_guess, float).copy()
    n = len(x)
    for _ in range(iters):
        f0, A, B = local_affine(model, x, u)
        res = f0 - x
        if np.abs(res).max() < 1e-12:
            break
        step = np.linalg.lstsq(np.hstack([A - np.eye(n), B]), -res, rcond=None)[0]
        x, u = state_box.clip_point(x + step[:n]), control_box.clip_point(u + step[n:])
    return x, u


def _room(box: Box, c):
    return np.minimum(box.upper - c, c - box.lower)


def _spreads(A, B, K, w, steps):
    """Per step j: A_cl^j and the worst-case spreads s_j (state) and s_j^u (control)."""
    Acl = A + B @ K
    M, s, su = np.eye(len(A)), np.zeros(len(A)), np.zeros(K.shape[0])
    for _ in range(steps):
        yield M, s, su
        s, su, M = s + np.abs(M) @ w, su + np.abs(K @ M) @ w, Acl @ M


def spread_ratio(A, B, K, w, room_x, room_u, eps_u, steps=800) -> float:
    """The largest s_inf over its room (X's, per dim; U's, with eps_u); for a gain that does not stabilise, 1e6 plus
    its spectral radius (finite, so that a search can still descend)."""
    rad = float(np.abs(np.linalg.eigvals(A + B @ K)).max())
    if not rad < 1.0 - 1e-9:
        return 1e6 + rad
    *_, (_, s, su) = _spreads(A, B, K, w, steps)
    return float(max((s / room_x).max(), ((su + eps_u) / room_u).max()))


def _lqr(A, B, q, r):
    import scipy.linalg

    try:
        P = scipy.linalg.solve_discrete_are(A, B, np.diag(q), np.diag(r))
    except (np.linalg.LinAlgError, ValueError):
        return None
    return -np.linalg.solve(np.diag(r) + B.T @ P @ B, B.T @ P @ A)


def best_gain(A, B, w, room_x, room_u, eps_u, K0=None):
    """The gain of least spread ratio: the best of an LQR family (state weights 10^{-1..1} per dim over its room
    squared, control weight over U's), then Nelder-Mead on the ratio itself."""
    import itertools

    import scipy.optimize

    n, m = B.shape
    cands = [] if K0 is None else [np.asarray(K0, float)]
    for qs in itertools.product((0.3, 1.0, 3.0), repeat=min(n, 4)):
        q = np.ones(n)
        q[:len(qs)] = qs
        for r in (0.003, 0.03, 0.3):
            K = _lqr(A, B, q / room_x ** 2, np.full(m, r) / room_u ** 2)
            if K is not None:
                cands.append(K)
    if not cands:
        raise ValueError("no stabilising gain: the net's linearisation is not stabilisable here")
    score = [spread_ratio(A, B, K, w, room_x, room_u, eps_u, 300) for K in cands]
    K = cands[int(np.argmin(score))]

    def f(k):
        return spread_ratio(A, B, k.reshape(m, n), w, room_x, room_u, eps_u, 400)

    best, val = K.ravel(), f(K.ravel())
    for _ in range(2):
        r = scipy.optimize.minimize(f, best, method="Nelder-Mead", options=dict(maxiter=400 * n * m, fatol=1e-7))
        if r.fun < val:
            best, val = r.x, r.fun
    return best.reshape(m, n), float(spread_ratio(A, B, best.reshape(m, n), w, room_x, room_u, eps_u))


def _rows(A, B, K, w, X, U, x0, u0, eps_y, eps_u, margin, max_steps=3000):
    """H y <= g of D (absolute coordinates), rows of unit l1 norm, the ones X's box already implies dropped; the
    control rows keep ``margin`` from U (the proof demands more than the separation there too)."""
    up_x, dn_x = X.upper - x0 - eps_y, x0 - X.lower - eps_y
    up_u, dn_u = U.upper - u0 - eps_u - margin, u0 - U.lower - eps_u - margin
    H, g = [], []
    half = X.width / 2
    for j, (M, s, su) in enumerate(_spreads(A, B, K, w, max_steps)):
        KM = K @ M
        for a, ub, lb in ((M, up_x - s, dn_x - s), (KM, up_u - su, dn_u - su)):
            for i in range(a.shape[0]):
                H += [a[i], -a[i]]
                g += [ub[i], lb[i]]
        if j > 10 and np.abs(M).max() * half.max() < 1e-9 * max(half.min(), 1e-12):
            break
    H, g = np.array(H), np.array(g)
    if (g < 0).any():
        return None, None                       # the spread alone leaves no room: empty
    norm = np.abs(H).sum(1)
    keep = norm > 0
    H, g = H[keep] / norm[keep, None], g[keep] / norm[keep]
    # offsets: rows are in deviations d = y - x0; implied by X's box (|H| half-width about X's centre)?
    g_abs = g + H @ x0
    implied = H @ X.center + np.abs(H) @ half <= g_abs
    implied[: 2 * len(x0)] = False                 # X's own faces stay (j = 0)
    return H[~implied], g_abs[~implied]


def _reduce(H, g):
    """Drop every row implied by the others (one LP a row, HiGHS)."""
    from scipy.optimize import linprog

    keep = np.ones(len(H), bool)
    free = [(None, None)] * H.shape[1]
    for i in range(len(H)):
        keep[i] = False
        r = linprog(-H[i], A_ub=H[keep], b_ub=g[keep], bounds=free, method="highs")
        if r.status != 0 or -r.fun > g[i] - 1e-12 * (1 + abs(g[i])):
            keep[i] = True
    return H[keep], g[keep]


def _sample(H, g, n, rng):
    """Up to n points of {H y <= g}, rejection from its box hull."""
    lo, hi = np.array([lp_range(e, H, g) for e in np.eye(H.shape[1])]).T
    out = []
    for _ in range(50):
        p = rng.uniform(lo, hi, (4 * n, H.shape[1]))
        out.append(p[np.all(p @ H.T <= g, axis=1)])
        if sum(len(o) for o in out) >= n:
            break
    return np.vstack(out)[:n]


def _overshoot(model, pts, lin, K, eps_y, eps_u):
    """rho: per dim, how far the certificate's box at the sampled centres sticks out of the linear one."""
    x0, u0, f0, A, B = lin
    d = pts - x0
    u = u0 + d @ K.T
    lo = np.hstack([pts - eps_y, u - eps_u])
    hi = np.hstack([pts + eps_y, u + eps_u])
    blo, bhi = model.output_bounds(lo, hi, outward=True)
    c = f0 + d @ (A + B @ K).T
    r = np.abs(A) @ eps_y + np.abs(B) @ eps_u
    return np.maximum(np.maximum(bhi - (c + r), (c - r) - blo).max(0), 0.0) + np.abs(f0 - x0)


_NOISE = " from the noise alone"


def _step_noise(A, B, eps_x, eps_y, eps_u):
    """|A| eps_y + |B| eps_u + eps_x + eps_y: one step's worst-case push on the estimate's error under the loop
    (the measured centre's error through A, the actuator's through B, the model's, the next measurement's)."""
    return np.abs(A) @ eps_y + np.abs(B) @ eps_u + eps_x + eps_y
SCALES = (1.0, 0.6, 0.35, 0.2)   # the regions tried: X shrunk about x0 (the remainder shrinks with the region)


def design(model, state_box: Box, control_box: Box, eps_x, eps_y, eps_u, x_guess=None, u_guess=None,
           tries: int = 4, samples: int = 20000, seed: int = 0, scales=SCALES, progress=None) -> PolytopeSet:
    """A proven polytope set around the equilibrium nearest ``x_guess`` (default X's centre), inside X shrunk about
    it by the first of ``scales`` that gives one (the certified box's overshoot of the linear one shrinks with the
    region: the pendulum's gravity over all of X is too curved for one gain); ValueError when none of ``tries``
    designs in any region is proven (the message says why: no stabilising gain, spread wider than X, or a face)."""
    t0 = time.perf_counter()
    say = progress or (lambda s: None)
    X, U = state_box, control_box
    eps_x, eps_y, eps_u = (np.asarray(e, float) for e in (eps_x, eps_y, eps_u))
    x0, u0 = equilibrium(model, X, U, X.center if x_guess is None else x_guess, u_guess)
    if not (X.contains(x0) and U.contains(u0)):
        raise ValueError("no equilibrium of the net inside X and U near the guess")
    f0, A, B = local_affine(model, x0, u0)
    drift, noise = np.abs(f0 - x0), _step_noise(A, B, eps_x, eps_y, eps_u)
    # Newton on a piecewise-affine net lands on a fixed point to rounding; one that stopped at X's or U's edge with
    # the state still moving found none (a car cannot stop: v >= 2 m/s moves it 0.2 m a step, under its 0.67 noise)
    if (drift > np.maximum(1e-3 * noise, 1e-9 * (1.0 + np.abs(x0)))).any():   # (rounding room when eps = 0)
        raise ValueError(f"the net has no equilibrium inside X and U near the guess: the nearest point found, x "
                         f"{np.array2string(x0, precision=4)} with u {np.array2string(u0, precision=4)}, still moves "
                         f"by {np.array2string(f0 - x0, precision=3)} a step")
    if (_room(X, x0) <= eps_y).any() or (_room(U, u0) <= eps_u).any():
        raise ValueError(f"the equilibrium {x0.tolist()} is within eps_y of X's edge (or u0 within eps_u of U's)")
    lin = (x0, u0, f0, A, B)
    eps = (eps_x, eps_y, eps_u)
    sep = 2.0 * solver_margin(model, X, U, eps_x, eps_u)
    digest = fingerprints(model, X, U, eps_x, eps_u, eps_y, [])["model"]
    rng = np.random.default_rng(seed)
    why = ""
    for scale in scales:
        region = Box(x0 + scale * (X.lower - x0), x0 + scale * (X.upper - x0))
        if scale != scales[0]:
            say(f"within {scale:g} of X about the equilibrium")
        P, why = _attempt(model, X, region, U, lin, eps, sep, digest, tries, samples, rng, say)
        if why.endswith(_NOISE):
            break
        if P is not None:
            test = X.sample(rng, 1_000_000)   # its share of X: standard error under 5e-4
            return PolytopeSet(**{**P.__dict__, "volume_fraction": float(P.contains(test).mean()),
                                  "seconds": time.perf_counter() - t0, "info": {**P.info, "scale": scale}})
    raise ValueError(f"no proven polytope around {np.array2string(x0, precision=4)}: {why}")


def _attempt(model, X, region, U, lin, eps, sep, digest, tries, samples, rng, say):
    """Up to ``tries`` designs inside ``region`` (module docstring, steps 2-4): (the proven set, "") or (None, why)."""
    x0, u0, f0, A, B = lin
    eps_x, eps_y, eps_u = eps
    room_x, room_u = _room(region, x0) - eps_y, _room(U, u0) - eps_u
    base = _step_noise(A, B, eps_x, eps_y, eps_u) + np.abs(f0 - x0)
    rho, K, why = np.zeros_like(base), None, ""
    for attempt in range(tries):
        w = base + rho + 4.0 * sep   # every face needs slack above the separation
        K, ratio = best_gain(A, B, w, room_x, room_u, eps_u, K)
        say(f"try {attempt + 1}: gain {np.array2string(K.ravel(), precision=3)}, spread {ratio:.3f} of the room")
        if not ratio < 1.0:   # at rho = 0 a smaller region only has less room: the caller stops there
            return None, f"the worst-case spread under the best gain is {ratio:.3f} of X's room (needs < 1)" + \
                ("" if rho.any() else _NOISE)
        H, g = _rows(A, B, K, w, region, U, x0, u0, eps_y, eps_u, 4.0 * sep)
        if H is None:
            return None, "the spread leaves no room"
        H, g = _reduce(H, g)
        if attempt == 0:
            new = _overshoot(model, _sample(H, g, samples, rng), lin, K, eps_y, eps_u)
            if np.any(new > rho):   # design again with the measured overshoot before trying to prove
                rho = np.maximum(rho, 1.1 * new)
                say(f"  the certified box overshoots the linear one by {np.array2string(new, precision=3)}")
                continue
        P = PolytopeSet(H=H, h=g - np.abs(H) @ eps_y, x0=x0, u0=u0, K=K, state_box=X, control_box=U,
                        eps_x=eps_x, eps_y=eps_y, eps_u=eps_u, model_digest=digest, separation=sep)
        proof = verify(model, P)
        say(f"  {P.n_faces} faces: {'proven' if proof.ok else proof.reason} ({proof.seconds:.1f} s)")
        if proof.ok:
            return PolytopeSet(**{**P.__dict__, "slack": proof.slack,
                                  "info": {"spread_ratio": ratio, "rho": rho.copy(),
                                           "tries": attempt + 1, "binaries": proof.binaries}}), ""
        why = proof.reason
        # grow rho where the unproven faces point, by what they lacked (twice over)
        bad = proof.slacks <= sep
        lack = 2.0 * (2.0 * sep - proof.slacks[bad]).max(initial=0.0) if bad.any() else 0.0
        rho = rho + lack * np.abs(H[bad]).max(axis=0, initial=0.0) if bad.any() else 2.0 * rho + sep
    return None, why


design_polytope = design   # the package's top-level name (rrtguard.design_polytope)
