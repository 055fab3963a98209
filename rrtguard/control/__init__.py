"""The certified MILP safety guard (paper eq. (mip)) and its independent certificate.

``SafetyGuard`` (guard.py) builds and solves the MILP each step; ``certify`` (certificate.py) rechecks a
control by plain interval propagation; formulation.py declares each block of the MILP once (milp.py: the
sparse form and its builder), layout_cache.py replays a known layout's step-dependent numbers;
highs_backend.py / cvxpy_backend.py / bnb_backend.py solve it (solver.py: the outcome type, tolerances and
the backend protocol they share); trust.py: the trust region around a hint (the last plan shifted).  No
solver is imported until a guard is built.
"""
from .certificate import Certificate, certify
from .guard import GuardResult, GuardStatus, SafetyGuard

__all__ = ["SafetyGuard", "GuardResult", "GuardStatus", "certify", "Certificate"]
