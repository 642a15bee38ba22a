"""Mesh connectivity (morphable.geometry.topology): edges, boundaries, the Laplacian."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.geometry.topology import (
    adjacent_triangles,
    boundary_edge_count,
    boundary_sides,
    boundary_vertices,
    graph_laplacian,
    unique_edges,
)


def grid(n: int = 5):
    """(n*n,) vertices of an n x n grid (row-major) and its 2 (n-1)^2 triangles."""
    idx = np.arange(n * n).reshape(n, n)
    triangles = np.concatenate(
        [
            np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:]], -1).reshape(-1, 3),
            np.stack([idx[:-1, :-1], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 3),
        ]
    )
    return n * n, triangles


def random_triangles(rng, n: int, m: int) -> np.ndarray:
    return rng.integers(0, n, size=(m, 3))


def edge_counts(triangles: np.ndarray) -> dict[tuple[int, int], int]:
    """Each undirected edge and how many triangle sides use it, by brute force."""
    counts: dict[tuple[int, int], int] = {}
    for tri in triangles.tolist():
        for k in range(3):
            a, b = tri[(k + 1) % 3], tri[(k + 2) % 3]
            key = (min(a, b), max(a, b))
            counts[key] = counts.get(key, 0) + 1
    return counts


def test_unique_edges_are_every_side_once_in_lexicographic_order(rng):
    triangles = random_triangles(rng, 40, 80)
    edges = unique_edges(triangles)
    assert edges.dtype == np.int64
    assert [tuple(e) for e in edges.tolist()] == sorted(edge_counts(triangles))


def test_boundary_of_a_grid_is_its_outer_ring():
    n_points, triangles = grid(5)
    on = boundary_vertices(triangles, n_points).reshape(5, 5)
    assert on[0].all() and on[-1].all() and on[:, 0].all() and on[:, -1].all()
    assert not on[1:-1, 1:-1].any()
    # 4 sides of 4 edges each
    assert boundary_edge_count(triangles) == 16
    assert boundary_sides(triangles).sum() == 16


def test_boundary_sides_are_the_sides_opposite_each_corner_used_once(rng):
    triangles = random_triangles(rng, 30, 50)
    counts = edge_counts(triangles)
    sides = boundary_sides(triangles)
    assert sides.shape == triangles.shape and sides.dtype == bool
    for t, tri in enumerate(triangles.tolist()):
        for k in range(3):
            a, b = tri[(k + 1) % 3], tri[(k + 2) % 3]
            assert sides[t, k] == (counts[(min(a, b), max(a, b))] == 1)
    assert boundary_edge_count(triangles) == sum(c == 1 for c in counts.values())


def test_boundary_vertices_are_the_ends_of_boundary_edges(rng):
    triangles = random_triangles(rng, 30, 50)
    ends = {v for edge, c in edge_counts(triangles).items() if c == 1 for v in edge}
    on = boundary_vertices(triangles, 33)  # three vertices beyond every triangle
    assert on.shape == (33,)
    assert set(np.flatnonzero(on).tolist()) == ends


def test_closed_surface_has_no_boundary():
    tetrahedron = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [0, 2, 3]])
    assert not boundary_vertices(tetrahedron, 4).any()
    assert boundary_edge_count(tetrahedron) == 0
    assert len(adjacent_triangles(tetrahedron)) == 6


@pytest.mark.parametrize("dtype", [np.int32, np.int64])
def test_graph_laplacian_is_degree_minus_adjacency(rng, dtype):
    triangles = random_triangles(rng, 25, 30).astype(dtype)
    lap = graph_laplacian(triangles, 27)
    assert lap.format == "csr" and lap.shape == (27, 27)
    dense = np.zeros((27, 27))
    for a, b in edge_counts(triangles):
        if a != b:
            dense[a, b] = dense[b, a] = -1.0
    np.fill_diagonal(dense, -dense.sum(axis=1))
    np.testing.assert_array_equal(lap.toarray(), dense)
    np.testing.assert_array_equal(np.asarray(lap.sum(axis=1)).ravel(), 0.0)


def test_empty_triangle_list():
    empty = np.zeros((0, 3), dtype=np.int64)
    assert unique_edges(empty).shape == (0, 2)
    assert boundary_sides(empty).shape == (0, 3)
    assert not boundary_vertices(empty, 3).any()
    assert boundary_edge_count(empty) == 0
    assert graph_laplacian(empty, 3).nnz == 0
