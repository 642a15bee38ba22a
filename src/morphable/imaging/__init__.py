"""Image formation: cameras as chains of small transforms, one look-at, lighting, one
renderer (docs/imaging.md).

:mod:`~morphable.imaging.camera` maps world millimetres to view millimetres to the
rasteriser's screen space (pixels, depth); :mod:`~morphable.imaging.lighting` holds every
lighting model; :func:`~morphable.imaging.render.render` draws a mesh through any camera.
The fitting, the landmark stage's frontal renders, the figures, the server's views and
the synthetic scanner all form their images here.
"""

from morphable.imaging.camera import (
    Orthographic,
    OrthographicCamera,
    PerspectiveCamera,
    Pinhole,
    ViewCamera,
    look_at,
)
from morphable.imaging.lighting import BlinnPhongLight, HeadLight, PhongLighting, SHLighting
from morphable.imaging.render import Rendering, render, visible_vertices

__all__ = [
    "BlinnPhongLight",
    "HeadLight",
    "Orthographic",
    "OrthographicCamera",
    "PerspectiveCamera",
    "PhongLighting",
    "Pinhole",
    "Rendering",
    "SHLighting",
    "ViewCamera",
    "look_at",
    "render",
    "visible_vertices",
]
