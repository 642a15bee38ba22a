"""The transform protocol, composition, and input checks shared by the transforms.

A transform is a value with ``apply(points) -> points``; some also have ``inverse()``.
Transforms chain with :func:`compose`, which applies them **left to right**:
``compose(a, b).apply(x) == b.apply(a.apply(x))`` — the order in which a pipeline reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "Composition",
    "InvertibleTransform",
    "Transform",
    "as_points",
    "compose",
    "find_coincident_pair",
]


@runtime_checkable
class Transform(Protocol):
    """Anything that maps an ``(n, d)`` array of points to an ``(n, d')`` array."""

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map ``points`` ``(n, d)`` to new points ``(n, d')`` (a new array)."""
        ...


@runtime_checkable
class InvertibleTransform(Transform, Protocol):
    """A transform that can also return its inverse (exact, unless its class says not)."""

    def inverse(self) -> Transform:
        """The transform undoing this one."""
        ...


@dataclass(frozen=True)
class Composition:
    """Transforms applied one after another, **first to last** (left to right).

    Parameters
    ----------
    transforms : tuple of Transform
        ``transforms[0]`` is applied first.

    Examples
    --------
    >>> from morphable.transforms import Similarity
    >>> shift = Similarity(np.eye(2), 1.0, [1.0, 0.0])
    >>> double = Similarity(np.eye(2), 2.0)
    >>> compose(shift, double).apply(np.array([[0.0, 0.0]]))  # (0 + 1) * 2
    array([[2., 0.]])
    """

    transforms: tuple

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Apply every transform in order; returns a new array."""
        out = np.asarray(points, dtype=np.float64)
        for transform in self.transforms:
            out = transform.apply(out)
        return out

    def inverse(self) -> Composition:
        """The inverses in reverse order; ``TypeError`` if a member has no ``inverse``."""
        inverses = []
        for k, transform in enumerate(reversed(self.transforms)):
            if not hasattr(transform, "inverse"):
                index = len(self.transforms) - 1 - k
                name = type(transform).__name__
                raise TypeError(f"transform {index} of the composition ({name}) has no inverse")
            inverses.append(transform.inverse())
        return Composition(tuple(inverses))

    def __len__(self) -> int:
        return len(self.transforms)


def compose(*transforms: Transform) -> Composition:
    """Chain transforms, applied **left to right**; nested compositions are flattened.

    ``compose(a, b, c).apply(x) == c.apply(b.apply(a.apply(x)))``.
    """
    flat: list = []
    for transform in transforms:
        if isinstance(transform, Composition):
            flat.extend(transform.transforms)
        elif hasattr(transform, "apply"):
            flat.append(transform)
        else:
            raise TypeError(f"compose() takes transforms, got {type(transform).__name__}")
    return Composition(tuple(flat))


def as_points(
    points, name: str, *, dims: tuple[int, ...] = (2, 3), min_rows: int = 0
) -> np.ndarray:
    """Validate ``points`` as a finite float64 ``(n, d)`` array with ``d`` in ``dims``.

    Returns a float64 array (a copy only if conversion was needed; never written to).
    Raises ``ValueError`` naming ``name`` on a wrong shape, too few rows or NaN/inf.
    """
    try:
        array = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a numeric array: {error}") from None
    if array.ndim != 2 or array.shape[1] not in dims:
        want = " or ".join(f"(n, {d})" for d in dims)
        raise ValueError(f"{name} must have shape {want}, got {array.shape}")
    if len(array) < min_rows:
        raise ValueError(f"{name} needs at least {min_rows} points, got {len(array)}")
    if not np.isfinite(array).all():
        bad = int(np.flatnonzero(~np.isfinite(array).all(axis=1))[0])
        raise ValueError(f"{name} holds NaN or inf (first at row {bad})")
    return array


def find_coincident_pair(points: np.ndarray, *, rtol: float = 1e-12) -> tuple[int, int] | None:
    """The first pair ``(i, j)``, ``i < j``, of points closer than ``rtol`` × their extent.

    Parameters
    ----------
    points : (n, d) float64
    rtol : float
        Distance threshold relative to the largest coordinate range of ``points``
        (an exact duplicate is always caught).

    Returns
    -------
    tuple of int or None

    Examples
    --------
    >>> find_coincident_pair(np.array([[0.0, 0], [1, 0], [0, 1], [1, 0]]))
    (1, 3)
    """
    if len(points) < 2:
        return None
    threshold = rtol * float(np.ptp(points, axis=0).max())
    pairs = cKDTree(points).query_pairs(threshold, output_type="ndarray")
    if len(pairs) == 0:
        return None
    i, j = min((int(a), int(b)) for a, b in np.sort(pairs, axis=1))
    return i, j
