"""The camera a scan's texture was photographed with, recovered from its texture coordinates.

A scanner whose texture is one photograph (a structured-light or stereo head with one
colour camera, and ``morphable synth``'s scanner) maps each vertex to the pixel where that
camera saw it: the texture coordinates are a projection of the vertices. The direct
linear transform (DLT) recovers that 3 x 4 projection from the vertex-pixel pairs, with
Hartley's normalisation of both point sets (Hartley and Zisserman, *Multiple View
Geometry*, 2nd ed., 2004, algorithm 7.1). On such a texture it fits to a small fraction
of a pixel; on a texture atlas (several views side by side, BU-3DFE's two-view
textures, or an unwrapped layout) no single projection fits, and
:func:`fit_texture_camera` says so by returning None.

With the camera, a 2D landmark on the texture is a line in the scan's frame (the pixel's
back-projected ray) even where the scan has no surface behind it: the rim of an eye
hole, the lip gap, the underside of a jaw the scanner did not reach. Correspondence lifts
such a point to the place on its ray nearest to where the other scans put it
(:meth:`TextureCamera.nearest_on_rays`).

Conventions: scan frame, mm; texture pixels as
:func:`~morphable.geometry.conventions.uv_to_pixel` gives them (x right, y down, pixel
centres at integers from 0), the pixels of ``.pts`` files as read by
:mod:`morphable.io.landmarks`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphable.geometry.mesh import TexturedMesh
from morphable.landmarks.texture_to_mesh import texture_corner_pixels

__all__ = ["MAX_RESIDUAL_PX", "FIT_SAMPLES", "TextureCamera", "fit_texture_camera"]

#: A projection is the texture's camera when 95 % of the fitted texture corners lie
#: within this many pixels of it (a texture atlas misses by tens to hundreds of pixels; a
#: real camera's lens distortion, uncorrected, by about a pixel at the image's edge).
MAX_RESIDUAL_PX = 1.0
#: Texture corners the projection is fitted to (an even sample; all when fewer).
FIT_SAMPLES = 5000


@dataclass(frozen=True, eq=False)
class TextureCamera:
    """A 3 x 4 projection from the scan's frame (mm) to its texture's pixels.

    Attributes
    ----------
    projection : (3, 4) float64
        ``P``: a point ``X`` (mm, scan frame) is seen at pixel ``(u / w, v / w)`` where
        ``(u, v, w) = P [X, 1]``.
    residual_px : float
        95th percentile of the fitted texture corners' distance from their projection,
        pixels.

    Examples
    --------
    A pinhole camera at the origin looking along +z with a 100 px focal length:

    >>> camera = TextureCamera(np.array([[100., 0, 50, 0], [0, 100, 50, 0], [0, 0, 1, 0]]), 0.0)
    >>> camera.project(np.array([[10., 0, 100]])).tolist()
    [[60.0, 50.0]]
    >>> camera.nearest_on_rays(np.array([[60., 50]]), np.array([[30., 5, 300]])).round(6).tolist()
    [[30.0, 0.0, 300.0]]
    """

    projection: np.ndarray
    residual_px: float

    def project(self, points: np.ndarray) -> np.ndarray:
        """``(n, 2)`` pixels of ``(n, 3)`` points (mm, scan frame)."""
        h = np.c_[np.asarray(points, dtype=np.float64), np.ones(len(points))] @ self.projection.T
        return h[:, :2] / h[:, 2:]

    def rays(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each pixel's back-projected line: a point on it and its unit direction.

        Parameters
        ----------
        pixels : (n, 2) float

        Returns
        -------
        origins, directions : (n, 3) float64
            mm, scan frame. For a projective camera the origin is the camera's centre;
            for an affine one (centre at infinity) a point on the line.
        """
        pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        centre = np.linalg.svd(self.projection)[2][-1]  # homogeneous: P C = 0
        # a homogeneous point that projects onto each pixel (at infinity for some cameras)
        through = (np.linalg.pinv(self.projection) @ np.c_[pixels, np.ones(len(pixels))].T).T
        if abs(centre[3]) > 1e-12 * np.linalg.norm(centre[:3]):
            origins = np.broadcast_to(centre[:3] / centre[3], (len(pixels), 3)).copy()
            # the line joining the two homogeneous points, as a direction
            directions = centre[3] * through[:, :3] - through[:, 3:] * centre[:3]
        else:  # affine camera: every ray runs along the centre's direction
            origins = through[:, :3] / through[:, 3:]
            directions = np.broadcast_to(centre[:3], (len(pixels), 3)).copy()
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        return origins, directions

    def nearest_on_rays(self, pixels: np.ndarray, points: np.ndarray) -> np.ndarray:
        """``(n, 3)``: on each pixel's ray, the point nearest to the matching point.

        Parameters
        ----------
        pixels : (n, 2) float
            Texture pixels.
        points : (n, 3) float
            mm, scan frame (e.g. where the other scans predict each landmark).
        """
        origins, directions = self.rays(pixels)
        offset = np.asarray(points, dtype=np.float64) - origins
        along = np.einsum("nd,nd->n", offset, directions)
        return origins + along[:, None] * directions


def fit_texture_camera(
    mesh: TexturedMesh,
    *,
    max_residual_px: float = MAX_RESIDUAL_PX,
    samples: int = FIT_SAMPLES,
) -> TextureCamera | None:
    """The single camera whose projection the mesh's texture coordinates are, if any.

    Parameters
    ----------
    mesh : TexturedMesh
        With texture coordinates and a texture image (for its size in pixels).
    max_residual_px : float, keyword-only
        The fit is the texture's camera when its :attr:`TextureCamera.residual_px` is at
        most this.
    samples : int, keyword-only
        Texture corners to fit to, spread evenly over the mesh's triangles.

    Returns
    -------
    TextureCamera or None
        None for a mesh without texture coordinates or image, with fewer than 6
        textured corners, or whose texture no single projection explains (an atlas).

    Examples
    --------
    A textured grid photographed by a pinhole camera is recovered exactly:

    >>> x, y = np.meshgrid(np.linspace(-50, 50, 11), np.linspace(-60, 60, 13))
    >>> points = np.c_[x.ravel(), y.ravel(), 20 * np.cos(x.ravel() / 40.0)]
    >>> camera = TextureCamera(np.array([[800., 0, 320, 0], [0, -800, 400, 0],
    ...                                  [0, 0, -1, 500]]), 0.0)
    >>> pixels = camera.project(points)
    >>> uv = np.c_[(pixels[:, 0] + 0.5) / 640, 1 - (pixels[:, 1] + 0.5) / 800]
    >>> quads = np.arange(13 * 11).reshape(13, 11)[:-1, :-1].ravel()
    >>> triangles = np.r_[np.c_[quads, quads + 1, quads + 12], np.c_[quads, quads + 12, quads + 11]]
    >>> mesh = TexturedMesh(points, triangles, uv=uv, texture=np.zeros((800, 640, 3), np.uint8))
    >>> fitted = fit_texture_camera(mesh)
    >>> bool(fitted.residual_px < 1e-6), bool(np.abs(fitted.project(points) - pixels).max() < 1e-6)
    (True, True)
    """
    if mesh.uv is None or mesh.texture is None or mesh.n_triangles == 0:
        return None
    pixels = texture_corner_pixels(mesh).reshape(-1, 2)
    points = mesh.points[mesh.triangles].reshape(-1, 3)
    keep = np.isfinite(pixels).all(axis=1)
    pixels, points = pixels[keep], points[keep]
    if len(points) < 6:
        return None
    if len(points) > samples:
        chosen = np.linspace(0, len(points) - 1, samples).round().astype(np.int64)
        pixels, points = pixels[chosen], points[chosen]
    projection = _dlt(points, pixels)
    if projection is None:
        return None
    camera = TextureCamera(projection, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        residual = np.linalg.norm(camera.project(points) - pixels, axis=1)
    residual_px = float(np.percentile(residual, 95)) if np.isfinite(residual).all() else np.inf
    if not residual_px <= max_residual_px:
        return None
    return TextureCamera(projection, residual_px)


def _dlt(points: np.ndarray, pixels: np.ndarray) -> np.ndarray | None:
    """Normalised DLT: the ``(3, 4)`` projection best mapping ``points`` (n, 3) to
    ``pixels`` (n, 2) in the algebraic least-squares sense; None when degenerate."""
    mean_x, mean_p = points.mean(axis=0), pixels.mean(axis=0)
    spread_x = np.linalg.norm(points - mean_x, axis=1).mean()
    spread_p = np.linalg.norm(pixels - mean_p, axis=1).mean()
    if not (spread_x > 0 and spread_p > 0):
        return None
    sx, sp = np.sqrt(3.0) / spread_x, np.sqrt(2.0) / spread_p
    to_x = np.diag([sx, sx, sx, 1.0])
    to_x[:3, 3] = -sx * mean_x
    to_p = np.array([[sp, 0.0, -sp * mean_p[0]], [0.0, sp, -sp * mean_p[1]], [0.0, 0.0, 1.0]])
    xh = np.c_[(points - mean_x) * sx, np.ones(len(points))]
    ph = (pixels - mean_p) * sp
    rows = np.zeros((2 * len(points), 12))
    rows[0::2, 0:4] = xh
    rows[0::2, 8:12] = -ph[:, :1] * xh
    rows[1::2, 4:8] = xh
    rows[1::2, 8:12] = -ph[:, 1:] * xh
    singular, vectors = np.linalg.svd(rows, full_matrices=False)[1:]
    if singular[-2] <= 1e-12 * singular[0]:  # more than one solution: degenerate points
        return None
    normalised = vectors[-1].reshape(3, 4)
    return np.linalg.inv(to_p) @ normalised @ to_x
