"""Image and texture sampling: bilinear or nearest, with edge clamping.

Pixel coordinates follow :mod:`morphable.geometry.conventions` (x right, y down, pixel
centres at integers from 0); texture coordinates have their origin at the bottom-left
and are converted with :func:`morphable.geometry.conventions.uv_to_pixel`. The landmark
stage reads colours of a frontal render this way and the correspondence stage samples
each scan's texture at the model's texture coordinates (thesis 5.3).
"""

from __future__ import annotations

import numpy as np

from morphable.geometry.conventions import uv_to_pixel

__all__ = ["sample_image", "sample_surface_colours", "sample_texture"]

_MODES = ("bilinear", "nearest")
_UINT8_SCALE = 255.0  # uint8 images are returned on [0, 1]


def _as_image(image: np.ndarray) -> tuple[np.ndarray, float]:
    image = np.asarray(image)
    if image.ndim == 2:
        image = image[:, :, None]
    if image.ndim != 3 or image.shape[0] < 1 or image.shape[1] < 1 or image.shape[2] < 1:
        raise ValueError(f"image must have shape (h, w, c) or (h, w), got {image.shape}")
    if image.dtype == np.uint8:
        return image, _UINT8_SCALE
    if not (np.issubdtype(image.dtype, np.floating) or np.issubdtype(image.dtype, np.integer)):
        raise ValueError(f"image must be uint8 or float, got dtype {image.dtype}")
    return image, 1.0


def _as_points(points: np.ndarray, name: str) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"{name} must have shape (p, 2), got {points.shape}")
    return points


def sample_image(image: np.ndarray, pixels: np.ndarray, *, mode: str = "bilinear") -> np.ndarray:
    """Sample an image at sub-pixel positions.

    Parameters
    ----------
    image : (h, w, c) or (h, w) uint8 or float
        Row 0 at the top. A 2D image is treated as one channel.
    pixels : (p, 2) float
        Positions ``(x, y)`` in pixels: x right, y down, pixel centres at integers.
        Positions outside ``[0, w - 1] x [0, h - 1]`` are clamped to the nearest edge
        pixel centre (edge clamping).
    mode : {"bilinear", "nearest"}, optional
        Bilinear interpolation between the four surrounding pixel centres (default),
        or the value of the pixel whose square contains the position (ties at
        half-integers go to the larger index).

    Returns
    -------
    (p, c) float64
        Sampled values: ``value / 255`` on [0, 1] for uint8 images, the image's own
        scale otherwise. Rows for non-finite positions are NaN.

    Raises
    ------
    ValueError
        If the shapes, dtype or mode are wrong.

    Examples
    --------
    >>> ramp = np.arange(4.0).reshape(1, 4)  # value = x
    >>> sample_image(ramp, np.array([[1.25, 0.0], [-3.0, 0.0], [2.5, 0.0]]))
    array([[1.25],
           [0.  ],
           [2.5 ]])
    >>> sample_image(ramp, np.array([[2.5, 0.0]]), mode="nearest")
    array([[3.]])
    """
    if mode not in _MODES:
        raise ValueError(f"mode must be one of {_MODES}, got {mode!r}")
    image, scale = _as_image(image)
    pixels = _as_points(pixels, "pixels")
    h, w, c = image.shape
    flat = image.reshape(h * w, c)
    finite = np.isfinite(pixels).all(axis=1)
    x = np.clip(np.where(finite, pixels[:, 0], 0.0), 0.0, w - 1.0)
    y = np.clip(np.where(finite, pixels[:, 1], 0.0), 0.0, h - 1.0)

    if mode == "nearest":
        xi = np.minimum(np.floor(x + 0.5).astype(np.intp), w - 1)
        yi = np.minimum(np.floor(y + 0.5).astype(np.intp), h - 1)
        out = flat[yi * w + xi].astype(np.float64)
    else:
        # x, y >= 0 here, so truncation is floor. The lower corner is at most w - 2
        # (h - 2) so that x = w - 1 gets weight 1 on the last column.
        x0 = np.minimum(x.astype(np.intp), max(w - 2, 0))
        y0 = np.minimum(y.astype(np.intp), max(h - 2, 0))
        fx = (x - x0)[:, None]
        fy = (y - y0)[:, None]
        step_x = 1 if w > 1 else 0
        step_y = w if h > 1 else 0
        i00 = y0 * w + x0
        v00 = flat[i00].astype(np.float64)
        v10 = flat[i00 + step_x].astype(np.float64)
        v01 = flat[i00 + step_y].astype(np.float64)
        v11 = flat[i00 + step_x + step_y].astype(np.float64)
        top = v00 + (v10 - v00) * fx
        bottom = v01 + (v11 - v01) * fx
        out = top + (bottom - top) * fy
    if scale != 1.0:
        out = out / scale
    out[~finite] = np.nan
    return out.reshape(len(pixels), c)


def sample_texture(texture: np.ndarray, uv: np.ndarray, *, mode: str = "bilinear") -> np.ndarray:
    """Sample a texture image at texture coordinates.

    Parameters
    ----------
    texture : (h, w, 3) uint8 or float
        RGB texture, row 0 at the top; float textures are taken to be on [0, 1].
    uv : (p, 2) float
        Texture coordinates, origin bottom-left (u right, v up), converted with
        :func:`~morphable.geometry.conventions.uv_to_pixel`; outside [0, 1] they clamp
        to the edge.
    mode : {"bilinear", "nearest"}, optional
        As for :func:`sample_image`.

    Returns
    -------
    (p, 3) float64
        RGB on [0, 1]; NaN rows for non-finite coordinates.

    Examples
    --------
    >>> texture = np.zeros((2, 2, 3), np.uint8)
    >>> texture[0, 0] = (255, 0, 0)  # top-left pixel red
    >>> sample_texture(texture, np.array([[0.0, 1.0], [1.0, 0.0]]))
    array([[1., 0., 0.],
           [0., 0., 0.]])
    """
    texture = np.asarray(texture)
    if texture.ndim != 3 or texture.shape[2] != 3:
        raise ValueError(f"texture must have shape (h, w, 3), got {texture.shape}")
    uv = _as_points(uv, "uv")
    h, w = texture.shape[:2]
    return sample_image(texture, uv_to_pixel(uv, w, h), mode=mode)


def sample_surface_colours(mesh, hit) -> np.ndarray:
    """Colours of a mesh at surface points given as triangles and barycentric coordinates.

    Parameters
    ----------
    mesh : TexturedMesh
        With a texture (sampled bilinearly at the interpolated per-corner UV), else
        per-vertex colours (interpolated), else neither (mid grey).
    hit : ClosestPoints
        ``triangles`` (p,) and ``barycentric`` (p, 3) of the points, e.g. from
        :func:`morphable.geometry.closest.closest_points_on_mesh`.

    Returns
    -------
    (p, 3) float64
        RGB in [0, 1].
    """
    if mesh.has_texture:
        corner_uv = mesh.uv[mesh.triangles_uv[hit.triangles]]  # (p, 3, 2)
        uv = np.einsum("pc,pcd->pd", hit.barycentric, corner_uv)
        return sample_texture(mesh.texture, uv)
    if mesh.colours is not None:
        corners = mesh.triangles[hit.triangles]
        return np.einsum("pc,pcd->pd", hit.barycentric, mesh.colours[corners] / _UINT8_SCALE)
    return np.full((len(hit.triangles), 3), 0.5)
