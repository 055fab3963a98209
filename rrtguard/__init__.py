"""rrtguard: plan with a reachability-guided RRT, track with a certified MILP safety guard.

Implements Li, Li, Girard, Kolmanovsky, "System-level Safety Guard: Safe Tracking Control through
Uncertain Neural Network Dynamics Models" (L4DC 2024), with the errata listed in the README.
"""
from .boxes import Box
from .model import ReluMLP

__all__ = ["Box", "ReluMLP", "SafetyGuard", "GuardOptions", "GuardProblem", "GuardResult", "GuardStatus",
           "MeasuredSet", "InvariantSet", "PolytopeSet", "PolytopePolicy", "design_polytope", "guard_from_map",
           "load_model", "load_model_with_extras", "save_onnx", "load_scenario", "make_platform", "track", "fit"]
__version__ = "0.1.0"


_LAZY = {"SafetyGuard": "control.guard", "GuardOptions": "control.ladder", "GuardProblem": "control.problem",
         "GuardResult": "control.result", "GuardStatus": "control.result", "InvariantSet": "control.invariant",
         "MeasuredSet": "measurement", "load_scenario": "systems", "make_platform": "systems", "track": "tracking",
         "guard_from_map": "systems", "PolytopeSet": "control.polytope", "PolytopePolicy": "control.polytope_policy",
         "design_polytope": "control.polytope_design",
         "load_model": "io", "load_model_with_extras": "io", "save_onnx": "io", "fit": "learning.fit"}


def __getattr__(name):
    # the guard pulls in cvxpy and HiGHS, the systems their models: import them only when asked for
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'rrtguard' has no attribute {name!r}")
