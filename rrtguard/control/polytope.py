"""A polytope safe set P around an equilibrium and its linear witness (issue 23, lever 5); plain numpy.

    P = {x : H x <= h}  (true states; rows of unit l1 norm),   witness  u(y) = u0 + K (y - x0)  (y: the measured centre)

The claim (``polytope_verify.verify`` proves it, ``polytope_design.design`` builds a P for which it holds):

    for every y in D = {y : H y <= h + |H| eps_y}, the certified box of the measured box [y -+ eps_y] at u(y)
    (the certificate's interval image, eps_u and eps_x included) lies in P, every face by more than ``separation``;
    and u(y) -+ eps_u lies in U.

Why that makes P safe for good (one step, then induction), under the map's bounds: a true state x in P is
measured as some y with |y - x| <= eps_y, so y lies in P (+) [-eps_y, eps_y], which D contains (the support of
that box along row i is |H_i| eps_y); the measured set Y = [y -+ eps_y] cap X cap prior holds x and lies in
[y -+ eps_y], so its certified box at u(y) is inside the one the claim bounds (interval propagation is monotone):
inside P.  The true next state lies in that box, so in P again, and P lies in X.  Assumptions: (A1) |x - y| <=
eps_y, (A2) the applied control within eps_u of the chosen one, (A3) the true step within eps_x of the net's, as
for every certified step; (A4) the proof's MILP optimum is exact up to its tolerances, which the ``separation``
(twice the guard's solver margin) covers.  Every step still goes through the float64 certificate
(``polytope_policy``): if (A4) failed the policy would say "none", it would never apply an uncertified control.

A set for other inputs (model, X, U, eps) is refused (``check_matches``); an edited file is re-verified on load
(``polytope_file``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..boxes import Box, polytope_slack

__all__ = ["PolytopeSet"]


@dataclass(frozen=True)
class PolytopeSet:
    H: np.ndarray             # (m, n) faces of P, unit l1 norm
    h: np.ndarray             # (m,)
    x0: np.ndarray            # the equilibrium the witness is linear about
    u0: np.ndarray
    K: np.ndarray             # (n_u, n) witness gain
    state_box: Box
    control_box: Box
    eps_x: np.ndarray
    eps_y: np.ndarray
    eps_u: np.ndarray
    model_digest: str         # ``invariant.fingerprints(...)['model']`` of the net it was proven for
    separation: float         # every face's proven slack exceeds this
    slack: float = float("nan")        # the smallest proven face slack
    volume_fraction: float = float("nan")   # sampled share of X
    seconds: float = float("nan")
    info: dict = field(default_factory=dict, compare=False)   # how it was designed (gain search, remainder)

    steps = 1   # a one-step (control-invariant) set: every certified box lies in P

    # -- membership -----------------------------------------------------------------------------------
    def contains(self, x) -> np.ndarray | bool:
        """x in P (batched along the first axis)."""
        x = np.asarray(x, float)
        return np.all(x @ self.H.T <= self.h, axis=-1)

    def meets(self, box: Box) -> bool:
        """Some point of the closed ``box`` lies in P: False only when the feasibility LP proves P cap box empty
        (``polytope_verify.obstacle_hits``: a numerical failure counts as meeting, so a caller that refuses on False
        never refuses on a doubt)."""
        from .polytope_verify import obstacle_hits

        return bool(obstacle_hits(self, [box]))

    def extent(self) -> Box:
        """P's bounding box (an LP per face of it)."""
        from .polytope_verify import lp_range

        ends = [lp_range(np.eye(self.H.shape[1])[d], self.H, self.h) for d in range(self.H.shape[1])]
        return Box([a for a, _ in ends], [b for _, b in ends])

    def domain(self) -> np.ndarray:
        """The right-hand side of D = {y : H y <= h + |H| eps_y}: every measured centre of a state in P."""
        return self.h + np.abs(self.H) @ self.eps_y

    def in_domain(self, y) -> np.ndarray | bool:
        return np.all(np.asarray(y, float) @ self.H.T <= self.domain(), axis=-1)

    def breaks_a2(self, eps_y) -> bool:
        """True when ``eps_y`` is wider than the proof's in some dimension (beyond 1e-9 relative): the theorem's
        (A1) is not given for that step (``InvariantSet.breaks_a2``'s meaning; a fact to report, not an error)."""
        return bool(np.any(np.asarray(eps_y, float) > self.eps_y * (1.0 + 1e-9)))

    def witness(self, y) -> np.ndarray:
        """u(y) = u0 + K (y - x0), the control the proof certifies from the measured centre y."""
        return self.u0 + self.K @ (np.asarray(y, float) - self.x0)

    def box_slack(self, lo, hi) -> float:
        """> 0 means the box [lo, hi] lies in P (``polytope_slack``)."""
        return polytope_slack(self.H, self.h, lo, hi)

    # -- files ----------------------------------------------------------------------------------------
    def save(self, path) -> None:
        """Write the set to ``path`` (.npz, atomically; ``polytope_file``)."""
        from . import polytope_file

        polytope_file.save(self, path)

    @classmethod
    def load(cls, path, model) -> PolytopeSet:
        """The set in ``path``, proven again for ``model`` before it is returned (ValueError naming the file and
        the field, or the face that fails)."""
        from . import polytope_file

        return polytope_file.load(path, model, cls)

    # -- bookkeeping ------------------------------------------------------------------------------------
    @property
    def n_faces(self) -> int:
        return int(self.H.shape[0])

    def check_matches(self, where: str, model, state_box: Box, control_box: Box, eps_x, eps_u, eps_y=None,
                      obstacles=None) -> None:
        """One ValueError naming ``where`` and the first input that differs from the proof's (eps: larger ones), or
        the first of ``obstacles`` (boxes of the full state space; None skips) that meets P: the proof says nothing
        of obstacles, so a P that meets one would leave its witness uncertified there."""
        from .invariant import fingerprints

        digest = fingerprints(model, state_box, control_box, eps_x, eps_u, self.eps_y, [])["model"]
        pairs = (("network", self.model_digest, digest),
                 ("X", (tuple(self.state_box.lower), tuple(self.state_box.upper)),
                  (tuple(state_box.lower), tuple(state_box.upper))),
                 ("U", (tuple(self.control_box.lower), tuple(self.control_box.upper)),
                  (tuple(control_box.lower), tuple(control_box.upper))))
        for name, mine, theirs in pairs:
            if mine != theirs:
                raise ValueError(f"{where}: the polytope set was proven for another {name}")
        for name, mine, theirs in (("eps_x", self.eps_x, eps_x), ("eps_u", self.eps_u, eps_u)):
            if not np.all(np.asarray(theirs, float) <= mine):
                raise ValueError(f"{where}: {name} {np.asarray(theirs).tolist()} exceeds the set's "
                                 f"{mine.tolist()} (the proof holds only up to those)")
        if eps_y is not None and not np.all(np.asarray(eps_y, float) <= self.eps_y):
            raise ValueError(f"{where}: eps_y {np.asarray(eps_y).tolist()} exceeds the set's {self.eps_y.tolist()}")
        if obstacles:
            from .polytope_verify import obstacle_hits

            hits = obstacle_hits(self, obstacles)
            if hits:
                raise ValueError(f"{where}: the polytope meets obstacle {hits[0]}")

    def summary(self) -> str:
        return (f"polytope around {np.array2string(self.x0, precision=3)}: {self.n_faces} faces, "
                f"{self.volume_fraction:.3f} of X, proven slack {self.slack:.3g} > separation {self.separation:.3g}")
