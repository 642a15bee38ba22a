"""Figures and the HTML report of a model build (thesis chapter 7's figures and tables).

:mod:`~morphable.viz.render` shades meshes through :func:`morphable.imaging.render.render`,
:mod:`~morphable.viz.fit` draws a photo fit's overlay and figure,
:mod:`~morphable.viz.figures` lays renders and curves out with matplotlib (Agg canvas,
no global pyplot state), :mod:`~morphable.viz.report` writes one self-contained HTML file.
Nothing in the library imports this package; it depends on geometry, raster, io, imaging,
model and the fitting's results.
"""

from morphable.viz.render import VIEWS, Framing, framing_for, render_mesh

__all__ = ["VIEWS", "Framing", "framing_for", "render_mesh"]
