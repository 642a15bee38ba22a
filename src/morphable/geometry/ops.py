"""Pure functions on mesh arrays: normals, areas, barycentric coordinates."""

from __future__ import annotations

import numpy as np

__all__ = [
    "barycentric_coordinates",
    "per_vertex_values",
    "points_in_polygon",
    "triangle_areas",
    "triangle_normals",
    "vertex_normals",
]


def _cross(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    a, b, c = (points[triangles[:, k]] for k in range(3))
    u, v = b - a, c - a
    # written out: np.cross takes about three times as long on (m, 3) arrays
    out = np.empty_like(u)
    out[:, 0] = u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1]
    out[:, 1] = u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2]
    out[:, 2] = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    return out


def triangle_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area of each triangle.

    Parameters
    ----------
    points : (n, 3) float
    triangles : (m, 3) int

    Returns
    -------
    (m,) float64, in the square of the points' unit.
    """
    return 0.5 * np.linalg.norm(_cross(points, triangles), axis=1)


def _normalise(vectors: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(vectors, axis=1, keepdims=True)
    return np.divide(vectors, norm, out=np.zeros_like(vectors), where=norm > 0)


def triangle_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(m, 3) unit normals, right-hand rule on the corner order; zero when degenerate."""
    return _normalise(_cross(points, triangles))


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(n, 3) unit vertex normals: area-weighted mean of the adjacent triangles' normals.

    Vertices in no triangle get a zero normal.
    """
    cross = _cross(points, triangles)  # length = 2 x area: area weighting for free
    corners = np.asarray(triangles).T.ravel()  # every triangle's corners, corner by corner
    n = len(points)
    # one bincount per coordinate sums every corner in one pass (docs/benchmarks.md)
    accumulated = np.stack(
        [np.bincount(corners, weights=np.tile(cross[:, d], 3), minlength=n) for d in range(3)],
        axis=1,
    )
    return _normalise(accumulated)


def barycentric_coordinates(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of points with respect to triangles, in 2D or 3D.

    Parameters
    ----------
    points : (p, d) float
        Query points, one per triangle.
    corners : (p, 3, d) float
        Triangle corners ``a, b, c``.

    Returns
    -------
    (p, 3) float64
        ``(wa, wb, wc)`` summing to 1; for 3D points off the plane, those of the
        point's orthogonal projection onto it. NaN for degenerate triangles.

    Examples
    --------
    >>> barycentric_coordinates(np.array([[0.25, 0.25]]),
    ...                         np.array([[[0, 0], [1, 0], [0, 1]]], float))
    array([[0.5 , 0.25, 0.25]])
    """
    points = np.asarray(points, dtype=np.float64)
    corners = np.asarray(corners, dtype=np.float64)
    a = corners[:, 0]
    v0, v1, v2 = corners[:, 1] - a, corners[:, 2] - a, points - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    denom = d00 * d11 - d01 * d01
    with np.errstate(divide="ignore", invalid="ignore"):
        wb = (d11 * d20 - d01 * d21) / denom
        wc = (d00 * d21 - d01 * d20) / denom
    return np.stack([1.0 - wb - wc, wb, wc], axis=1)


def per_vertex_values(
    triangles: np.ndarray, triangles_attr: np.ndarray, values: np.ndarray, n_points: int
) -> np.ndarray | None:
    """Collapse a per-corner attribute to per-vertex when every vertex has one value.

    Parameters
    ----------
    triangles : (m, 3) int
        Vertex index of each corner.
    triangles_attr : (m, 3) int
        Index into ``values`` of each corner.
    values : (k, c) float
    n_points : int

    Returns
    -------
    (n_points, c) float64 or None
        None when some vertex has corners with different values (a seam). Vertices in no
        triangle get NaN.
    """
    out = np.full((n_points, values.shape[1]), np.nan)
    flat_v = triangles.ravel()
    flat_a = values[triangles_attr.ravel()]
    out[flat_v] = flat_a
    if not np.array_equal(out[flat_v], flat_a):
        return None
    return out


def points_in_polygon(xy: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(p,) bool: even-odd point-in-polygon test of ``xy`` (p, 2) in a closed polygon
    ``(q, 2)`` (its last corner joins its first).

    Examples
    --------
    >>> square = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    >>> points_in_polygon(np.array([[1.0, 1.0], [3.0, 1.0]]), square).tolist()
    [True, False]
    """
    inside = np.zeros(len(xy), dtype=bool)
    x, y = xy[:, 0], xy[:, 1]
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
        crosses = (a[1] > y) != (b[1] > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = a[0] + (y - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
        inside ^= crosses & (x < xc)
    return inside
