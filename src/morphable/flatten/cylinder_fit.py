"""Algebraic circle fitting by Taubin's method (thesis 5.2).

G. Taubin, "Estimation of planar curves, surfaces and nonplanar space curves defined by
implicit equations, with applications to edge and range image segmentation", IEEE TPAMI
13(11), 1991. For a circle ``A (x^2 + y^2) + B x + C y + D = 0`` Taubin minimises the
algebraic distance normalised by its mean squared gradient, which removes most of the
small-radius bias of the plain (Kåsa) least-squares fit on short arcs — such as the
~120-degree arc a face spans about its head axis. Solved here in the SVD form (as
Chernov, *Circular and Linear Regression*, 2010, presents it), with no iteration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphable.transforms.base import as_points

__all__ = ["Circle", "taubin_circle_fit"]

#: ``|A|`` below this fraction of the coefficient vector means a straight line: no circle.
LINE_RTOL = 1e-12


@dataclass(frozen=True)
class Circle:
    """A circle: ``centre`` ``(2,)`` and ``radius``, in the fitted points' units/frame."""

    centre: np.ndarray
    radius: float

    def residuals(self, points: np.ndarray) -> np.ndarray:
        """Signed geometric distances ``|p - centre| - radius`` of ``(n, 2)`` points."""
        points = as_points(points, "points", dims=(2,))
        return np.hypot(*(points - self.centre).T) - self.radius


def taubin_circle_fit(points: np.ndarray) -> Circle:
    """Fit a circle to ``(n, 2)`` points by Taubin's method.

    With the points centred on their mean, ``z = x^2 + y^2`` and ``z_bar`` its mean, the
    Taubin constraint ``mean |grad|^2 = 1`` becomes a unit-norm constraint after scaling
    the ``z`` column by ``1 / (2 sqrt(z_bar))``; the fit is then the right singular vector
    of ``[(z - z_bar) / (2 sqrt(z_bar)), x, y]`` with the smallest singular value.

    Parameters
    ----------
    points : (n, 2) float
        ``n >= 3`` points, not all on one line. In thesis 5.2: the mean landmarks
        projected onto the (x, z) plane.

    Returns
    -------
    Circle

    Raises
    ------
    ValueError
        Fewer than 3 points, NaN/inf, all points coincident or collinear.

    Examples
    --------
    >>> angles = np.linspace(-1.0, 1.0, 7)
    >>> circle = taubin_circle_fit(np.stack([3 + 2 * np.sin(angles), 2 * np.cos(angles)], 1))
    >>> np.round(circle.centre, 12) + 0.0, round(circle.radius, 12)
    (array([3., 0.]), 2.0)
    """
    points = as_points(points, "circle points", dims=(2,), min_rows=3)
    mean = points.mean(axis=0)
    centred = points - mean
    z = (centred**2).sum(axis=1)
    z_mean = float(z.mean())
    if z_mean == 0.0:
        raise ValueError("circle points all coincide")
    root = 2.0 * np.sqrt(z_mean)
    design = np.column_stack([(z - z_mean) / root, centred])
    _, singular, vt = np.linalg.svd(design, full_matrices=False)
    a = vt[-1].copy()
    a[0] /= root
    # Coefficients of A z + B x + C y + D = 0 with D = -z_mean A (centred frame).
    big_a, b, c = a
    if abs(big_a) <= LINE_RTOL * np.linalg.norm(a) or singular[1] <= LINE_RTOL * singular[0]:
        raise ValueError("circle points are collinear: no finite circle fits")
    d = -z_mean * big_a
    centre = -np.array([b, c]) / (2.0 * big_a)
    radius = float(np.sqrt(b * b + c * c - 4.0 * big_a * d) / (2.0 * abs(big_a)))
    centre = centre + mean
    centre.flags.writeable = False
    return Circle(centre, radius)
