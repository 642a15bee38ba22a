"""Is a mesh a plausible face surface? Folds and spikes, counted.

A registered face or a model instance can have a good mean error and still be one that
a face researcher rejects on sight: fins where the unseen side of the head was
extrapolated, tears where the cheek folds over itself. Two counts catch them:

folds
    Interior edges whose two triangles' normals are more than :data:`FOLD_ANGLE_DEG`
    apart. A smooth face surface bends by a few degrees between neighbouring triangles
    of a millimetre-scale mesh; a fold or a fin turns the surface back on itself.
spikes
    Edges longer than :data:`SPIKE_FACTOR` times the mesh's median edge length: a vertex
    dragged away from its neighbours (into a lip gap, across a hole, out to a flyaway
    rim triangle).

Both are shares of the edges (interior edges for folds, all edges for spikes), so meshes
of any resolution compare; the same counts on the true surface give the floor that a
registration is judged against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphable.geometry.ops import triangle_normals
from morphable.geometry.topology import adjacent_triangles, unique_edges

__all__ = [
    "FOLD_ANGLE_DEG",
    "MAX_FOLD_SHARE",
    "MAX_SPIKE_SHARE",
    "SPIKE_FACTOR",
    "Plausibility",
    "PlausibilityCheck",
    "plausibility",
]

#: Adjacent triangles whose normals are more than this far apart make a fold, degrees.
FOLD_ANGLE_DEG = 60.0
#: An edge longer than this multiple of the median edge length is a spike.
SPIKE_FACTOR = 4.0
#: A face with more than this share of its interior edges folded is implausible.
MAX_FOLD_SHARE = 0.01
#: A face with more than this share of its edges spiked is implausible.
MAX_SPIKE_SHARE = 0.005


@dataclass(frozen=True)
class Plausibility:
    """Fold and spike counts of one mesh (:func:`plausibility`).

    Attributes
    ----------
    folds : int
        Interior edges whose triangles' normals differ by more than the fold angle.
    interior_edges : int
        Edges shared by two triangles (pairs with a degenerate, zero-area triangle are
        left out: they have no normal).
    spikes : int
        Edges longer than the spike factor times the median edge length.
    edges : int
        All edges.
    """

    folds: int
    interior_edges: int
    spikes: int
    edges: int

    @property
    def fold_share(self) -> float:
        """Folds as a fraction of the interior edges (0 for a mesh with none)."""
        return self.folds / self.interior_edges if self.interior_edges else 0.0

    @property
    def spike_share(self) -> float:
        """Spikes as a fraction of all edges (0 for a mesh with none)."""
        return self.spikes / self.edges if self.edges else 0.0

    @property
    def plausible(self) -> bool:
        """No more folds than :data:`MAX_FOLD_SHARE`, no more spikes than
        :data:`MAX_SPIKE_SHARE`."""
        return self.fold_share <= MAX_FOLD_SHARE and self.spike_share <= MAX_SPIKE_SHARE

    def reason(self) -> str:
        """What makes the mesh implausible, in words ("" when it is plausible)."""
        parts = []
        if self.fold_share > MAX_FOLD_SHARE:
            parts.append(f"{100 * self.fold_share:.2f} % of edges folded (> {FOLD_ANGLE_DEG:g}°)")
        if self.spike_share > MAX_SPIKE_SHARE:
            parts.append(
                f"{100 * self.spike_share:.2f} % of edges spiked (> {SPIKE_FACTOR:g}× median)"
            )
        return "; ".join(parts)

    def as_dict(self) -> dict:
        return {
            "folds": self.folds,
            "interior_edges": self.interior_edges,
            "fold_share": self.fold_share,
            "spikes": self.spikes,
            "edges": self.edges,
            "spike_share": self.spike_share,
            "plausible": self.plausible,
        }


class PlausibilityCheck:
    """Folds and spikes of many meshes that share one triangle list.

    The topology (adjacent triangle pairs, edges) is found once; :meth:`of` then costs a
    few vectorised passes over one mesh's points.

    Parameters
    ----------
    triangles : (m, 3) int
        Vertex indices of each triangle.
    """

    def __init__(self, triangles: np.ndarray):
        self.triangles = np.asarray(triangles, dtype=np.int64)
        self._pairs = adjacent_triangles(self.triangles)
        self._edges = unique_edges(self.triangles)

    def of(self, points: np.ndarray) -> Plausibility:
        """Count the folds and spikes of the mesh with these ``(n, 3)`` points, mm."""
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (n, 3), got {points.shape}")
        if self.triangles.size == 0:
            return Plausibility(0, 0, 0, 0)
        normals = triangle_normals(points, self.triangles)
        a, b = normals[self._pairs[:, 0]], normals[self._pairs[:, 1]]
        has_normal = (np.linalg.norm(a, axis=1) > 0.5) & (np.linalg.norm(b, axis=1) > 0.5)
        cosine = np.einsum("ij,ij->i", a[has_normal], b[has_normal])
        folds = int(np.count_nonzero(cosine < np.cos(np.radians(FOLD_ANGLE_DEG))))
        lengths = np.linalg.norm(points[self._edges[:, 0]] - points[self._edges[:, 1]], axis=1)
        spikes = int(np.count_nonzero(lengths > SPIKE_FACTOR * np.median(lengths)))
        return Plausibility(
            folds=folds,
            interior_edges=int(np.count_nonzero(has_normal)),
            spikes=spikes,
            edges=len(self._edges),
        )


def plausibility(points: np.ndarray, triangles: np.ndarray) -> Plausibility:
    """Count the folds and spikes of a mesh (module docstring).

    Parameters
    ----------
    points : (n, 3) float
        Vertices, mm (any frame: the counts do not depend on it).
    triangles : (m, 3) int
        Vertex indices of each triangle.

    Returns
    -------
    Plausibility

    Examples
    --------
    Two triangles folded onto each other along their shared edge:

    >>> points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.9, 0.9, 0.1]], float)
    >>> plausibility(points, np.array([[0, 1, 2], [1, 3, 2]])).folds
    0
    >>> plausibility(points, np.array([[0, 1, 2], [1, 2, 3]])).folds
    1
    """
    return PlausibilityCheck(triangles).of(points)
