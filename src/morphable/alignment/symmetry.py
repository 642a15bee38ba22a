"""The symmetric mean of a population's landmarks: each point pooled with its mirror partner.

The mean of many faces is close to mirror-symmetric, but the scans that estimate it need
not be: a scanner that sees every head turned the same way, or a detector that loses the
far cheek, leaves one side's landmarks on a few scans (or none) while their partners on
the other side are on most. Such a point's mean, from two or three scans, is noise, and
it is the reference the warp pulls every face onto and the corner of the face mask.

:func:`symmetric_mean` mirrors the mean (``x -> -x``, each point relabelled by its
partner, e.g. :data:`~morphable.geometry.landmarks.IBUG_68_MIRROR`), aligns the mirror
image rigidly onto the mean over the pairs well seen on both sides, and lets the better-seen
side of each pair inform the other: a point's mean is averaged with its partner's mirror
image, weighted by the scans that saw the point and by how many *more* scans saw its
partner. A point no scan saw is its partner's mirror image; a pair seen equally often is
left as it is (the population's own asymmetry, and any side-specific convention of its
landmarks, are kept).
"""

from __future__ import annotations

import numpy as np

from morphable.alignment.procrustes import procrustes

__all__ = ["mirror_image", "symmetric_mean"]


def _check(points: np.ndarray, mirror: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    points = np.asarray(points, dtype=np.float64)
    mirror = np.asarray(mirror)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise ValueError(f"points must be (l, 2) or (l, 3), got {points.shape}")
    if mirror.shape != (len(points),) or not np.array_equal(
        np.sort(mirror), np.arange(len(points))
    ):
        raise ValueError(f"mirror must be a permutation of the {len(points)} points")
    if not np.array_equal(mirror[mirror], np.arange(len(points))):
        raise ValueError("mirror must swap pairs (mirror[mirror[j]] == j)")
    return points, mirror


def mirror_image(
    points: np.ndarray, mirror: np.ndarray, use: np.ndarray, fit: np.ndarray | None = None
) -> np.ndarray:
    """Each point as its partner's mirror image, aligned onto ``points``.

    Parameters
    ----------
    points : (l, d) float
        A landmark configuration, d = 2 or 3, any unit (mm for faces).
    mirror : (l,) int
        ``mirror[j]``: the point ``j`` becomes when left and right swap (a permutation
        that swaps pairs; midline points map to themselves).
    use : (l,) bool
        Points whose position is known.
    fit : (l,) bool, optional
        Points the rigid fit of the mirror image uses (default ``use``); of these, those
        whose partner is in ``use`` too count (at least 3, not collinear).

    Returns
    -------
    (l, d) float64
        Point ``j``'s prediction from ``points[mirror[j]]``, same frame and unit (NaN
        where the partner is not in ``use``).

    Examples
    --------
    >>> square = np.array([[-1.0, 0], [1, 0], [-1, 2], [1, 2]])
    >>> mirror_image(square, np.array([1, 0, 3, 2]), np.ones(4, bool)).round(6).tolist()
    [[-1.0, 0.0], [1.0, 0.0], [-1.0, 2.0], [1.0, 2.0]]
    """
    points, mirror = _check(points, mirror)
    use = np.asarray(use, dtype=bool)
    flip = np.ones(points.shape[1])
    flip[0] = -1.0
    reflected = np.where(use[:, None], points, 0.0)[mirror] * flip
    both = use & use[mirror] & (use if fit is None else np.asarray(fit, dtype=bool))
    if both.sum() < 3:
        raise ValueError(f"{int(both.sum())} points are known on both sides: need 3")
    fit = procrustes(reflected[both], points[both], scaling=False)
    out = fit.transform.apply(reflected)
    out[~use[mirror]] = np.nan
    return out


def symmetric_mean(mean: np.ndarray, support: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """The mean, each point pooled with its partner's mirror image by their support.

    Parameters
    ----------
    mean : (l, d) float
        Mean landmarks, any frame, mm; values where ``support`` is 0 are ignored (NaN
        allowed).
    support : (l,) int
        How many scans saw each landmark.
    mirror : (l,) int
        See :func:`mirror_image`.

    Returns
    -------
    (l, d) float64
        ``(n_j mean_j + e_j m_j) / (n_j + e_j)`` with ``n`` the support,
        ``m = mirror[j]``, ``m_j`` the mirror image of ``mean_m`` (:func:`mirror_image`)
        and ``e_j = max(n_m - n_j, 0)`` the partner's excess support: midline points and
        equally seen pairs are unchanged. NaN where neither the point nor its partner
        was seen.

    Examples
    --------
    A point seen by no scan becomes its partner's mirror image; one seen by 1 scan of the
    5 that saw its partner moves 4/5 of the way there:

    >>> mean = np.array([[-1.0, 0], [1, 0], [-1, 2], [np.nan, np.nan], [0, 3]])
    >>> mirror = [1, 0, 3, 2, 4]
    >>> symmetric_mean(mean, [5, 5, 5, 0, 5], mirror).round(6).tolist()
    [[-1.0, 0.0], [1.0, 0.0], [-1.0, 2.0], [1.0, 2.0], [0.0, 3.0]]
    >>> mean[3] = [1.5, 2.0]
    >>> symmetric_mean(mean, [5, 5, 5, 1, 5], mirror)[3].round(3).tolist()
    [1.1, 2.0]
    """
    support = np.asarray(support, dtype=np.float64)
    seen = support > 0
    mean, mirror = _check(np.where(seen[:, None], mean, 0.0), mirror)
    # the mirror image is fitted on the pairs seen on both sides by at least half as
    # many scans as the best-seen pair: a rarely seen point is what it must not lean on
    balance = np.minimum(support, support[mirror])
    image = mirror_image(mean, mirror, seen, fit=balance >= 0.5 * balance.max())
    own = support
    excess = np.maximum(support[mirror] - support, 0.0)
    total = own + excess
    pooled = own[:, None] * mean + excess[:, None] * np.nan_to_num(image)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total[:, None] > 0, pooled / total[:, None], np.nan)
