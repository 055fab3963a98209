"""Bounds on user-given sizes, each checked in one place (the CLI flag, the map key and the Python API call it).

The guard's horizon N: the MILP of eq. (mip) over N steps has N copies of every block, so its binaries grow at
least linearly in N (more: the reach of later steps meets more obstacles) and a MILP's worst-case time
exponentially in its binaries.  Measured here (robot maze, 17 obstacles, first ``solve``; README "Map files"):
N = 10 has 73 binaries and takes 1.4 s, N = 25 505, N = 50 2,033, N = 100 5,183; the shipped car net at N = 10
takes 1.7 s median / 5.5 s p90 per step (README "Figures").  A step of a real system lasts 0.1-1 s, so no N
beyond a few tens can run in time: ``MAX_HORIZON`` = 50 rejects the values that only hang (``--horizon 1000``
did not finish one step in 2 minutes) and keeps 5x the largest horizon anyone has run legal.  Plain Python.
"""
from __future__ import annotations

__all__ = ["MAX_HORIZON", "horizon_problem", "check_horizon"]

#: the largest guard horizon N accepted anywhere (module docstring)
MAX_HORIZON = 50


def horizon_problem(value) -> str:
    """'' when ``value`` is a valid guard horizon (an integer 1 <= N <= MAX_HORIZON, never a bool), else what
    is wrong with it (for an error message)."""
    import numbers

    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        return f"must be an integer in 1..{MAX_HORIZON}, got {value!r}"
    if not 1 <= int(value) <= MAX_HORIZON:
        return f"must be an integer in 1..{MAX_HORIZON} (the MILP grows with N; see rrtguard.limits), got {value!r}"
    return ""


def check_horizon(value, where: str = "horizon") -> int:
    """``value`` as an int, or a ValueError ``"<where>: must be ..."``."""
    msg = horizon_problem(value)
    if msg:
        raise ValueError(f"{where}: {msg}")
    return int(value)
