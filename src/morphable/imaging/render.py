"""One renderer: a mesh seen by a camera, z-buffered, lit, as an image with its buffers.

:func:`render` projects a mesh with any camera of :mod:`morphable.imaging.camera` to the
rasteriser's screen space ``(x px, y px, depth mm)``, rasterises it
(:func:`morphable.raster.rasterise`, perspective-correct for a pinhole) and colours the
covered pixels:

* albedo per pixel: explicit per-vertex ``colours``, else the mesh's texture, else its
  vertex colours, else a uniform grey (``untextured`` forces the grey);
* lighting (:mod:`morphable.imaging.lighting`): SH or Phong lighting shades the vertices
  (Gouraud: view-frame vertex normals, then interpolation), :class:`BlinnPhongLight`
  and :class:`HeadLight` shade the pixels (interpolated normals), None leaves the albedo.

:func:`rasterise_view` is its first step alone (projection and buffers) and
:func:`visible_vertices` the z-buffer visibility test of the fitting and the synthetic
photographs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphable.geometry import TexturedMesh
from morphable.geometry.ops import vertex_normals
from morphable.imaging.camera import Camera
from morphable.imaging.lighting import VERTEX_LIGHTING, BlinnPhongLight, HeadLight
from morphable.raster import RasterBuffers, interpolate, rasterise, sample_texture

__all__ = [
    "DEFAULT_DEPTH_TOLERANCE",
    "GREY",
    "Rendering",
    "rasterise_view",
    "render",
    "shaded_normals",
    "visible_vertices",
]

#: a vertex is visible when it lies within this depth (mm) of the z-buffer's surface
DEFAULT_DEPTH_TOLERANCE = 2.0
#: albedo of meshes without texture or colours (linear RGB)
GREY = (0.78, 0.78, 0.78)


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
    """An image rendered from a mesh, with what drew it.

    Attributes
    ----------
    image : (h, w, 3) float64
        Linear RGB (not clipped), the background where nothing is drawn.
    mask : (h, w) bool
        True where the mesh covers the pixel.
    buffers : RasterBuffers
        The rasteriser's triangle / barycentric / depth buffers.
    screen : (n, 3) float64
        The mesh's vertices in screen space ``(x px, y px, depth mm)``.
    """

    image: np.ndarray
    mask: np.ndarray
    buffers: RasterBuffers
    screen: np.ndarray

    def as_uint8(self) -> np.ndarray:
        """(h, w, 3) uint8 image (clipped to [0, 1], times 255, rounded)."""
        return np.round(np.clip(self.image, 0.0, 1.0) * 255.0).astype(np.uint8)


def rasterise_view(
    points: np.ndarray,
    triangles: np.ndarray,
    camera: Camera,
    size: tuple[int, int],
    *,
    cull_backfaces: bool = False,
) -> tuple[np.ndarray, RasterBuffers]:
    """Project ``points`` (n, 3) mm through ``camera`` and rasterise ``triangles``.

    Returns
    -------
    screen : (n, 3) float64
        ``(x px, y px, depth mm)``.
    buffers : RasterBuffers
        Of an image ``size = (width, height)`` pixels.
    """
    width, height = size
    screen = camera.screen(points)
    buffers = rasterise(
        screen,
        np.asarray(triangles, dtype=np.int64),
        width,
        height,
        perspective=camera.perspective,
        cull_backfaces=cull_backfaces,
    )
    return screen, buffers


def _background(background, width: int, height: int) -> np.ndarray:
    if background is None:
        return np.zeros((height, width, 3))
    bg = np.asarray(background)
    if bg.shape == (3,):  # one RGB colour, 0-255
        image = np.empty((height, width, 3), dtype=np.float64)
        image[:] = bg.astype(np.float64) / 255.0
        return image
    if bg.shape != (height, width, 3):
        raise ValueError(
            f"background must be an RGB triple or have shape ({height}, {width}, 3), got {bg.shape}"
        )
    image = bg.astype(np.float64) / 255.0 if bg.dtype == np.uint8 else bg.astype(np.float64)
    return image.copy()


def _vertex_colours(colours, n: int) -> np.ndarray:
    c = np.asarray(colours)
    c = c.astype(np.float64) / 255.0 if c.dtype == np.uint8 else c.astype(np.float64)
    if c.shape != (n, 3):
        raise ValueError(f"colours must have shape ({n}, 3), got {c.shape}")
    return c


def _albedo(mesh: TexturedMesh, colours, buffers, untextured: bool, grey) -> np.ndarray:
    """(p, 3) albedo of the covered pixels, in ``buffers.mask`` order."""
    mask = buffers.mask
    if untextured:
        return np.broadcast_to(np.asarray(grey, dtype=np.float64), (int(mask.sum()), 3))
    if colours is not None:
        return interpolate(buffers, colours, mesh.triangles)[mask]
    if mesh.texture is not None and mesh.uv is not None:
        uv = interpolate(buffers, mesh.corner_uv, mesh.triangles)
        return sample_texture(mesh.texture, uv[mask])
    if mesh.colours is not None:
        return interpolate(buffers, mesh.colours.astype(np.float64) / 255.0, mesh.triangles)[mask]
    return np.broadcast_to(np.asarray(grey, dtype=np.float64), (int(mask.sum()), 3))


def render(
    mesh: TexturedMesh,
    camera: Camera,
    size: tuple[int, int],
    *,
    lighting=None,
    colours: np.ndarray | None = None,
    untextured: bool = False,
    grey=GREY,
    background=None,
    cull_backfaces: bool = True,
) -> Rendering:
    """Render ``mesh`` through ``camera`` (module docstring).

    Parameters
    ----------
    mesh : TexturedMesh
        mm, world frame of the camera, counter-clockwise outward winding.
    camera : Camera
        Any camera of :mod:`morphable.imaging.camera`.
    size : (width, height)
        Image size, pixels.
    lighting : SHLighting, PhongLighting, BlinnPhongLight, HeadLight or None
        None: the albedo unlit.
    colours : (n, 3) uint8 or float in [0, 1], optional
        Per-vertex albedo overriding the mesh's texture and colours.
    untextured : bool
        A uniform ``grey`` albedo.
    grey : (3,) float or float
        Albedo of untextured meshes, linear RGB.
    background : (3,) int, (h, w, 3) float or uint8, optional
        One RGB colour (0-255) or an image drawn where no triangle is (uint8 is scaled
        to [0, 1]); default black.
    cull_backfaces : bool
        Drop triangles facing away from the camera.

    Returns
    -------
    Rendering

    Examples
    --------
    >>> from morphable.imaging.camera import OrthographicCamera
    >>> tri = TexturedMesh([[0.0, 0.0, 0.0], [9.0, 0.0, 0.0], [0.0, -9.0, 0.0]], [[0, 2, 1]])
    >>> r = render(tri, OrthographicCamera(), (10, 10), colours=np.ones((3, 3)))  # faces +z
    >>> int(r.mask.sum()), float(r.image[2, 2, 0])
    (45, 1.0)
    """
    width, height = size
    if width < 1 or height < 1:
        raise ValueError(f"size must be positive, got {size}")
    if colours is not None:
        colours = _vertex_colours(colours, mesh.n_points)
    if isinstance(lighting, VERTEX_LIGHTING):  # Gouraud: shade the vertices
        albedo = GREY if colours is None else colours
        albedo = np.broadcast_to(np.asarray(albedo, dtype=np.float64), (mesh.n_points, 3))
        normals = shaded_normals(mesh.points, mesh.triangles, camera.rotation)
        colours, lighting = lighting.shade(albedo, normals), None
    screen, buffers = rasterise_view(
        mesh.points, mesh.triangles, camera, size, cull_backfaces=cull_backfaces
    )
    mask = buffers.mask
    image = _background(background, width, height)
    if mask.any():
        albedo = _albedo(mesh, colours, buffers, untextured, grey)
        if isinstance(lighting, BlinnPhongLight):
            view_normals = mesh.vertex_normals @ camera.rotation.T
            normals = interpolate(buffers, view_normals, mesh.triangles)[mask]
            normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
            albedo = np.where(np.isfinite(albedo), albedo, np.asarray(grey))
            image[mask] = lighting.shade(albedo, normals)
        elif isinstance(lighting, HeadLight):
            normals = interpolate(buffers, mesh.vertex_normals, mesh.triangles)[mask]
            image[mask] = albedo
            image[mask] = lighting.shade(image[mask], normals, camera.rotation[2])
        elif lighting is None:
            image[mask] = albedo
        else:
            raise TypeError(f"unknown lighting {type(lighting).__name__}")
    return Rendering(image, mask, buffers, screen)


def shaded_normals(points: np.ndarray, triangles: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """(n, 3) unit vertex normals of world-frame ``points`` rotated into the view frame."""
    return vertex_normals(np.asarray(points, dtype=np.float64), triangles) @ np.asarray(rotation).T
