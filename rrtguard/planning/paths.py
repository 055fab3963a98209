"""Shortest reference paths over the planner's graph: Dijkstra with l1 edge weights (paper section 4).

The paper picks, among the tree's routes from x_0 to x_g, the one of least l1 length; on a tree that is
its unique route, but the functions work on any directed graph (parallel edges keep their lightest copy).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["edge_weights_l1", "dijkstra_path", "tree_path", "path_length_l1"]


def edge_weights_l1(nodes: np.ndarray, edges: np.ndarray, dims: Sequence[int] = (0, 1)) -> np.ndarray:
    """l1 length of every edge (i, j) over the position dimensions ``dims``."""
    nodes = np.asarray(nodes, dtype=np.float64)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    d = list(dims)
    return np.abs(nodes[edges[:, 1]][:, d] - nodes[edges[:, 0]][:, d]).sum(axis=1)


def dijkstra_path(n_nodes: int, edges: np.ndarray, weights: np.ndarray, source: int, target: int,
                  directed: bool = True) -> tuple[list[int], float]:
    """Least-cost path ``source -> target`` as node indices (both ends included) and its cost.

    Raises ``ValueError`` on negative weights or when ``target`` cannot be reached.
    """
    from scipy.sparse import csr_array
    from scipy.sparse.csgraph import dijkstra

    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape[0] != edges.shape[0]:
        raise ValueError(f"dijkstra_path: {edges.shape[0]} edges but {w.shape[0]} weights")
    if np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError("dijkstra_path: weights must be finite and >= 0")
    for name, v in (("source", source), ("target", target)):
        if not 0 <= v < n_nodes:
            raise ValueError(f"dijkstra_path: {name} {v} is not a node index (0..{n_nodes - 1})")
    if source == target:
        return [int(source)], 0.0
    if edges.size:
        # keep the lightest of parallel edges; csgraph sums duplicates otherwise
        order = np.lexsort((w, edges[:, 1], edges[:, 0]))
        e, w = edges[order], w[order]
        first = np.r_[True, np.any(e[1:] != e[:-1], axis=1)]
        e, w = e[first], w[first]
        # explicit zeros in a sparse matrix are edges for csgraph, but shift them off 0 so nothing drops them
        w = np.where(w == 0.0, np.finfo(np.float64).tiny, w)
    else:
        e, w = np.zeros((0, 2), np.int64), np.zeros(0)
    G = csr_array((w, (e[:, 0], e[:, 1])), shape=(n_nodes, n_nodes))
    dist, pred = dijkstra(G, directed=directed, indices=int(source), return_predecessors=True)
    if not np.isfinite(dist[target]):
        raise ValueError(f"dijkstra_path: node {target} cannot be reached from node {source}")
    path = [int(target)]
    while path[-1] != source:
        path.append(int(pred[path[-1]]))
    path.reverse()
    return path, float(dist[target])


def tree_path(parents: np.ndarray, target: int) -> list[int]:
    """The unique root-to-``target`` path of a tree given by ``parents`` (-1 at the root)."""
    parents = np.asarray(parents)
    path = [int(target)]
    for _ in range(parents.shape[0]):
        p = int(parents[path[-1]])
        if p < 0:
            path.reverse()
            return path
        path.append(p)
    raise ValueError("tree_path: the parent links contain a cycle")


def path_length_l1(nodes: np.ndarray, path: Sequence[int], dims: Sequence[int] = (0, 1)) -> float:
    """l1 length of a node-index path over the position dimensions."""
    p = np.asarray(nodes, dtype=np.float64)[np.asarray(path, dtype=np.int64)][:, list(dims)]
    return float(np.abs(np.diff(p, axis=0)).sum())
