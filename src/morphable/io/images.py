"""Image files (PNG, JPEG, BMP, and what else Pillow reads) as (h, w, 3) uint8 RGB arrays."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from morphable.errors import FormatError
from morphable.io.atomic import atomic_write

__all__ = ["IMAGE_SUFFIXES", "read_image", "write_image"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
_PIL_FORMAT = {
    ".png": "PNG",
    ".jpg": "JPEG",
    ".jpeg": "JPEG",
    ".bmp": "BMP",
    ".tif": "TIFF",
    ".tiff": "TIFF",
}


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as RGB.

    Returns
    -------
    (h, w, 3) uint8
        Row 0 is the top of the image. Grey, palette and RGBA images are converted to
        RGB (alpha dropped).

    Raises
    ------
    FormatError
        The file is missing, truncated or not an image.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise FormatError(path, "image file not found")
    try:
        with Image.open(path) as image:
            image.load()
            rgb = image.convert("RGB")
    except UnidentifiedImageError:
        raise FormatError(path, "not a readable image") from None
    except (OSError, SyntaxError, ValueError) as error:
        raise FormatError(path, f"unreadable image ({error})") from None
    return np.asarray(rgb, dtype=np.uint8)


def write_image(path: str | os.PathLike, image: np.ndarray, *, quality: int = 95) -> None:
    """Write an ``(h, w, 3)`` uint8 RGB image atomically; format from the suffix.

    ``quality`` applies to JPEG only.
    """
    from PIL import Image

    path = Path(path)
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be (h, w, 3) uint8, got {image.shape} {image.dtype}")
    try:
        fmt = _PIL_FORMAT[path.suffix.lower()]
    except KeyError:
        raise FormatError(path, f"unknown image format {path.suffix!r}") from None
    options = {"quality": quality} if fmt == "JPEG" else {}
    with atomic_write(path, "wb") as handle:
        Image.fromarray(image, "RGB").save(handle, format=fmt, **options)
