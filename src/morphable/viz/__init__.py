"""Figures and the HTML report of a model build (thesis chapter 7's figures and tables).

:mod:`~morphable.viz.render` shades meshes with the project's rasteriser,
:mod:`~morphable.viz.figures` lays renders and curves out with matplotlib (Agg canvas,
no global pyplot state), :mod:`~morphable.viz.report` writes one self-contained HTML file.
Nothing in the library imports this package; it depends only on geometry, raster, io and
model.
"""

from morphable.viz.render import VIEWS, Framing, Light, framing_for, render_mesh

__all__ = ["VIEWS", "Framing", "Light", "framing_for", "render_mesh"]
