"""Shaded orthographic renders of meshes for figures (:func:`morphable.imaging.render.render`).

Camera (:mod:`morphable.imaging.camera`)
    The view direction ``f`` is a unit vector in the mesh frame pointing from the face to
    the camera: ``+z`` for ``"front"``, ``(sin 45°, 0, cos 45°)`` for
    ``"three_quarter"`` (the camera moved towards the subject's left ear, +x), ``+x`` for
    ``"side"`` (the subject's left profile); its rotation is
    :func:`~morphable.imaging.camera.look_at`'s, and
    :func:`~morphable.imaging.camera.framed_camera` frames a :class:`Framing` (by
    default the centre of the mesh's bounding box and its bounding sphere, with a
    margin, the same in every view).

Lighting
    :class:`~morphable.imaging.lighting.BlinnPhongLight`, per pixel. Albedo: explicit
    per-vertex ``colours``, else the mesh's texture, else its per-vertex colours, else a
    light grey.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from morphable.geometry import TexturedMesh
from morphable.imaging.camera import ViewCamera, framed_camera, look_at
from morphable.imaging.lighting import BlinnPhongLight
from morphable.imaging.render import render
from morphable.raster import RasterBuffers

__all__ = [
    "VIEWS",
    "Framing",
    "Rendering",
    "framing_for",
    "render_mesh",
    "render_with_buffers",
    "view_camera",
    "view_rotation",
]

View = Literal["front", "three_quarter", "side"]
#: view direction (face -> camera) of each named view, mesh frame
VIEWS: dict[str, tuple[float, float, float]] = {
    "front": (0.0, 0.0, 1.0),
    "three_quarter": (float(np.sin(np.pi / 4)), 0.0, float(np.cos(np.pi / 4))),
    "side": (1.0, 0.0, 0.0),
}

#: the light of figures: from the upper left front, fixed to the camera
DEFAULT_LIGHT = BlinnPhongLight()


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
    """(3, 3) rows ``r, u, f`` (image right, image up, towards the camera), mesh frame:
    :func:`~morphable.imaging.camera.look_at` of a named view or a direction."""
    if isinstance(view, str) and view not in VIEWS:
        raise ValueError(f"view must be one of {sorted(VIEWS)}, got {view!r}")
    return look_at(VIEWS[view] if isinstance(view, str) else view)


def view_camera(
    view: View | tuple[float, float, float], framing: Framing, size: tuple[int, int]
) -> ViewCamera:
    """The orthographic camera of :func:`render_mesh`: ``view`` framing ``framing``."""
    return framed_camera(view_rotation(view), framing.centre, framing.radius, size)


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
        The vertices in screen coordinates (``camera.screen``).
    buffers : RasterBuffers
        The triangle / barycentric / depth buffers of the image.
    camera : ViewCamera
        The camera that drew it (:func:`view_camera`).
    """

    image: np.ndarray
    rot: np.ndarray
    framing: Framing
    screen: np.ndarray
    buffers: RasterBuffers
    camera: ViewCamera


def render_mesh(
    mesh: TexturedMesh,
    *,
    view: View | tuple[float, float, float] = "front",
    size: int | tuple[int, int] = 512,
    colours: np.ndarray | None = None,
    light: BlinnPhongLight = DEFAULT_LIGHT,
    framing: Framing | None = None,
    untextured: bool = False,
    background: tuple[int, int, int] = (255, 255, 255),
) -> np.ndarray:
    """Render a mesh with an orthographic camera and Blinn-Phong lighting (module docstring).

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
    light : BlinnPhongLight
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
    light: BlinnPhongLight = DEFAULT_LIGHT,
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
    camera = view_camera(view, frame, (w, h))
    rendering = render(
        mesh,
        camera,
        (w, h),
        lighting=light,
        colours=colours,
        untextured=untextured,
        background=background,
    )
    pixels = np.clip(np.rint(rendering.image * 255.0), 0, 255).astype(np.uint8)
    return Rendering(
        pixels, camera.rotation, frame, rendering.screen, rendering.buffers, camera
    )
