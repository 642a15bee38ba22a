"""Frontal renders of a scan for landmark detection, and the way back to its surface.

When a scan's texture is not a frontal photograph — a UV atlas, a stitched multi-camera
texture in which no face detector finds a face, or no texture at all — the landmark
stage renders the textured mesh with an orthographic camera looking at the face,
detects the 68 points in that image, and carries each 2D detection back to the scan
through the render's triangle and barycentric buffers: to a 3D point on the surface and,
through the triangle's per-corner texture coordinates, to a texture pixel.

Camera (:mod:`morphable.imaging.camera`, :mod:`morphable.geometry.conventions`)
    The view direction ``f`` is a unit vector in the mesh frame pointing from the face
    towards the camera (``+z`` for a scan facing the viewer); the rotation is
    :func:`~morphable.imaging.camera.look_at`'s (image right ``r``, up ``u``: the mesh's
    +y, or an explicit ``up``, made orthogonal to ``f``), and
    :func:`~morphable.imaging.camera.fit_camera` fits the mesh's extent into the image:
    pixel ``x = (p . r - r_min) * scale + margin``, ``y = (u_max - p . u) * scale +
    margin`` (y down), depth ``-p . f`` (smaller is nearer). Orthographic, so the
    barycentric weights of a pixel are those of the 3D triangle. The image is
    :func:`morphable.imaging.render.render`'s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphable.geometry.conventions import uv_to_pixel
from morphable.geometry.mesh import TexturedMesh
from morphable.imaging.camera import Orthographic, ViewCamera, fit_camera, look_at
from morphable.imaging.lighting import HeadLight
from morphable.imaging.render import render
from morphable.landmarks.texture_to_mesh import _closest_on_triangles, _inside_weights
from morphable.raster import RasterBuffers

__all__ = [
    "FrontalView",
    "SurfacePoints",
    "map_to_surface",
    "render_frontal",
    "skin_like",
    "texture_pixels_at",
    "texture_projection_r2",
    "view_direction",
]

#: Default size of the longer side of a render, pixels: dlib's 68-point model is trained
#: on faces ~100-300 px across; a face filling ~500 px is detected at the first scale.
DEFAULT_SIZE = 640
#: Empty border around the face, as a fraction of the render size, so the detector sees
#: the whole head outline.
_MARGIN = 0.1
#: Background colour of renders (RGB), a mid grey that the face outline stands out from.
_BACKGROUND = (96, 96, 96)
#: Lambertian shading of untextured meshes: ambient + diffuse * max(n . f, 0).
_HEADLIGHT = HeadLight(ambient=0.25, diffuse=0.75)
#: Albedo of meshes with neither texture nor skin-like colours.
_GREY = 0.8
#: Pixel neighbourhood searched for the triangle under a sub-pixel position (radius).
_SEARCH_RADIUS = 2
#: Barycentric tolerance for "inside" a screen triangle.
_INSIDE_EPS = 1e-9


@dataclass(frozen=True, eq=False)
class FrontalView:
    """An orthographic render of a mesh and its camera.

    Attributes
    ----------
    image : (h, w, 3) uint8
        The render, row 0 at the top.
    buffers : RasterBuffers
        Triangle-id, barycentric and depth buffers of the render.
    screen : (n, 3) float64
        Each vertex in screen space ``(x, y, depth)``: pixels, depth in mm.
    rotation : (3, 3) float64
        Rows ``r``, ``u``, ``f`` (image right, image up, towards the camera), mesh frame.
    scale : float
        Pixels per millimetre.
    origin : (2,) float64
        ``(r_min, u_max)`` of the mesh in mm, mapped to pixel ``(margin, margin)``.
    margin : float
        Border in pixels.
    """

    image: np.ndarray
    buffers: RasterBuffers
    screen: np.ndarray
    rotation: np.ndarray
    scale: float
    origin: np.ndarray
    margin: float

    def project(self, points: np.ndarray) -> np.ndarray:
        """(p, 3) mesh-frame points (mm) to (p, 2) render pixels ``(x, y)``."""
        return self.camera.project(points)

    @property
    def camera(self) -> ViewCamera:
        """The render's orthographic camera (:func:`~morphable.imaging.camera.fit_camera`)."""
        origin = (self.origin[0], self.origin[1])
        return ViewCamera(self.rotation, None, Orthographic(self.scale, (self.margin,) * 2, origin))


@dataclass(frozen=True, eq=False)
class SurfacePoints:
    """Render pixels carried back onto the mesh surface.

    Attributes
    ----------
    points : (p, 3) float64
        Surface points, mm, mesh frame.
    triangle : (p,) int64
        Triangle holding each point.
    barycentric : (p, 3) float64
        Weights of that triangle's corners.
    texture_pixels : (p, 2) float64 or None
        The points' texture coordinates as texture-image pixels (None without texture
        coordinates or image).
    distance_px : (p,) float64
        0 where the pixel position lies on a visible triangle; otherwise the render
        distance to the nearest visible triangle whose closest point was used.
    """

    points: np.ndarray
    triangle: np.ndarray
    barycentric: np.ndarray
    texture_pixels: np.ndarray | None
    distance_px: np.ndarray

    @property
    def on_surface(self) -> np.ndarray:
        """(p,) bool: positions that fell on a visible triangle."""
        return self.distance_px == 0.0


#: Vertex colours are skin when at least this share of them has a skin hue (red to
#: yellow, R >= G >= B up to :data:`_HUE_SLACK`) and is not fully saturated ...
_SKIN_SHARE = 0.6
_HUE_SLACK = 12.0
_MAX_SATURATION = 0.8
#: ... and their brightness varies by at least this much (0-255; a flat colour shows no
#: face to a detector).
_MIN_LUMA_SD = 4.0


def skin_like(colours: np.ndarray) -> bool:
    """True when per-vertex colours look like a photograph of skin.

    A scanner's colours of a face are mostly red-to-yellow hues of moderate saturation
    with shading and features in them; a false-colour map (a heat map of error or
    curvature), a single flat colour or grey are not, and a detector finds no face in
    a render coloured by them, so :func:`render_frontal` shades the geometry instead.

    Parameters
    ----------
    colours : (n, 3) float or uint8
        RGB, 0-255.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> skin = np.clip([200, 150, 120] + rng.normal(0, 15, (500, 3)), 0, 255)
    >>> hue = rng.uniform(0, 1, 500)  # a jet-like map from blue to red
    >>> heat = 255 * np.stack([np.clip(2 * hue - 0.5, 0, 1), 1 - abs(2 * hue - 1),
    ...                        np.clip(1.5 - 2 * hue, 0, 1)], axis=1)
    >>> skin_like(skin), skin_like(heat), skin_like(np.full((500, 3), 128.0))
    (True, False, False)
    """
    c = np.asarray(colours, dtype=np.float64).reshape(-1, 3)
    if not len(c):
        return False
    r, g, b = c[:, 0], c[:, 1], c[:, 2]
    hi, lo = c.max(axis=1), c.min(axis=1)
    saturation = np.where(hi > 0, (hi - lo) / np.maximum(hi, 1e-12), 0.0)
    hue_ok = (r + _HUE_SLACK >= g) & (g + _HUE_SLACK >= b) & (r > b)
    skin = hue_ok & (saturation <= _MAX_SATURATION)
    luma = 0.299 * r + 0.587 * g + 0.114 * b
    return bool(skin.mean() >= _SKIN_SHARE and luma.std() >= _MIN_LUMA_SD)


def view_direction(mesh: TexturedMesh) -> np.ndarray:
    """The direction a face scan faces: its area-weighted mean triangle normal.

    For an open, roughly frontal face surface the normals of the forehead, cheeks and
    chin average to the direction the face looks in, whatever the scanner frame; a
    closed or degenerate mesh (mean normal near zero) falls back to ``+z``.

    Returns
    -------
    (3,) float64
        Unit vector in the mesh frame, from the face towards a frontal viewer.

    Examples
    --------
    >>> plane = TexturedMesh(points=[[0, 0, 0], [1, 0, 0], [0, 1, 0]], triangles=[[0, 1, 2]])
    >>> view_direction(plane)
    array([0., 0., 1.])
    """
    a, b, c = (mesh.points[mesh.triangles[:, k]] for k in range(3))
    total = np.cross(b - a, c - a).sum(axis=0)  # area-weighted (x 2)
    norm = np.linalg.norm(total)
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
    if area2 == 0.0 or norm < 0.1 * area2:
        return np.array([0.0, 0.0, 1.0])
    return total / norm


def _camera(direction: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    return look_at(direction, up=up)


def render_frontal(
    mesh: TexturedMesh,
    *,
    direction: np.ndarray | str = "auto",
    size: int = DEFAULT_SIZE,
    shading: bool | None = None,
    up: np.ndarray | None = None,
) -> FrontalView:
    """Render a mesh orthographically, looking at its face.

    Parameters
    ----------
    mesh : TexturedMesh
        Coloured by its texture when it has one, else by its vertex colours when they
        look like skin (:func:`skin_like`; a heat map or a flat colour does not), else
        grey.
    direction : (3,) float, "auto" or "z", keyword-only
        From the face towards the camera, mesh frame. ``"auto"`` (default):
        :func:`view_direction`; ``"z"``: ``+z``.
    size : int, keyword-only
        Pixels along the longer side of the image, margin included.
    shading : bool, keyword-only, optional
        Multiply colours by headlight Lambertian shading. Default: only for meshes
        with neither texture nor colours (a texture carries its own lighting).
    up : (3,) float, keyword-only, optional
        The scan's up direction (mesh frame): the image's up axis is its part
        orthogonal to ``direction``. Default: the mesh's +y (+z when looking along y).

    Returns
    -------
    FrontalView

    Raises
    ------
    ValueError
        The mesh has no triangles, zero extent, or the size is too small.
    """
    if mesh.n_triangles == 0:
        raise ValueError("cannot render a mesh without triangles")
    if size < 16:
        raise ValueError(f"render size must be at least 16 px, got {size}")
    if isinstance(direction, str):
        if direction == "auto":
            direction = view_direction(mesh)
        elif direction == "z":
            direction = np.array([0.0, 0.0, 1.0])
        else:
            raise ValueError(f"direction must be 'auto', 'z' or a 3-vector, got {direction!r}")
    colours = not mesh.has_texture and mesh.colours is not None and skin_like(mesh.colours)
    rotation = _camera(direction, up)
    margin = _MARGIN * size
    used = np.unique(mesh.triangles)
    fitted = fit_camera(rotation, mesh.points, size=size, margin=margin, used=used)
    camera, width, height = fitted.camera, fitted.width, fitted.height
    if shading is None:
        shading = not mesh.has_texture and not colours
    rendering = render(
        mesh,
        camera,
        (width, height),
        lighting=_HEADLIGHT if shading else None,
        untextured=not mesh.has_texture and not colours,
        grey=_GREY,
        background=_BACKGROUND,
    )
    image = np.clip(np.rint(rendering.image * 255.0), 0, 255).astype(np.uint8)
    buffers, screen = rendering.buffers, rendering.screen
    scale, origin = camera.projection.scale, np.array(camera.projection.centre)
    return FrontalView(image, buffers, screen, rotation, float(scale), origin, float(margin))


def map_to_surface(view: FrontalView, mesh: TexturedMesh, pixels: np.ndarray) -> SurfacePoints:
    """Carry sub-pixel render positions back to the mesh surface.

    Each position is located in the visible triangle whose screen projection contains
    it (searched among the triangles visible within ``_SEARCH_RADIUS`` pixels of it, the
    nearest in depth where several contain it); its barycentric weights in that screen
    triangle are exact 3D weights (orthographic camera). A position on no visible
    triangle gets the closest point of the nearest visible triangle, with its distance.

    Parameters
    ----------
    view : FrontalView
        From :func:`render_frontal` of ``mesh``.
    mesh : TexturedMesh
    pixels : (p, 2) float
        Render positions ``(x, y)``, pixel centres at integers.

    Returns
    -------
    SurfacePoints

    Raises
    ------
    ValueError
        The render shows no surface at all.
    """
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    tri_buf = view.buffers.triangle
    height, width = tri_buf.shape
    visible_pixels = np.argwhere(tri_buf >= 0)  # (q, 2) rows (y, x)
    if not len(visible_pixels):
        raise ValueError("the render shows no surface")
    corners2d = view.screen[mesh.triangles][:, :, :2]  # (m, 3, 2)
    depth = view.screen[:, 2]
    n = len(pixels)
    triangle = np.zeros(n, dtype=np.int64)
    weights = np.zeros((n, 3))
    distance = np.zeros(n)
    for k, p in enumerate(pixels):
        cx, cy = int(np.rint(p[0])), int(np.rint(p[1]))
        ys = slice(max(cy - _SEARCH_RADIUS, 0), max(min(cy + _SEARCH_RADIUS + 1, height), 0))
        xs = slice(max(cx - _SEARCH_RADIUS, 0), max(min(cx + _SEARCH_RADIUS + 1, width), 0))
        candidates = np.unique(tri_buf[ys, xs])
        candidates = candidates[candidates >= 0]
        if not len(candidates):
            # Far from the surface: the triangles at the nearest visible pixel.
            nearest = visible_pixels[np.argmin(((visible_pixels - p[::-1]) ** 2).sum(axis=1))]
            candidates = np.array([tri_buf[nearest[0], nearest[1]]])
        w = _inside_weights(p, corners2d[candidates])
        inside = np.all(w >= -_INSIDE_EPS, axis=1) & np.isfinite(w).all(axis=1)
        if inside.any():
            hits = candidates[inside]
            hit_w = w[inside]
            z = np.einsum("hk,hk->h", hit_w, depth[mesh.triangles[hits]])
            best = int(np.argmin(z))
            triangle[k] = hits[best]
            weights[k] = np.clip(hit_w[best], 0.0, None)
            weights[k] /= weights[k].sum()
        else:
            cw, cd = _closest_on_triangles(p, corners2d[candidates])
            best = int(np.argmin(cd))
            triangle[k] = candidates[best]
            weights[k] = cw[best]
            distance[k] = cd[best]
    points = np.einsum("pk,pkd->pd", weights, mesh.points[mesh.triangles[triangle]])
    texture_pixels = texture_pixels_at(mesh, triangle, weights)
    return SurfacePoints(points, triangle, weights, texture_pixels, distance)


def texture_pixels_at(
    mesh: TexturedMesh, triangle: np.ndarray, barycentric: np.ndarray
) -> np.ndarray | None:
    """Texture-image pixels of surface points given as triangles and barycentric weights.

    Parameters
    ----------
    mesh : TexturedMesh
    triangle : (p,) int
    barycentric : (p, 3) float

    Returns
    -------
    (p, 2) float64 or None
        Pixels (conventions of :func:`~morphable.geometry.conventions.uv_to_pixel`);
        None when the mesh has no texture image or coordinates.
    """
    if mesh.uv is None or mesh.texture is None:
        return None
    uv = np.einsum("pk,pkd->pd", barycentric, mesh.corner_uv[triangle])
    h, w = mesh.texture.shape[:2]
    return uv_to_pixel(uv, w, h)


def texture_projection_r2(mesh: TexturedMesh, direction: np.ndarray | str = "auto") -> float:
    """How well an affine map of the frontal view explains the texture coordinates.

    A texture that is a frontal photograph (a projective texture) has UVs that are
    close to an affine function of the vertices' frontal ``(r, u)`` position; a UV atlas
    (charts laid out side by side, mirrored halves, a cylindrical unwrap with a seam)
    does not. Used to skip detection in atlases, where a detector could "find" a face in
    a distorted image.

    Parameters
    ----------
    mesh : TexturedMesh
        With texture coordinates.
    direction : as for :func:`render_frontal`

    Returns
    -------
    float
        Coefficient of determination ``1 - SS_res / SS_tot`` of the least-squares fit
        ``uv ~ A (r, u) + b`` over all triangle corners: 1 for an exact frontal
        projection, near 0 (or negative) for an atlas.

    Examples
    --------
    >>> pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.3]], float)
    >>> square = TexturedMesh(points=pts, triangles=[[0, 1, 2], [0, 2, 3]], uv=pts[:, :2])
    >>> round(texture_projection_r2(square, "z"), 6)
    1.0
    """
    if mesh.uv is None:
        raise ValueError("mesh has no texture coordinates")
    if isinstance(direction, str):
        direction = view_direction(mesh) if direction == "auto" else np.array([0.0, 0, 1])
    rotation = _camera(direction)
    xy = (mesh.points[mesh.triangles.ravel()] @ rotation.T)[:, :2]
    uv = mesh.corner_uv.reshape(-1, 2)
    design = np.column_stack([xy, np.ones(len(xy))])
    coef, *_ = np.linalg.lstsq(design, uv, rcond=None)
    residual = ((design @ coef - uv) ** 2).sum()
    total = ((uv - uv.mean(axis=0)) ** 2).sum()
    return 1.0 if total == 0.0 else float(1.0 - residual / total)
