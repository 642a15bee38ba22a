"""Shaded orthographic renders of meshes (z-buffer, back-face culling, Phong lighting).

Camera (:mod:`morphable.geometry.conventions`)
    The view direction ``f`` is a unit vector in the mesh frame pointing from the face to
    the camera: ``+z`` for ``"front"``, ``(sin 45°, 0, cos 45°)`` for
    ``"three_quarter"`` (the camera moved towards the subject's left ear, +x), ``+x`` for
    ``"side"`` (the subject's left profile). Image right ``r = normalise(y x f)``, image
    up ``u = f x r`` (a right-handed camera, so the rasteriser's back-face test holds).
    A mesh point ``p`` maps to pixel ``x = (r.p - r.c) s + (w - 1) / 2``,
    ``y = (u.c - u.p) s + (h - 1) / 2`` (y down), depth ``-f.p`` (smaller is nearer),
    with ``c`` and the scale ``s`` (pixels per mm) from a :class:`Framing`: by default the
    centre of the mesh's bounding box and a scale fitting its bounding sphere into the
    image with a margin, the same in every view.

Lighting
    Per-pixel (Phong-interpolated) vertex normals in camera coordinates ``n``, a
    directional light ``l`` fixed to the camera, Blinn-Phong: ``rgb = albedo * (ambient +
    diffuse * max(n.l, 0)) + specular * max(n.h, 0) ** shininess`` with
    ``h = normalise(l + view)``. Albedo: explicit per-vertex ``colours``, else the mesh's
    texture, else its per-vertex colours, else a light grey.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from morphable.geometry import TexturedMesh
from morphable.raster import RasterBuffers, interpolate, rasterise, sample_texture

__all__ = [
    "VIEWS",
    "Framing",
    "Light",
    "Rendering",
    "framing_for",
    "project_to_screen",
    "render_mesh",
    "render_with_buffers",
    "view_rotation",
]

View = Literal["front", "three_quarter", "side"]
#: view direction (face -> camera) of each named view, mesh frame
VIEWS: dict[str, tuple[float, float, float]] = {
    "front": (0.0, 0.0, 1.0),
    "three_quarter": (float(np.sin(np.pi / 4)), 0.0, float(np.cos(np.pi / 4))),
    "side": (1.0, 0.0, 0.0),
}
#: empty border around the bounding sphere, fraction of the image size
MARGIN = 0.04
#: albedo of meshes without texture or colours (linear RGB)
GREY = (0.78, 0.78, 0.78)


@dataclass(frozen=True)
class Light:
    """A directional light fixed to the camera, Blinn-Phong coefficients.

    Attributes
    ----------
    direction : (3,) float
        Towards the light, camera frame (x right, y up, z to the viewer): default from
        the upper left front.
    ambient, diffuse, specular : float
        Weights, on [0, 1] RGB.
    shininess : float
        Blinn-Phong exponent.
    """

    direction: tuple[float, float, float] = (-0.35, 0.45, 0.82)
    ambient: float = 0.3
    diffuse: float = 0.7
    specular: float = 0.08
    shininess: float = 20.0


@dataclass(frozen=True)
class Framing:
    """What part of the mesh frame fills the image.

    Attributes
    ----------
    centre : (3,) float
        Mesh-frame point (mm) at the image centre.
    radius : float
        Radius (mm) that fills the image minus its margin.
    """

    centre: tuple[float, float, float]
    radius: float


def framing_for(*meshes: TexturedMesh) -> Framing:
    """Centre of the meshes' joint bounding box and the radius of its bounding sphere.

    Examples
    --------
    >>> square = TexturedMesh([[0, 0, 0], [2, 0, 0], [2, 2, 0]], [[0, 1, 2]])
    >>> f = framing_for(square)
    >>> f.centre, round(f.radius, 6)
    ((1.0, 1.0, 0.0), 1.414214)
    """
    if not meshes:
        raise ValueError("framing_for needs at least one mesh")
    points = np.concatenate([m.points for m in meshes])
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2
    radius = float(np.linalg.norm(points - centre, axis=1).max())
    return Framing(tuple(float(c) for c in centre), max(radius, 1e-9))


def view_rotation(view: View | tuple[float, float, float]) -> np.ndarray:
    """(3, 3) rows ``r, u, f`` (image right, image up, towards the camera), mesh frame."""
    if isinstance(view, str) and view not in VIEWS:
        raise ValueError(f"view must be one of {sorted(VIEWS)}, got {view!r}")
    f = np.asarray(VIEWS[view] if isinstance(view, str) else view, dtype=np.float64)
    if f.shape != (3,) or not np.linalg.norm(f) > 0:
        raise ValueError(f"a view direction must be a non-zero (3,) vector, got {view!r}")
    f = f / np.linalg.norm(f)
    hint = np.array([0.0, 1.0, 0.0]) if abs(f[1]) < 0.99 else np.array([0.0, 0.0, 1.0])
    r = np.cross(hint, f)
    r /= np.linalg.norm(r)
    return np.stack([r, np.cross(f, r), f])


def _albedo(mesh: TexturedMesh, colours, buffers, untextured: bool) -> np.ndarray:
    h, w = buffers.triangle.shape
    if untextured:
        return np.broadcast_to(np.asarray(GREY), (h, w, 3))
    if colours is not None:
        c = np.asarray(colours)
        c = c.astype(np.float64) / 255.0 if c.dtype == np.uint8 else c.astype(np.float64)
        if c.shape != (mesh.n_points, 3):
            raise ValueError(f"colours must have shape ({mesh.n_points}, 3), got {c.shape}")
        return interpolate(buffers, c, mesh.triangles)
    if mesh.texture is not None and mesh.uv is not None:
        uv = interpolate(buffers, mesh.corner_uv, mesh.triangles)
        out = np.full((h, w, 3), np.nan)
        mask = buffers.mask
        out[mask] = sample_texture(mesh.texture, uv[mask])
        return out
    if mesh.colours is not None:
        return interpolate(buffers, mesh.colours.astype(np.float64) / 255.0, mesh.triangles)
    return np.broadcast_to(np.asarray(GREY), (h, w, 3))


def project_to_screen(
    points: np.ndarray, rot: np.ndarray, framing: Framing, size: tuple[int, int]
) -> np.ndarray:
    """Screen coordinates of mesh-frame points, as :func:`render_mesh` projects them.

    Parameters
    ----------
    points : (n, 3) float
        mm, mesh frame.
    rot : (3, 3) float
        :func:`view_rotation` of the view.
    framing : Framing
    size : (width, height)
        Image size, pixels.

    Returns
    -------
    (n, 3) float64
        Column ``x`` and row ``y`` in pixels (centres at integers, y down) and depth
        (mm, larger is further from the camera).
    """
    w, h = size
    cam = np.asarray(points, dtype=np.float64) @ rot.T  # (n, 3): right, up, towards camera
    centre = rot @ np.asarray(framing.centre, dtype=np.float64)
    scale = (1.0 - 2 * MARGIN) * min(w, h) / (2.0 * framing.radius)
    screen = np.empty_like(cam)
    screen[:, 0] = (cam[:, 0] - centre[0]) * scale + (w - 1) / 2.0
    screen[:, 1] = (centre[1] - cam[:, 1]) * scale + (h - 1) / 2.0
    screen[:, 2] = -cam[:, 2]
    return screen


@dataclass(frozen=True, eq=False)
class Rendering:
    """An image from :func:`render_with_buffers` with what drew it.

    Attributes
    ----------
    image : (h, w, 3) uint8
    rot : (3, 3) float64
        The view rotation.
    framing : Framing
    screen : (n, 3) float64
        The vertices in screen coordinates (:func:`project_to_screen`).
    buffers : RasterBuffers
        The triangle / barycentric / depth buffers of the image.
    """

    image: np.ndarray
    rot: np.ndarray
    framing: Framing
    screen: np.ndarray
    buffers: RasterBuffers


def render_mesh(
    mesh: TexturedMesh,
    *,
    view: View | tuple[float, float, float] = "front",
    size: int | tuple[int, int] = 512,
    colours: np.ndarray | None = None,
    light: Light = Light(),
    framing: Framing | None = None,
    untextured: bool = False,
    background: tuple[int, int, int] = (255, 255, 255),
) -> np.ndarray:
    """Render a mesh with an orthographic camera and Phong lighting (module docstring).

    Parameters
    ----------
    mesh : TexturedMesh
        mm, counter-clockwise outward winding.
    view : {"front", "three_quarter", "side"} or (3,) float
        Named view or a view direction (face -> camera), mesh frame.
    size : int or (width, height)
        Image size, pixels.
    colours : (n, 3) uint8 or float in [0, 1], optional
        Per-vertex albedo overriding the mesh's texture and colours (e.g. an error map).
    light : Light
    framing : Framing, optional
        Shared framing for renders that must line up (default :func:`framing_for`).
    untextured : bool
        Shade a uniform grey (the thesis's "texture-free rendering of the shape").
    background : (3,) int
        RGB of pixels no triangle covers.

    Returns
    -------
    (h, w, 3) uint8

    Examples
    --------
    >>> tri = TexturedMesh([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> image = render_mesh(tri, size=9)
    >>> image.shape, bool(image[4, 4].max() < 255), image[0, 0].tolist()
    ((9, 9, 3), True, [255, 255, 255])
    >>> bool((render_mesh(tri, size=9, view=(0.0, 0.0, -1.0)) == 255).all())  # back face
    True
    """
    return render_with_buffers(
        mesh,
        view=view,
        size=size,
        colours=colours,
        light=light,
        framing=framing,
        untextured=untextured,
        background=background,
    ).image


def render_with_buffers(
    mesh: TexturedMesh,
    *,
    view: View | tuple[float, float, float] = "front",
    size: int | tuple[int, int] = 512,
    colours: np.ndarray | None = None,
    light: Light = Light(),
    framing: Framing | None = None,
    untextured: bool = False,
    background: tuple[int, int, int] = (255, 255, 255),
) -> Rendering:
    """:func:`render_mesh`, keeping the projection and raster buffers for overlays.

    Parameters as :func:`render_mesh`.

    Examples
    --------
    >>> tri = TexturedMesh([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> out = render_with_buffers(tri, size=9)
    >>> bool((out.image == render_mesh(tri, size=9)).all()), bool(out.buffers.mask[4, 4])
    (True, True)
    """
    w, h = (size, size) if isinstance(size, int) else size
    if w < 1 or h < 1:
        raise ValueError(f"size must be positive, got {size}")
    frame = framing or framing_for(mesh)
    rot = view_rotation(view)
    screen = project_to_screen(mesh.points, rot, frame, (w, h))
    buffers = rasterise(screen, mesh.triangles, w, h, cull_backfaces=True)
    mask = buffers.mask
    image = np.empty((h, w, 3), dtype=np.float64)
    image[:] = np.asarray(background, dtype=np.float64) / 255.0
    if mask.any():
        normals = interpolate(buffers, mesh.vertex_normals @ rot.T, mesh.triangles)[mask]
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        to_light = np.asarray(light.direction, dtype=np.float64)
        to_light = to_light / np.linalg.norm(to_light)
        half = to_light + np.array([0.0, 0.0, 1.0])
        half /= np.linalg.norm(half)
        lambert = np.clip(normals @ to_light, 0.0, None)
        spec = np.clip(normals @ half, 0.0, None) ** light.shininess * (lambert > 0)
        albedo = np.asarray(_albedo(mesh, colours, buffers, untextured))[mask]
        albedo = np.where(np.isfinite(albedo), albedo, np.asarray(GREY))
        shaded = albedo * (light.ambient + light.diffuse * lambert)[:, None]
        image[mask] = shaded + light.specular * spec[:, None]
    pixels = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
    return Rendering(pixels, rot, frame, screen, buffers)
