"""morphable: build 3D Morphable Face Models from raw textured scans.

The method follows J. Booth, *Constructing 3D Morphable Facial Models capable of
expressing emotion* (Imperial College London, 2012). Coordinate conventions are stated
once, in :mod:`morphable.geometry.conventions`.
"""

from morphable.errors import FormatError, MorphableError
from morphable.geometry import Landmarks, TexturedMesh

__all__ = ["FormatError", "Landmarks", "MorphableError", "TexturedMesh"]
__version__ = "0.1.0"
