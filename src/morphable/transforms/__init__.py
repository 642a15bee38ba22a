"""Transforms as values: each has ``apply(points)`` and, where it exists, ``inverse()``.

Chain them with :func:`compose` (applied left to right).
"""

from morphable.transforms.base import (
    Composition,
    InvertibleTransform,
    Transform,
    compose,
)
from morphable.transforms.cylindrical import CylindricalRewrap, CylindricalUnwrap
from morphable.transforms.piecewise_affine import PiecewiseAffine
from morphable.transforms.similarity import Similarity
from morphable.transforms.tps import ThinPlateSpline

__all__ = [
    "Composition",
    "CylindricalRewrap",
    "CylindricalUnwrap",
    "InvertibleTransform",
    "PiecewiseAffine",
    "Similarity",
    "ThinPlateSpline",
    "Transform",
    "compose",
]
