"""The certified MILP safety guard (paper eq. (mip)) and its independent certificate.

``SafetyGuard`` (guard.py) builds and solves the MILP each step; ``certify`` (certificate.py) rechecks a
control by plain interval propagation; formulation.py writes the MILP in solver-neutral sparse form;
highs_backend.py / cvxpy_backend.py solve it.  No solver is imported until a guard is built.
"""
from .certificate import Certificate, certify
from .guard import GuardResult, SafetyGuard

__all__ = ["SafetyGuard", "GuardResult", "certify", "Certificate"]
