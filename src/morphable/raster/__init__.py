"""Software rasterisation (z-buffer, triangle-id and barycentric buffers) and texture sampling."""

from morphable.raster.rasterise import RasterBuffers, interpolate, rasterise
from morphable.raster.texture import sample_image, sample_surface_colours, sample_texture

__all__ = [
    "RasterBuffers",
    "interpolate",
    "rasterise",
    "sample_image",
    "sample_surface_colours",
    "sample_texture",
]
