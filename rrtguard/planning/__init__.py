"""Planning: the reachability-guided RRT on OMPL (``rrt.py``), its settings (``settings.py``) and Dijkstra
reference paths (``paths.py``).

Names are loaded on first use, so ``rrtguard.planning.settings`` stays importable on its own (the map loader
uses it) and OMPL is imported only when ``plan`` runs.
"""
from importlib import import_module

__all__ = ["plan", "PlanResult", "PlanningError", "PlannerSettings", "dijkstra_path", "edge_weights_l1",
           "path_length_l1", "tree_path"]

_HOME = {"plan": "rrt", "PlanResult": "rrt", "PlanningError": "rrt", "PlannerSettings": "settings",
         "dijkstra_path": "paths", "edge_weights_l1": "paths", "path_length_l1": "paths", "tree_path": "paths"}


def __getattr__(name):
    if name in _HOME:
        return getattr(import_module(f".{_HOME[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
