"""Fit the cylindrical unwrap of thesis 5.2 to (mean) face landmarks."""

from __future__ import annotations

import numpy as np

from morphable.flatten.cylinder_fit import taubin_circle_fit
from morphable.transforms.base import as_points
from morphable.transforms.cylindrical import CylindricalUnwrap

__all__ = ["fit_cylindrical_unwrap"]


def fit_cylindrical_unwrap(landmarks: np.ndarray) -> CylindricalUnwrap:
    """The :class:`CylindricalUnwrap` about the vertical cylinder best fitting ``landmarks``.

    Thesis 5.2: the cylinder axis is fixed to y, so the best cylinder is the best circle
    through the landmarks projected onto the (x, z) plane, found by Taubin's method
    (:func:`morphable.flatten.cylinder_fit.taubin_circle_fit`). Apply the result to every
    face (``mesh.transformed(unwrap)``; landmarks travel with the mesh) to flatten it.

    Parameters
    ----------
    landmarks : (l, 3) float64
        Mean landmarks in the post-aligned frame (facing +z, y up), millimetres.

    Returns
    -------
    CylindricalUnwrap

    Raises
    ------
    ValueError
        Bad input, collinear projected landmarks, or a fitted axis in front of the face
        (the landmarks' centroid not at ``+z`` of the axis: the face is not post-aligned,
        or is concave, and would straddle the cut behind the head).

    Examples
    --------
    >>> angles = np.linspace(-1.0, 1.0, 9)  # an arc of ~115 degrees around the head
    >>> face = np.stack([90 * np.sin(angles), angles * 40, 10 + 90 * np.cos(angles)], 1)
    >>> unwrap = fit_cylindrical_unwrap(face)
    >>> np.round(unwrap.centre_xz, 9) + 0.0, round(unwrap.radius, 9)
    (array([ 0., 10.]), 90.0)
    """
    landmarks = as_points(landmarks, "landmarks", dims=(3,), min_rows=3)
    circle = taubin_circle_fit(landmarks[:, [0, 2]])
    centroid_xz = landmarks[:, [0, 2]].mean(axis=0)
    if centroid_xz[1] <= circle.centre[1]:
        raise ValueError(
            "fitted cylinder axis lies in front of the landmarks (z of landmark centroid "
            f"{centroid_xz[1]:.3g} <= axis z {circle.centre[1]:.3g}); post-align the faces "
            "to face +z first"
        )
    return CylindricalUnwrap(circle.centre, circle.radius)
