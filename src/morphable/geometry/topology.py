"""Connectivity of triangle meshes: edges, boundaries, the triangles that share an edge
and the graph Laplacian of the edges.

Pure functions of a ``(m, 3)`` integer triangle list; no geometry is involved. A
*boundary* edge is used by exactly one triangle: the open rim of a scan and the borders
of its holes.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse

__all__ = [
    "adjacent_triangles",
    "boundary_edge_count",
    "boundary_sides",
    "boundary_vertices",
    "graph_laplacian",
    "unique_edges",
]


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


def _single(keys: np.ndarray) -> np.ndarray:
    """(k,) bool: the keys that occur exactly once in ``keys``."""
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    return counts[inverse.ravel()] == 1


def boundary_sides(triangles: np.ndarray) -> np.ndarray:
    """(m, 3) bool: the side of each triangle opposite corner ``k`` is a boundary edge.

    The side opposite corner ``k`` joins corners ``k + 1`` and ``k + 2`` (mod 3).

    Examples
    --------
    >>> boundary_sides(np.array([[0, 1, 2], [0, 2, 3]])).tolist()
    [[True, False, True], [True, True, False]]
    """
    keys, _ = _edge_keys(triangles)
    if keys.size == 0:
        return np.zeros((0, 3), dtype=bool)
    # rows of _edge_keys: side k joins corners k and k + 1, so the side opposite corner
    # k is side k + 1
    return _single(keys).reshape(3, -1).T[:, [1, 2, 0]]


def boundary_vertices(triangles: np.ndarray, n_points: int) -> np.ndarray:
    """(n_points,) bool: vertices on an edge used by exactly one triangle.

    Parameters
    ----------
    triangles : (m, 3) int
        Vertex indices, each below ``n_points``.
    n_points : int
        Number of vertices of the mesh.

    Examples
    --------
    >>> boundary_vertices(np.array([[0, 1, 2], [0, 2, 3]]), 5).tolist()
    [True, True, True, True, False]
    """
    triangles = np.asarray(triangles, dtype=np.int64)
    single = boundary_sides(triangles)
    on_edge = np.zeros(n_points, dtype=bool)
    on_edge[triangles[:, [1, 2, 0]][single]] = True
    on_edge[triangles[:, [2, 0, 1]][single]] = True
    return on_edge


def boundary_edge_count(triangles: np.ndarray) -> int:
    """Number of edges used by exactly one triangle (the open rim and hole borders).

    Examples
    --------
    >>> boundary_edge_count(np.array([[0, 1, 2], [0, 2, 3]]))
    4
    """
    return int(np.count_nonzero(boundary_sides(triangles)))


def graph_laplacian(triangles: np.ndarray, n_points: int) -> scipy.sparse.csr_matrix:
    """(n_points, n_points) graph Laplacian (degree minus adjacency) of the triangle edges.

    Every edge weighs 1 (the combinatorial, "umbrella" Laplacian); rows sum to zero.

    Parameters
    ----------
    triangles : (m, 3) int
        Vertex indices, each below ``n_points``.
    n_points : int
        Number of vertices of the mesh.

    Examples
    --------
    >>> graph_laplacian(np.array([[0, 1, 2]]), 4).toarray().astype(int).tolist()
    [[2, -1, -1, 0], [-1, 2, -1, 0], [-1, -1, 2, 0], [0, 0, 0, 0]]
    """
    edges = unique_edges(triangles)
    ones = np.ones(len(edges))
    adjacency = scipy.sparse.coo_matrix(
        (np.r_[ones, ones], (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
        shape=(n_points, n_points),
    ).tocsr()
    return (scipy.sparse.diags(np.asarray(adjacency.sum(axis=1)).ravel()) - adjacency).tocsr()
