"""Visibility and image rendering of a model instance seen by a fitting camera.

Both use the project's z-buffer rasteriser (:func:`morphable.raster.rasterise`) on the
camera's screen coordinates ``(x px, y px, depth mm)`` (:mod:`morphable.fitting.camera`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphable.geometry.ops import vertex_normals
from morphable.raster import RasterBuffers, interpolate, rasterise

__all__ = ["DEFAULT_DEPTH_TOLERANCE", "Rendering", "visible_vertices", "render_image"]

#: a vertex is visible when it lies within this depth (mm) of the z-buffer's surface
DEFAULT_DEPTH_TOLERANCE = 2.0


def _screen(screen: np.ndarray) -> np.ndarray:
    s = np.asarray(screen, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 3:
        raise ValueError(f"screen points must have shape (n, 3), got {s.shape}")
    return s


def visible_vertices(
    screen: np.ndarray,
    triangles: np.ndarray,
    width: int,
    height: int,
    *,
    perspective: bool = False,
    tolerance: float = DEFAULT_DEPTH_TOLERANCE,
    buffers: RasterBuffers | None = None,
) -> np.ndarray:
    """Which vertices the camera sees, from the z-buffer.

    A vertex is visible when it projects inside the image and at least one of the four
    pixel centres around its projection shows a surface no nearer than
    ``vertex depth - tolerance`` (or nothing: silhouette vertices count as visible).
    Vertices whose adjacent surface faces away from the camera are never visible.

    Parameters
    ----------
    screen : (n, 3) float64
        ``(x px, y px, depth)``, depth in mm growing away from the camera.
    triangles : (m, 3) int64
        Counter-clockwise from outside (the conventions' winding).
    width, height : int
        Image size, pixels.
    perspective : bool
        Rasterise with perspective-correct depth (pinhole cameras).
    tolerance : float
        Depth tolerance, mm.
    buffers : RasterBuffers, optional
        Buffers already rasterised from the same input (saves a pass).

    Returns
    -------
    (n,) bool

    Examples
    --------
    Two squares, one 10 mm behind the other and half hidden by it:

    >>> quad = np.array([[0, 1, 2], [0, 2, 3]])
    >>> front = [[2, 2, 0], [12, 2, 0], [12, 12, 0], [2, 12, 0]]
    >>> back = [[7, 4, 10], [17, 4, 10], [17, 10, 10], [7, 10, 10]]
    >>> screen = np.array(front + back, dtype=float)
    >>> tris = np.vstack([quad, quad + 4])[:, ::-1]
    >>> visible_vertices(screen, tris, 20, 16).tolist()
    [True, True, True, True, False, True, True, False]
    """
    s = _screen(screen)
    tri = np.asarray(triangles, dtype=np.int64)
    if buffers is None:
        buffers = rasterise(s, tri, width, height, perspective=perspective)
    depth = buffers.depth
    x, y, z = s[:, 0], s[:, 1], s[:, 2]
    finite = np.isfinite(s).all(axis=1)
    inside = finite & (x >= 0) & (x <= width - 1) & (y >= 0) & (y <= height - 1)
    xs = np.where(inside, x, 0.0)
    ys = np.where(inside, y, 0.0)
    x0 = np.clip(np.floor(xs).astype(np.intp), 0, width - 1)
    y0 = np.clip(np.floor(ys).astype(np.intp), 0, height - 1)
    x1 = np.minimum(x0 + 1, width - 1)
    y1 = np.minimum(y0 + 1, height - 1)
    farthest = np.maximum.reduce([depth[y0, x0], depth[y0, x1], depth[y1, x0], depth[y1, x1]])
    seen = farthest >= z - tolerance
    # facing: signed area in pixels < 0 faces the camera (see morphable.raster.rasterise)
    a, b, c = s[tri[:, 0], :2], s[tri[:, 1], :2], s[tri[:, 2], :2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    facing = np.zeros(len(s))
    for k in range(3):
        np.add.at(facing, tri[:, k], -area)
    return inside & seen & (facing > 0)


@dataclass(frozen=True, eq=False)
class Rendering:
    """An image rendered from a mesh.

    Attributes
    ----------
    image : (h, w, 3) float64
        Linear RGB, background where nothing is drawn.
    mask : (h, w) bool
        True where the mesh covers the pixel.
    buffers : RasterBuffers
        The rasteriser's buffers.
    """

    image: np.ndarray
    mask: np.ndarray
    buffers: RasterBuffers

    def as_uint8(self) -> np.ndarray:
        """(h, w, 3) uint8 image (clipped to [0, 1], times 255, rounded)."""
        return np.round(np.clip(self.image, 0.0, 1.0) * 255.0).astype(np.uint8)


def render_image(
    screen: np.ndarray,
    triangles: np.ndarray,
    colours: np.ndarray,
    width: int,
    height: int,
    *,
    perspective: bool = False,
    background: np.ndarray | None = None,
    cull_backfaces: bool = True,
) -> Rendering:
    """Render per-vertex colours with per-pixel barycentric interpolation.

    Parameters
    ----------
    screen : (n, 3) float64
        ``(x px, y px, depth mm)`` from a camera's ``screen``.
    triangles : (m, 3) int64
    colours : (n, 3) float64
        Shaded vertex colours, linear RGB (not clipped here).
    width, height : int
    perspective : bool
        Perspective-correct interpolation (pinhole cameras).
    background : (h, w, 3) float or uint8, optional
        Image drawn where no triangle is (uint8 is scaled to [0, 1]); default black.
    cull_backfaces : bool
        Drop triangles facing away from the camera.

    Returns
    -------
    Rendering

    Examples
    --------
    >>> screen = np.array([[0.0, 0.0, 1.0], [9.0, 0.0, 1.0], [0.0, 9.0, 1.0]])
    >>> r = render_image(screen, np.array([[0, 2, 1]]), np.ones((3, 3)), 10, 10)
    >>> int(r.mask.sum()), float(r.image[2, 2, 0])
    (45, 1.0)
    """
    s = _screen(screen)
    tri = np.asarray(triangles, dtype=np.int64)
    col = np.asarray(colours, dtype=np.float64)
    if col.shape != (len(s), 3):
        raise ValueError(f"colours must have shape ({len(s)}, 3), got {col.shape}")
    buffers = rasterise(
        s, tri, width, height, perspective=perspective, cull_backfaces=cull_backfaces
    )
    mask = buffers.mask
    if background is None:
        image = np.zeros((height, width, 3))
    else:
        bg = np.asarray(background)
        if bg.shape != (height, width, 3):
            raise ValueError(f"background must have shape ({height}, {width}, 3), got {bg.shape}")
        image = bg.astype(np.float64) / 255.0 if bg.dtype == np.uint8 else bg.astype(np.float64)
        image = image.copy()
    values = interpolate(buffers, col, tri)
    image[mask] = values[mask]
    return Rendering(image, mask, buffers)


def shaded_normals(points: np.ndarray, triangles: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """(n, 3) unit vertex normals of model-frame ``points`` rotated into the view frame."""
    return vertex_normals(np.asarray(points, dtype=np.float64), triangles) @ np.asarray(rotation).T


__all__ += ["shaded_normals"]
