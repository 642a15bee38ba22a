"""Coordinate conventions of morphable — stated once, followed everywhere.

Units
    Lengths are millimetres. Angles are radians in code, degrees only in user-facing
    text and file metadata that says so.

World / scan frame (right-handed)
    x from the subject's right ear towards the left ear (image right in a frontal view),
    y up, z out of the face towards the viewer. This is the frame of the ICT-FaceKit and
    Basel models. Raw scans are stored in the scanner's own frame; every stage that needs
    the canonical frame computes a similarity transform into it and keeps it.

Euler angles
    ``R = Rz(roll) @ Ry(yaw) @ Rx(pitch)`` applied to column vectors, each factor a
    right-handed rotation about its axis: pitch about x (positive tips the nose down),
    yaw about y (positive turns the nose towards +x), roll about z (positive turns +y
    towards -x). :func:`morphable.transforms.rotation.euler_to_rotation` builds it.

Images
    Arrays are ``(h, w, 3)`` uint8 RGB (or float in [0, 1] where stated), row 0 at the top.
    Pixel coordinates are ``(x, y)``: x right, y down, **pixel centres at integers from
    0**, so pixel ``(i, j)`` (column i, row j) covers ``[i - 0.5, i + 0.5] x
    [j - 0.5, j + 0.5]`` and the whole image spans ``[-0.5, w - 0.5] x [-0.5, h - 0.5]``.
    Indexing an array is ``image[y, x]``.

Texture coordinates (UV)
    ``(u, v)`` in [0, 1], origin at the **bottom-left** of the texture image, u right,
    v up (OBJ, PLY, VRML and the thesis, 2.1). Converted by :func:`uv_to_pixel` and
    :func:`pixel_to_uv`: u = 0 is the left edge of the image, v = 0 its bottom edge.

Landmark files
    iBUG ``.pts`` files store 1-based pixel coordinates (the Matlab convention of the
    300-W annotations, as menpo reads them); readers subtract 1, writers add 1, so in
    memory every 2D landmark follows the pixel convention above.

Triangles
    ``(m, 3)`` integer vertex indices, counter-clockwise seen from outside the surface,
    so that ``cross(b - a, c - a)`` points outwards. Texture coordinates may be per
    triangle corner (``triangles_uv`` indexing ``uv``) so that UV seams survive.

Camera / rasteriser screen space
    Screen points are ``(x, y, depth)``: x, y in pixels as above, depth increasing away
    from the camera (smaller is nearer).
"""

from __future__ import annotations

import numpy as np

__all__ = ["pixel_to_uv", "uv_to_pixel"]


def uv_to_pixel(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """Texture coordinates to pixel coordinates.

    Parameters
    ----------
    uv : (n, 2) float
        Texture coordinates, origin bottom-left, in [0, 1].
    width, height : int
        Texture image size in pixels.

    Returns
    -------
    (n, 2) float64
        Pixel coordinates ``(x, y)``, x right, y down, pixel centres at integers.

    Examples
    --------
    >>> uv_to_pixel(np.array([[0.0, 1.0], [1.0, 0.0], [0.5, 0.5]]), 4, 2)
    array([[-0.5, -0.5],
           [ 3.5,  1.5],
           [ 1.5,  0.5]])
    """
    uv = np.asarray(uv, dtype=np.float64)
    x = uv[..., 0] * width - 0.5
    y = (1.0 - uv[..., 1]) * height - 0.5
    return np.stack([x, y], axis=-1)


def pixel_to_uv(pixels: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixel coordinates to texture coordinates: the inverse of :func:`uv_to_pixel`.

    Examples
    --------
    >>> pixel_to_uv(np.array([[1.5, 0.5]]), 4, 2)
    array([[0.5, 0.5]])
    """
    pixels = np.asarray(pixels, dtype=np.float64)
    u = (pixels[..., 0] + 0.5) / width
    v = 1.0 - (pixels[..., 1] + 0.5) / height
    return np.stack([u, v], axis=-1)
