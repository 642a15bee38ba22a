"""Similarity transforms ``x -> s R x + t`` in 2D and 3D, as immutable values."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphable.geometry.validation import frozen_copy
from morphable.transforms.base import as_points

__all__ = ["Similarity"]

#: Largest ``|R^T R - I|`` entry accepted for a rotation (orthogonality check).
ORTHOGONALITY_TOLERANCE = 1e-8


@dataclass(frozen=True, eq=False)
class Similarity:
    """``x -> scale * rotation @ x + translation`` for points as rows.

    Parameters
    ----------
    rotation : (d, d) float64, d = 2 or 3
        Orthogonal matrix. Normally a proper rotation (det +1); an improper one (det -1,
        a reflection) is accepted so that Procrustes with ``allow_reflection=True`` can
        return it — see :attr:`is_reflection`.
    scale : float
        Positive isotropic scale.
    translation : (d,) float64, optional
        Applied after rotation and scaling, in the output frame's units. Default zero.

    Notes
    -----
    For row-vector points ``(n, d)`` :meth:`apply` computes
    ``scale * points @ rotation.T + translation``.

    Examples
    --------
    >>> quarter = np.array([[0.0, -1.0], [1.0, 0.0]])  # +90 degrees
    >>> t = Similarity(quarter, 2.0, [1.0, 0.0])
    >>> t.apply(np.array([[1.0, 0.0]]))
    array([[1., 2.]])
    >>> t.inverse().apply(t.apply(np.array([[3.0, 4.0]])))
    array([[3., 4.]])
    """

    rotation: np.ndarray
    scale: float = 1.0
    translation: np.ndarray | None = None

    def __post_init__(self) -> None:
        rotation = np.asarray(self.rotation, dtype=np.float64)
        if rotation.shape not in ((2, 2), (3, 3)):
            raise ValueError(f"rotation must be (2, 2) or (3, 3), got {rotation.shape}")
        if not np.isfinite(rotation).all():
            raise ValueError("rotation holds NaN or inf")
        d = rotation.shape[0]
        error = np.abs(rotation.T @ rotation - np.eye(d)).max()
        if error > ORTHOGONALITY_TOLERANCE:
            raise ValueError(f"rotation is not orthogonal (max |R^T R - I| = {error:.3g})")
        scale = float(self.scale)
        if not np.isfinite(scale) or scale <= 0:
            raise ValueError(f"scale must be positive and finite, got {self.scale}")
        translation = np.zeros(d) if self.translation is None else self.translation
        translation = np.asarray(translation, dtype=np.float64)
        if translation.shape != (d,) or not np.isfinite(translation).all():
            raise ValueError(f"translation must be a finite ({d},) vector, got {translation}")
        object.__setattr__(self, "rotation", frozen_copy(rotation))
        object.__setattr__(self, "scale", scale)
        object.__setattr__(self, "translation", frozen_copy(translation))

    # -- construction ---------------------------------------------------------------------

    @classmethod
    def identity(cls, dim: int = 3) -> Similarity:
        """The identity in ``dim`` (2 or 3) dimensions."""
        return cls(np.eye(dim))

    @classmethod
    def from_matrix(cls, matrix: np.ndarray, *, atol: float = 1e-9) -> Similarity:
        """From a homogeneous ``(d + 1, d + 1)`` matrix (as :meth:`as_matrix` makes).

        ``ValueError`` if the matrix is not a similarity (to ``atol``): bottom row not
        ``[0, ..., 0, 1]``, or the linear part not a positive multiple of an orthogonal
        matrix.
        """
        matrix = np.asarray(matrix, dtype=np.float64)
        if matrix.shape not in ((3, 3), (4, 4)):
            raise ValueError(f"matrix must be (3, 3) or (4, 4), got {matrix.shape}")
        d = matrix.shape[0] - 1
        bottom = np.zeros(d + 1)
        bottom[-1] = 1.0
        if not np.allclose(matrix[d], bottom, rtol=0, atol=atol):
            raise ValueError(f"not an affine matrix: bottom row is {matrix[d]}")
        linear = matrix[:d, :d]
        scale = abs(np.linalg.det(linear)) ** (1.0 / d)
        if not scale > 0:
            raise ValueError("matrix has a singular linear part")
        rotation = linear / scale
        error = np.abs(rotation.T @ rotation - np.eye(d)).max()
        if error > max(atol, ORTHOGONALITY_TOLERANCE):
            raise ValueError(f"linear part is not a scaled rotation (error {error:.3g})")
        # Re-orthogonalise so that the checks in __post_init__ hold to rounding.
        u, _, vt = np.linalg.svd(rotation)
        return cls(u @ vt, scale, matrix[:d, d])

    @classmethod
    def from_dict(cls, data: dict) -> Similarity:
        """From :meth:`to_dict` output (e.g. after a JSON round trip)."""
        if data.get("type") != "similarity":
            raise ValueError(f"not a similarity transform record: type={data.get('type')!r}")
        try:
            return cls(np.array(data["rotation"]), data["scale"], np.array(data["translation"]))
        except KeyError as missing:
            raise ValueError(f"similarity record lacks {missing}") from None

    # -- properties -----------------------------------------------------------------------

    @property
    def dim(self) -> int:
        """Dimension ``d`` of the points it maps."""
        return self.rotation.shape[0]

    @property
    def is_reflection(self) -> bool:
        """True if ``rotation`` has determinant -1 (an improper rotation)."""
        return bool(np.linalg.det(self.rotation) < 0)

    # -- use ------------------------------------------------------------------------------

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map ``(n, d)`` points; returns a new float64 array."""
        points = as_points(points, "points", dims=(self.dim,))
        return self.scale * (points @ self.rotation.T) + self.translation

    def inverse(self) -> Similarity:
        """``x -> R^T (x - t) / s``."""
        rt = self.rotation.T
        return Similarity(rt, 1.0 / self.scale, -(rt @ self.translation) / self.scale)

    def compose(self, then: Similarity) -> Similarity:
        """The similarity applying ``self`` first and ``then`` second (left to right).

        ``a.compose(b).apply(x) == b.apply(a.apply(x))``, like
        :func:`morphable.transforms.compose`, but the result is again a ``Similarity``.
        """
        if then.dim != self.dim:
            raise ValueError(f"cannot compose a {self.dim}D and a {then.dim}D similarity")
        rotation = then.rotation @ self.rotation
        translation = then.scale * (then.rotation @ self.translation) + then.translation
        return Similarity(rotation, then.scale * self.scale, translation)

    def as_matrix(self) -> np.ndarray:
        """Homogeneous ``(d + 1, d + 1)`` float64 matrix acting on column vectors."""
        d = self.dim
        matrix = np.eye(d + 1)
        matrix[:d, :d] = self.scale * self.rotation
        matrix[:d, d] = self.translation
        return matrix

    def to_dict(self) -> dict:
        """A JSON-able record: ``{"type", "rotation", "scale", "translation"}``.

        Floats are Python floats, so a JSON round trip (``json.dumps``/``json.loads``)
        restores the transform bit for bit.
        """
        return {
            "type": "similarity",
            "rotation": self.rotation.tolist(),
            "scale": float(self.scale),
            "translation": self.translation.tolist(),
        }

    def allclose(self, other: Similarity, *, atol: float = 1e-9) -> bool:
        """Whether the homogeneous matrices agree to ``atol`` (absolute)."""
        return other.dim == self.dim and np.allclose(
            self.as_matrix(), other.as_matrix(), rtol=0, atol=atol
        )

    def __repr__(self) -> str:
        return (
            f"Similarity(dim={self.dim}, scale={self.scale:.6g}, "
            f"translation={np.array2string(self.translation, precision=4)})"
        )
