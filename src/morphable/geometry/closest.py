"""Closest points on a triangle mesh: surface distances and surface locations.

Used to measure registrations against ground-truth surfaces and to find a point's
location (triangle + barycentric coordinates) on a mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial import cKDTree

__all__ = ["SurfacePoints", "closest_points_on_mesh", "vertex_triangle_adjacency"]


@dataclass(frozen=True, eq=False)
class SurfacePoints:
    """Closest surface points of a set of queries.

    Attributes
    ----------
    points : (p, 3) float64
        The closest point on the mesh of each query, in the mesh's frame and unit.
    triangles : (p,) int64
        The triangle each closest point lies on.
    barycentric : (p, 3) float64
        Its barycentric coordinates in that triangle (non-negative, summing to 1).
    distances : (p,) float64
        Euclidean distance from query to closest point.
    """

    points: np.ndarray
    triangles: np.ndarray
    barycentric: np.ndarray
    distances: np.ndarray


def vertex_triangle_adjacency(
    triangles: np.ndarray, n_points: int
) -> tuple[np.ndarray, np.ndarray]:
    """CSR adjacency from vertices to the triangles that use them.

    Returns
    -------
    offsets : (n_points + 1,) int64
    indices : (3 m,) int64
        The triangles of vertex ``v`` are ``indices[offsets[v]:offsets[v + 1]]``.
    """
    flat = np.asarray(triangles, dtype=np.int64).ravel()
    order = np.argsort(flat, kind="stable")
    counts = np.bincount(flat, minlength=n_points)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return offsets, (order // 3).astype(np.int64)


@numba.njit(cache=True, inline="always")
def _dot(ax, ay, az, bx, by, bz):
    return ax * bx + ay * by + az * bz


@numba.njit(cache=True, inline="always")
def _closest_on_triangle(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Closest point of triangle abc to p: barycentric (u, v, w) (Ericson, RTCD 5.1.5).

    Scalar arithmetic throughout: no temporary arrays in the hot loop.
    """
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    d1 = _dot(abx, aby, abz, px - ax, py - ay, pz - az)
    d2 = _dot(acx, acy, acz, px - ax, py - ay, pz - az)
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    d3 = _dot(abx, aby, abz, px - bx, py - by, pz - bz)
    d4 = _dot(acx, acy, acz, px - bx, py - by, pz - bz)
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return 1.0 - v, v, 0.0
    d5 = _dot(abx, aby, abz, px - cx, py - cy, pz - cz)
    d6 = _dot(acx, acy, acz, px - cx, py - cy, pz - cz)
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return 1.0 - w, 0.0, w
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return 0.0, 1.0 - w, w
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return 1.0 - v - w, v, w


@numba.njit(cache=True)
def _closest_kernel(points, triangles, queries, near, offsets, adjacency):
    p = queries.shape[0]
    out_tri = np.full(p, -1, np.int64)
    out_bary = np.zeros((p, 3))
    out_pt = np.zeros((p, 3))
    out_d2 = np.full(p, np.inf)
    for i in range(p):
        qx, qy, qz = queries[i, 0], queries[i, 1], queries[i, 2]
        for kk in range(near.shape[1]):
            v = near[i, kk]
            if v < 0:
                continue
            for s in range(offsets[v], offsets[v + 1]):
                t = adjacency[s]
                ia, ib, ic = triangles[t, 0], triangles[t, 1], triangles[t, 2]
                ax, ay, az = points[ia, 0], points[ia, 1], points[ia, 2]
                bx, by, bz = points[ib, 0], points[ib, 1], points[ib, 2]
                cx, cy, cz = points[ic, 0], points[ic, 1], points[ic, 2]
                u, vv, w = _closest_on_triangle(qx, qy, qz, ax, ay, az, bx, by, bz, cx, cy, cz)
                x = u * ax + vv * bx + w * cx
                y = u * ay + vv * by + w * cy
                z = u * az + vv * bz + w * cz
                d2 = (x - qx) ** 2 + (y - qy) ** 2 + (z - qz) ** 2
                if d2 < out_d2[i] or (d2 == out_d2[i] and t < out_tri[i]):
                    out_d2[i] = d2
                    out_tri[i] = t
                    out_bary[i, 0] = u
                    out_bary[i, 1] = vv
                    out_bary[i, 2] = w
                    out_pt[i, 0] = x
                    out_pt[i, 1] = y
                    out_pt[i, 2] = z
    return out_pt, out_tri, out_bary, np.sqrt(out_d2)


def closest_points_on_mesh(
    points: np.ndarray,
    triangles: np.ndarray,
    queries: np.ndarray,
    *,
    k: int = 8,
    tree: cKDTree | None = None,
) -> SurfacePoints:
    """The closest point on a triangle mesh to each query point.

    Candidates are the triangles around the ``k`` mesh vertices nearest to the query; the
    answer is exact whenever the closest triangle has one of those vertices as a corner,
    which holds for scan-like meshes (triangles small against the query's distance).

    Parameters
    ----------
    points : (n, 3) float
        Mesh vertices.
    triangles : (m, 3) int
        Mesh triangles; vertices used by no triangle are ignored.
    queries : (p, 3) float
        Query points, same frame and unit as ``points``.
    k : int
        Number of nearest vertices whose triangles are searched.
    tree : scipy.spatial.cKDTree, optional
        A tree over the used vertices' positions, to reuse across calls.

    Returns
    -------
    SurfacePoints

    Examples
    --------
    >>> square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    >>> hit = closest_points_on_mesh(square, np.array([[0, 1, 2], [0, 2, 3]]),
    ...                              np.array([[0.25, 0.5, 2.0]]))
    >>> hit.points.round(6).tolist(), hit.distances.round(6).tolist()
    ([[0.25, 0.5, 0.0]], [2.0])
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    triangles = np.ascontiguousarray(triangles, dtype=np.int64)
    queries = np.ascontiguousarray(queries, dtype=np.float64)
    if len(triangles) == 0:
        raise ValueError("mesh has no triangles")
    used = np.unique(triangles)
    if tree is None:
        tree = cKDTree(points[used])
    k = min(k, len(used))
    _, near = tree.query(queries, k=k)
    near = used[np.asarray(near, dtype=np.int64).reshape(len(queries), k)]
    offsets, adjacency = vertex_triangle_adjacency(triangles, len(points))
    pt, tri, bary, dist = _closest_kernel(points, triangles, queries, near, offsets, adjacency)
    return SurfacePoints(pt, tri, bary, dist)
