"""Orthogonal Procrustes: the similarity that best maps one point set onto another."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphable.transforms.base import as_points
from morphable.transforms.similarity import Similarity

__all__ = ["ProcrustesResult", "optimal_rotation", "procrustes"]


@dataclass(frozen=True)
class ProcrustesResult:
    """Result of :func:`procrustes`.

    Attributes
    ----------
    transform : Similarity
        Maps the source points onto the target points (source frame -> target frame).
    residual : float
        Sum of squared distances ``sum_i |transform(source_i) - target_i|^2`` after
        alignment, in the target's units squared (thesis eq. 4.2 for one shape).
    """

    transform: Similarity
    residual: float


def optimal_rotation(
    source: np.ndarray, target: np.ndarray, *, allow_reflection: bool = False
) -> np.ndarray:
    """The orthogonal ``R`` minimising ``sum_i |R a_i - b_i|^2`` for centred point sets.

    Thesis eq. 4.8: with the SVD ``a^T b = U S V^T`` of the cross-covariance, ``R = V U^T``;
    unless ``allow_reflection``, the last singular direction is flipped when
    ``det(V U^T) < 0`` so that ``R`` is a proper rotation (det +1).

    Parameters
    ----------
    source, target : (l, d) float64
        Centred point sets (rows correspond).
    allow_reflection : bool, keyword-only
        Permit ``det R = -1``.

    Returns
    -------
    (d, d) float64

    Examples
    --------
    >>> a = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 2.0], [0.0, -2.0]])
    >>> r = np.array([[0.0, -1.0], [1.0, 0.0]])
    >>> bool(np.allclose(optimal_rotation(a, a @ r.T), r))
    True
    """
    u, _, vt = np.linalg.svd(source.T @ target)
    rotation = vt.T @ u.T
    if not allow_reflection and np.linalg.det(rotation) < 0:
        vt = vt.copy()
        vt[-1] *= -1.0
        rotation = vt.T @ u.T
    return rotation


def procrustes(
    source: np.ndarray,
    target: np.ndarray,
    *,
    scaling: bool = True,
    allow_reflection: bool = False,
) -> ProcrustesResult:
    """Align ``source`` onto ``target`` by rotation, translation and (optionally) scale.

    Minimises ``sum_i |s R a_i + t - b_i|^2`` in closed form (Umeyama 1991): centre both
    sets, ``R`` from :func:`optimal_rotation`, ``s = trace(S D) / |a_c|^2`` (the
    singular values with the det-correction sign), then ``t = b_mean - s R a_mean``.

    Parameters
    ----------
    source, target : (l, d) float, d = 2 or 3
        Corresponding points; ``l >= 2`` and the source must not be a single point.
    scaling : bool, keyword-only
        Estimate the scale (default); ``False`` fixes ``s = 1`` (rigid).
    allow_reflection : bool, keyword-only
        Permit an improper rotation (det -1). Off by default: a face is never mirrored.

    Returns
    -------
    ProcrustesResult

    Examples
    --------
    >>> a = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    >>> result = procrustes(a, 3 * a + [5.0, -1.0])
    >>> round(result.transform.scale, 12), round(result.residual, 12)
    (3.0, 0.0)
    """
    source = as_points(source, "source", min_rows=2)
    target = as_points(target, "target", dims=(source.shape[1],))
    if len(target) != len(source):
        raise ValueError(f"source has {len(source)} points but target has {len(target)}")
    source_mean = source.mean(axis=0)
    target_mean = target.mean(axis=0)
    a = source - source_mean
    b = target - target_mean
    size2 = float((a**2).sum())
    if size2 == 0.0:
        raise ValueError("source points all coincide: no rotation or scale is defined")
    rotation = optimal_rotation(a, b, allow_reflection=allow_reflection)
    scale = float(((a @ rotation.T) * b).sum()) / size2 if scaling else 1.0
    if scaling and not scale > 0:
        raise ValueError("target points all coincide (or are anti-correlated): scale <= 0")
    translation = target_mean - scale * (rotation @ source_mean)
    transform = Similarity(rotation, scale, translation)
    residual = float(((transform.apply(source) - target) ** 2).sum())
    return ProcrustesResult(transform, residual)
