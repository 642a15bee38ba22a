"""Piecewise-affine warps of the plane over a triangulation (thesis 5.1.1)."""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial import Delaunay, QhullError

from morphable.geometry.validation import frozen_copy
from morphable.transforms.base import as_points, find_coincident_pair

__all__ = ["PiecewiseAffine"]

#: Barycentric slack accepted as "inside" a given triangle (points on shared edges).
INSIDE_TOLERANCE = 1e-12


@numba.njit(cache=True, parallel=True, nogil=True)
def _locate(points, corners, tolerance):  # pragma: no cover
    # First triangle (corners (t, 3, 2)) whose barycentric coordinates of each point are
    # all >= -tolerance, else -1. Brute force O(p t): for given (non-Delaunay) meshes.
    p = points.shape[0]
    t = corners.shape[0]
    found = np.full(p, -1, dtype=np.int64)
    for k in numba.prange(p):
        x = points[k, 0]
        y = points[k, 1]
        for j in range(t):
            ax = corners[j, 0, 0]
            ay = corners[j, 0, 1]
            e1x = corners[j, 1, 0] - ax
            e1y = corners[j, 1, 1] - ay
            e2x = corners[j, 2, 0] - ax
            e2y = corners[j, 2, 1] - ay
            det = e1x * e2y - e2x * e1y
            px = x - ax
            py = y - ay
            beta = (px * e2y - e2x * py) / det
            gamma = (e1x * py - px * e1y) / det
            if beta >= -tolerance and gamma >= -tolerance and 1.0 - beta - gamma >= -tolerance:
                found[k] = j
                break
    return found


@numba.njit(cache=True, parallel=True, nogil=True)
def _nearest(points, corners):  # pragma: no cover
    # Index of the triangle nearest (Euclidean distance to its closed region) each point.
    p = points.shape[0]
    t = corners.shape[0]
    best = np.empty(p, dtype=np.int64)
    for k in numba.prange(p):
        x = points[k, 0]
        y = points[k, 1]
        best_d2 = np.inf
        best_j = 0
        for j in range(t):
            nearest_d2 = np.inf
            for e in range(3):
                ax = corners[j, e, 0]
                ay = corners[j, e, 1]
                bx = corners[j, (e + 1) % 3, 0] - ax
                by = corners[j, (e + 1) % 3, 1] - ay
                length2 = bx * bx + by * by
                s = ((x - ax) * bx + (y - ay) * by) / length2
                s = min(max(s, 0.0), 1.0)
                dx = x - ax - s * bx
                dy = y - ay - s * by
                nearest_d2 = min(nearest_d2, dx * dx + dy * dy)
            if nearest_d2 < best_d2:
                best_d2 = nearest_d2
                best_j = j
        best[k] = best_j
    return best


@dataclass(frozen=True, eq=False)
class PiecewiseAffine:
    """A warp that is affine on each triangle of the source landmarks (thesis 5.1.1).

    A point inside source triangle ``(a, b, c)`` with barycentric coordinates
    ``(alpha, beta, gamma)`` maps to ``alpha T_a + beta T_b + gamma T_c``. Build with
    :meth:`fit`.

    Attributes
    ----------
    source, target : (l, 2) float64
        Landmarks, caller's units.
    triangles : (t, 3) int64
        Triangles over the landmark indices.
    matrices : (t, 2, 3) float64
        Per-triangle affine map: ``target = M @ [x, y, 1]``.
    extrapolate : bool
        Behaviour outside the triangulated region: ``False`` gives NaN rows;
        ``True`` applies the affine map of the nearest triangle (distance to its closed
        region; ties go to the lower index).

    Examples
    --------
    >>> source = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    >>> pwa = PiecewiseAffine.fit(source, 2 * source)
    >>> pwa.apply(np.array([[0.25, 0.5], [5.0, 5.0]]))
    array([[0.5, 1. ],
           [nan, nan]])
    """

    source: np.ndarray
    target: np.ndarray
    triangles: np.ndarray
    matrices: np.ndarray
    extrapolate: bool
    _delaunay: Delaunay | None

    @classmethod
    def fit(
        cls,
        source: np.ndarray,
        target: np.ndarray,
        *,
        triangles: np.ndarray | None = None,
        extrapolate: bool = False,
    ) -> PiecewiseAffine:
        """Fit a piecewise-affine warp from ``source`` to ``target`` landmarks.

        Parameters
        ----------
        source, target : (l, 2) float
            Corresponding landmarks, ``l >= 3``.
        triangles : (t, 3) int, optional, keyword-only
            Triangles over landmark indices. Default: the Delaunay triangulation of
            ``source`` (``scipy.spatial.Delaunay``). Given triangles must not be
            degenerate; where they overlap, the first containing one is used.
        extrapolate : bool, keyword-only
            Outside the triangles: NaN (``False``, default) or the nearest triangle's
            affine map (``True``).

        Raises
        ------
        ValueError
            Wrong shapes, NaN/inf, coincident or all-collinear landmarks (Delaunay case),
            out-of-range indices or zero-area triangles.
        """
        source = as_points(source, "source landmarks", dims=(2,), min_rows=3)
        target = as_points(target, "target landmarks", dims=(2,))
        if len(target) != len(source):
            raise ValueError(f"source has {len(source)} landmarks but target has {len(target)}")
        delaunay = None
        if triangles is None:
            pair = find_coincident_pair(source)
            if pair is not None:
                raise ValueError(f"source landmarks {pair[0]} and {pair[1]} coincide")
            try:
                delaunay = Delaunay(source)
            except QhullError as error:
                first_line = str(error).strip().splitlines()[0]
                raise ValueError(f"cannot triangulate the source landmarks: {first_line}") from None
            triangles = delaunay.simplices.astype(np.int64)
        else:
            triangles = np.asarray(triangles)
            if not np.issubdtype(triangles.dtype, np.integer):
                raise ValueError(f"triangles must hold integers, got {triangles.dtype}")
            triangles = triangles.astype(np.int64)
            if triangles.ndim != 2 or triangles.shape[1] != 3 or len(triangles) == 0:
                raise ValueError(f"triangles must have shape (t, 3), t > 0, got {triangles.shape}")
            if triangles.min() < 0 or triangles.max() >= len(source):
                raise ValueError(f"triangle index out of range ({len(source)} landmarks)")
        corners = source[triangles]  # (t, 3, 2)
        e1 = corners[:, 1] - corners[:, 0]
        e2 = corners[:, 2] - corners[:, 0]
        area2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        extent = float(np.ptp(source, axis=0).max())
        flat = np.abs(area2) <= 1e-14 * extent**2
        if flat.any():
            raise ValueError(f"triangle {int(np.flatnonzero(flat)[0])} has zero area")
        # M (2x3) solves M @ [corner; 1] = target corner for the three corners.
        homogeneous = np.concatenate([corners, np.ones((len(triangles), 3, 1))], axis=2)
        matrices = np.linalg.solve(homogeneous, target[triangles]).transpose(0, 2, 1)
        return cls(
            frozen_copy(source),
            frozen_copy(target),
            frozen_copy(triangles, np.int64),
            frozen_copy(matrices),
            bool(extrapolate),
            delaunay,
        )

    def locate(self, points: np.ndarray) -> np.ndarray:
        """Index of the triangle containing each ``(p, 2)`` point, ``-1`` outside."""
        points = as_points(points, "points", dims=(2,))
        if self._delaunay is not None:
            return self._delaunay.find_simplex(points).astype(np.int64)
        return _locate(np.ascontiguousarray(points), self.source[self.triangles], INSIDE_TOLERANCE)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Warp ``(p, 2)`` points; returns ``(p, 2)`` float64 (NaN rows outside, unless
        ``extrapolate``)."""
        points = as_points(points, "points", dims=(2,))
        which = self.locate(points)
        outside = which < 0
        if self.extrapolate and outside.any():
            corners = self.source[self.triangles]
            which[outside] = _nearest(np.ascontiguousarray(points[outside]), corners)
            outside[:] = False
        chosen = self.matrices[np.where(outside, 0, which)]  # (p, 2, 3)
        out = np.einsum("pij,pj->pi", chosen[:, :, :2], points) + chosen[:, :, 2]
        out[outside] = np.nan
        return out

    def inverse(self) -> PiecewiseAffine:
        """The warp from ``target`` back to ``source`` over the **same** triangles.

        Exact inverse wherever the target triangles do not overlap (no fold-overs);
        ``ValueError`` if a target triangle is degenerate.
        """
        return PiecewiseAffine.fit(
            self.target, self.source, triangles=self.triangles, extrapolate=self.extrapolate
        )

    def __repr__(self) -> str:
        return (
            f"PiecewiseAffine(n_landmarks={len(self.source)}, n_triangles={len(self.triangles)}, "
            f"extrapolate={self.extrapolate})"
        )
