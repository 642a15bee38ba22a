"""Sliding semilandmarks: points known only along a line, placed where the warp bends least.

A landmark on a curve or a silhouette is measured across it but not along it: a person
clicking a jaw contour in a photograph puts the point on the outline the photograph
shows, which moves around the face as the head turns ("landmark marching", Zhu et al.,
CVPR 2016). Bookstein (1997, *Medical Image Analysis* 1(3)) treats such points as
*semilandmarks*: each may slide along its own direction, and they are placed where the
thin-plate spline from the reference configuration to this one has the least bending
energy (Gunz, Mitteroecker & Bookstein 2005 give the closed form used here).

With the reference's bending-energy matrix ``B`` (the ``(l, l)`` upper-left block of the
inverse of the TPS system ``[[K, P], [P^T, 0]]``, :func:`bending_energy_matrix`), the
energy of a configuration ``x`` is ``sum_c x_c^T B x_c`` over its coordinates ``c``.
Writing the slid points as ``x + D t`` (``D`` stacks each sliding point's unit
direction) the minimum is at

    t = -(D^T (I_d ⊗ B) D)^{-1} D^T (I_d ⊗ B) x,

one small linear solve. Each slide is then clipped to ``max_slide``.
"""

from __future__ import annotations

import numpy as np

from morphable.transforms.base import as_points
from morphable.transforms.tps import tps_system

__all__ = ["bending_energy_matrix", "slide_semilandmarks"]


def bending_energy_matrix(reference: np.ndarray) -> np.ndarray:
    """The thin-plate spline's bending-energy matrix of a reference configuration.

    Parameters
    ----------
    reference : (l, d) float
        Landmarks, d = 2 or 3, any unit; not collinear (2D) / coplanar (3D).

    Returns
    -------
    (l, l) float64
        ``B``, symmetric, positive semi-definite with the affine functions of the
        reference in its null space; computed in the reference's normalised frame
        (centroid removed, unit RMS radius), which scales ``B`` but moves no minimum.

    Examples
    --------
    >>> b = bending_energy_matrix(np.array([[0., 0], [1, 0], [0, 1], [1, 1], [.5, .4]]))
    >>> bool(np.allclose(b @ np.array([[0., 0], [1, 0], [0, 1], [1, 1], [.5, .4]]), 0))
    True
    """
    reference = as_points(reference, "reference landmarks")
    n = len(reference)
    centred = reference - reference.mean(axis=0)
    scale = float(np.sqrt((centred**2).sum(axis=1).mean()))
    if scale == 0:
        raise ValueError("reference landmarks coincide")
    try:
        inverse = np.linalg.inv(tps_system(centred / scale))
    except np.linalg.LinAlgError:
        raise ValueError("reference landmarks are collinear (2D) / coplanar (3D)") from None
    block = inverse[:n, :n]
    return (block + block.T) / 2


def slide_semilandmarks(
    points: np.ndarray,
    reference: np.ndarray,
    directions: np.ndarray,
    *,
    max_slide: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """Slide the semilandmarks of ``points`` to the least bending from ``reference``.

    Parameters
    ----------
    points : (l, d) float
        This configuration (e.g. a scan's flattened landmarks, mm).
    reference : (l, d) float
        The reference configuration the bending is measured from (e.g. the mean).
    directions : (l, d) float
        Each point's sliding direction (normalised here); a zero row is a fixed
        landmark. At least ``d + 1`` fixed landmarks keep the problem well posed.
    max_slide : float, keyword-only
        No point slides farther than this (units of ``points``).

    Returns
    -------
    slid : (l, d) float64
        ``points`` with each semilandmark moved along its direction.
    slide : (l,) float64
        How far each point moved along its direction (signed; 0 for fixed points).

    Raises
    ------
    ValueError
        Shapes disagree, ``max_slide`` is not positive, or the reference is degenerate.

    Examples
    --------
    Four fixed corners and a midpoint free along x: the least-bending place for it is
    the one the affine map of the corners gives.

    >>> ref = np.array([[0., 0], [2, 0], [0, 2], [2, 2], [1, 1]])
    >>> pts = ref.copy(); pts[4, 0] = 1.7
    >>> slid, t = slide_semilandmarks(pts, ref, np.array([[0., 0]] * 4 + [[1, 0]]))
    >>> np.round(slid[4], 6).tolist(), round(float(t[4]), 6)
    ([1.0, 1.0], -0.7)
    """
    points = as_points(points, "points")
    n, d = points.shape
    reference = as_points(reference, "reference landmarks", dims=(d,))
    directions = np.asarray(directions, dtype=np.float64)
    if reference.shape != points.shape or directions.shape != points.shape:
        raise ValueError(
            f"points {points.shape}, reference {reference.shape} and directions "
            f"{directions.shape} must have the same shape"
        )
    if not (max_slide > 0):
        raise ValueError(f"max_slide must be positive, got {max_slide}")
    norms = np.linalg.norm(directions, axis=1)
    sliding = np.flatnonzero(norms > 0)
    slide = np.zeros(n)
    if not len(sliding):
        return points.copy(), slide
    unit = directions[sliding] / norms[sliding, None]  # (m, d)
    energy = bending_energy_matrix(reference)
    # D^T (I ⊗ B) D and D^T (I ⊗ B) x without forming the (d l)-square Kronecker product
    gram = unit @ unit.T * energy[np.ix_(sliding, sliding)]
    rhs = sum(unit[:, c] * (energy[sliding] @ points[:, c]) for c in range(d))
    try:
        t = -np.linalg.solve(gram, rhs)
    except np.linalg.LinAlgError:
        raise ValueError(
            "semilandmarks: the sliding directions leave the bending undetermined"
        ) from None
    slide[sliding] = np.clip(t, -max_slide, max_slide)
    slid = points.copy()
    slid[sliding] += slide[sliding, None] * unit
    return slid, slide
