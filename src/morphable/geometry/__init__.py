"""Geometry objects (immutable) and pure functions on their arrays."""

from morphable.geometry.conventions import pixel_to_uv, uv_to_pixel
from morphable.geometry.landmarks import BU3DFE_83_GROUPS, IBUG_68_GROUPS, Landmarks
from morphable.geometry.mesh import TexturedMesh

__all__ = [
    "BU3DFE_83_GROUPS",
    "IBUG_68_GROUPS",
    "Landmarks",
    "TexturedMesh",
    "pixel_to_uv",
    "uv_to_pixel",
]
