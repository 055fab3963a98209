"""Planning: the reachability-guided RRT on OMPL (``rrt.py``) and Dijkstra reference paths (``paths.py``).

OMPL is imported only when ``plan`` runs.
"""
from .paths import dijkstra_path, edge_weights_l1, path_length_l1, tree_path
from .rrt import PlanningError, PlanResult, plan

__all__ = ["plan", "PlanResult", "PlanningError", "dijkstra_path", "edge_weights_l1", "path_length_l1", "tree_path"]
