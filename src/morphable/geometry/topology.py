"""Connectivity of triangle meshes: edges and the triangles that share them.

Pure functions of a ``(m, 3)`` integer triangle list; no geometry is involved.
"""

from __future__ import annotations

import numpy as np

__all__ = ["adjacent_triangles", "unique_edges"]


def _edge_keys(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3m,) undirected edge keys of every triangle side, and the largest vertex index + 1.

    Side ``k`` of triangle ``t`` (row ``k * m + t``) joins corners ``k`` and ``k + 1``.
    """
    triangles = np.asarray(triangles, dtype=np.int64)
    n = int(triangles.max()) + 1 if triangles.size else 0
    a = triangles[:, [0, 1, 2]].T.ravel()
    b = triangles[:, [1, 2, 0]].T.ravel()
    return np.minimum(a, b) * np.int64(n) + np.maximum(a, b), np.int64(n)


def unique_edges(triangles: np.ndarray) -> np.ndarray:
    """(e, 2) int64 undirected edges of a triangle list, each once, sorted.

    Examples
    --------
    >>> unique_edges(np.array([[0, 1, 2], [0, 2, 3]])).tolist()
    [[0, 1], [0, 2], [0, 3], [1, 2], [2, 3]]
    """
    keys, n = _edge_keys(triangles)
    if keys.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    keys = np.unique(keys)
    return np.column_stack([keys // n, keys % n])


def adjacent_triangles(triangles: np.ndarray) -> np.ndarray:
    """(p, 2) int64 pairs of triangles that share an edge (interior edges of the mesh).

    An edge shared by more than two triangles (a non-manifold edge) gives one pair for
    each consecutive two of its triangles.

    Examples
    --------
    >>> adjacent_triangles(np.array([[0, 1, 2], [0, 2, 3], [3, 2, 4]])).tolist()
    [[0, 1], [1, 2]]
    """
    keys, _ = _edge_keys(triangles)
    if keys.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    m = len(keys) // 3
    owner = np.arange(len(keys)) % m
    order = np.argsort(keys, kind="stable")
    keys, owner = keys[order], owner[order]
    same = keys[1:] == keys[:-1]
    pairs = np.column_stack([owner[:-1][same], owner[1:][same]])
    pairs.sort(axis=1)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
