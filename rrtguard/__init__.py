"""rrtguard: plan with a reachability-guided RRT, track with a certified MILP safety guard.

Implements Li, Li, Girard, Kolmanovsky, "System-level Safety Guard: Safe Tracking Control through
Uncertain Neural Network Dynamics Models" (L4DC 2024), with the errata listed in the README.
"""
from .boxes import Box
from .model import ReluMLP

__all__ = ["Box", "ReluMLP", "SafetyGuard"]
__version__ = "0.1.0"


def __getattr__(name):
    # the guard pulls in cvxpy and HiGHS; import it only when asked for
    if name == "SafetyGuard":
        from .control.guard import SafetyGuard

        return SafetyGuard
    raise AttributeError(f"module 'rrtguard' has no attribute {name!r}")
