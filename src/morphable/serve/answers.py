"""What every handler of ``morphable serve`` shares: request fields and answers.

A handler takes the request's decoded query (``GET``) or JSON body (``POST``) as a dict,
reads its fields with :func:`request_field` (and the parsers below, which answer 400
for a malformed field) and returns a :class:`Response`; a failure is an
:class:`ApiError` (:class:`morphable.serve.api.Api` turns it into JSON).
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from morphable.geometry import TexturedMesh
from morphable.serve.scene import Camera, encode_png, group_colour, point_groups

__all__ = [
    "ApiError",
    "Response",
    "clean_json",
    "mesh_arrays",
    "png_data_url",
    "request_camera",
    "request_field",
    "texture_body",
]

#: Image files a page gets as they are on disk (:func:`texture_body`), by Pillow format.
_AS_IS = {"PNG": "image/png", "JPEG": "image/jpeg"}


class ApiError(Exception):
    """A request that cannot be answered: HTTP ``status`` and a one-line ``message``."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


@dataclass(frozen=True)
class Response:
    """An HTTP answer: status, content type, body bytes and extra headers."""

    status: int
    content_type: str
    body: bytes
    headers: dict[str, str] = field(default_factory=dict)

    @classmethod
    def json(cls, data, status: int = 200) -> Response:
        """A JSON answer (NaN and inf become null)."""
        text = json.dumps(clean_json(data), allow_nan=False)
        return cls(status, "application/json; charset=utf-8", text.encode("utf-8"))


def clean_json(value):
    """``value`` with numpy arrays and scalars as lists and numbers, non-finite floats None.

    Examples
    --------
    >>> clean_json({"a": np.array([1.0, np.nan]), 2: (np.int64(3),)})
    {'a': [1.0, None], '2': [3]}
    """
    if isinstance(value, dict):
        return {str(k): clean_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return clean_json(value.tolist())
    if isinstance(value, np.generic):
        return clean_json(value.item())
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def request_field(data: dict, key: str, kind, default=...):
    """Field ``key`` of a request, of type ``kind`` (``float`` takes ints; no bools).

    A missing or null field is ``default``, or a 400 :class:`ApiError` without one.
    """
    if key not in data or data[key] is None:
        if default is ...:
            raise ApiError(400, f"missing field {key!r}")
        return default
    value = data[key]
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ApiError(400, f"{key} must be a number")
        return float(value)
    if kind is bool:
        if not isinstance(value, bool):
            raise ApiError(400, f"{key} must be true or false")
        return value
    if not isinstance(value, kind):
        raise ApiError(400, f"{key} must be a {kind.__name__}")
    return value


def request_camera(data: dict) -> Camera:
    """The orbit camera of a render request (:meth:`Camera.from_request`), or 400."""
    try:
        return Camera.from_request(data)
    except ValueError as error:
        raise ApiError(400, str(error)) from None


def png_data_url(image: np.ndarray) -> str:
    """An ``(h, w, 3)`` uint8 image as a ``data:image/png;base64,...`` URL."""
    return "data:image/png;base64," + base64.b64encode(encode_png(image)).decode("ascii")


def _file_as_is(path, shape: tuple[int, ...]) -> tuple[str, bytes] | None:
    """``(content type, bytes)`` of an image file a browser decodes as ``read_image`` does.

    None where it might not: not PNG or JPEG, other than 8-bit RGB or grey pixels, a colour
    profile, gamma, transparency or EXIF orientation (which a browser applies and
    :func:`morphable.io.images.read_image` does not), or not of ``shape`` (h, w, 3).
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:  # the header only: no pixels are decoded
            kind = _AS_IS.get(image.format or "")
            if (
                kind is None
                or image.mode not in ("RGB", "L")
                or (image.height, image.width, 3) != tuple(shape)
                or {"icc_profile", "gamma", "transparency"} & set(image.info)
                or image.getexif().get(0x0112, 1) != 1  # orientation
            ):
                return None
        return kind, Path(path).read_bytes()
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError):
        return None  # re-encoded from the pixels the mesh was read with


def texture_body(mesh: TexturedMesh) -> tuple[str, bytes]:
    """A mesh's texture image for a page: ``(content type, bytes)``.

    The image file the mesh was read with (``mesh.texture_path``), sent as it is, where a
    browser decodes it to the pixels of ``mesh.texture``: a PNG or JPEG of 8-bit RGB or grey
    pixels, of the texture's size, without colour profile, gamma, transparency or EXIF
    orientation (a JPEG's pixels may differ by a grey level between decoders). Otherwise
    ``mesh.texture`` encoded as PNG. Sending the file saves the server a PNG encode
    (about 0.1 s for a 704 x 880 scan texture) and the page a larger download.

    Raises
    ------
    ValueError
        The mesh has no texture image.
    """
    if mesh.texture is None:
        raise ValueError("the mesh has no texture image")
    texture_path = getattr(mesh, "texture_path", None)
    if texture_path is not None:
        found = _file_as_is(texture_path, mesh.texture.shape)
        if found is not None:
            return found
    return "image/png", encode_png(mesh.texture)


def mesh_arrays(mesh: TexturedMesh, landmarks: np.ndarray | None = None) -> tuple[dict, dict]:
    """The typed arrays and meta of a mesh answer (``/api/mesh/data``, ``/api/scan/mesh``).

    Parameters
    ----------
    mesh : TexturedMesh
    landmarks : (l, 3) float, optional
        Mesh-frame landmarks, mm; NaN rows (not on the surface) are kept as NaN.

    Returns
    -------
    arrays : dict
        ``positions`` (n, 3) float32 mm; ``triangles`` (m, 3) uint32; ``uv`` (n, 2)
        float32 when each vertex has one texture coordinate, else ``corner_uv`` (m, 3, 2)
        float32 per triangle corner (UV seams); ``colours`` (n, 3) uint8 when the mesh has
        vertex colours; ``landmarks`` (l, 3) float32 when given, with ``landmark_colours``
        (l, 3) uint8 (each point's group colour, :func:`~morphable.serve.scene.point_groups`).
    meta : dict
        ``n_points, n_triangles, textured`` (a texture image exists), ``texture_size``
        ``[width, height]`` or None, ``centre`` and ``radius`` (mm) of the framing the
        server's renderer uses (:func:`morphable.viz.render.framing_for`).
    """
    from morphable.viz.render import framing_for

    arrays = {
        "positions": mesh.points.astype(np.float32),
        "triangles": mesh.triangles.astype(np.uint32),
    }
    if mesh.uv is not None:
        per_vertex = mesh.per_vertex_uv() if mesh.has_per_vertex_uv else None
        if per_vertex is not None:
            arrays["uv"] = per_vertex.astype(np.float32)
        else:
            arrays["corner_uv"] = mesh.corner_uv.astype(np.float32)
    if mesh.colours is not None:
        arrays["colours"] = np.asarray(mesh.colours, dtype=np.uint8)
    if landmarks is not None:
        arrays["landmarks"] = np.asarray(landmarks, dtype=np.float32).reshape(-1, 3)
        groups = point_groups(len(arrays["landmarks"]))
        arrays["landmark_colours"] = np.array([group_colour(g) for g in groups], np.uint8)
    framing = framing_for(mesh)
    texture = mesh.texture
    meta = {
        "n_points": mesh.n_points,
        "n_triangles": mesh.n_triangles,
        "textured": texture is not None and mesh.uv is not None,
        "texture_size": None if texture is None else [texture.shape[1], texture.shape[0]],
        "centre": list(framing.centre),
        "radius": framing.radius,
    }
    return arrays, meta
