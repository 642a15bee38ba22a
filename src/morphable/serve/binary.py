"""Typed-array containers: how meshes and model bases travel to the browser.

The pages draw 3D with WebGL2 and get geometry, not images. One answer holds named
arrays, each of which the page wraps without copying in the JavaScript typed array of
its dtype (``new Float32Array(buffer, offset, count)``):

=========  ======================================================================
bytes      content
=========  ======================================================================
0-3        magic ``b"MMA1"``
4-7        ``H``: length of the header, uint32 little-endian
8-(8+H)    header: UTF-8 JSON, padded with spaces so the first array starts at a
           multiple of 8; ``{"arrays": {name: {"dtype", "shape", "offset",
           "nbytes"}}, "meta": {...}}``, offsets from the start of the answer
...        the arrays, C order, little-endian, each starting at a multiple of 8
=========  ======================================================================

dtypes are ``float32``, ``uint32``, ``int32`` and ``uint8`` (those a typed array reads
directly). Served as ``application/octet-stream`` (:data:`CONTENT_TYPE`); the page's
reader is ``readArrays`` in ``static/common.js``.
"""

from __future__ import annotations

import json
import struct

import numpy as np

__all__ = ["CONTENT_TYPE", "MAGIC", "pack_arrays", "unpack_arrays"]

MAGIC = b"MMA1"
CONTENT_TYPE = "application/octet-stream"
#: dtypes a JavaScript typed array reads directly.
DTYPES = ("float32", "uint32", "int32", "uint8")
_ALIGN = 8


def _pad(n: int) -> int:
    return (-n) % _ALIGN


def pack_arrays(arrays: dict[str, np.ndarray], meta: dict | None = None) -> bytes:
    """Arrays and a JSON-able ``meta`` dict as one container (module docstring).

    Parameters
    ----------
    arrays : dict of str to ndarray
        Each of dtype float32, uint32, int32 or uint8 (any other is refused, so a float64
        array is converted on purpose by the caller, not silently).
    meta : dict, optional
        JSON-serialisable values (numbers, strings, lists).

    Returns
    -------
    bytes

    Examples
    --------
    >>> body = pack_arrays({"p": np.arange(6, dtype=np.float32).reshape(2, 3)}, {"n": 2})
    >>> arrays, meta = unpack_arrays(body)
    >>> arrays["p"].tolist(), meta
    ([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]], {'n': 2})
    """
    entries, blobs = {}, []
    for name, array in arrays.items():
        a = np.asarray(array)
        if a.dtype.name not in DTYPES:
            raise ValueError(f"array {name!r}: dtype {a.dtype} is not one of {DTYPES}")
        blobs.append(np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<")).tobytes())
        entries[name] = {"dtype": a.dtype.name, "shape": list(a.shape), "nbytes": a.nbytes}

    def header_for(start: int) -> bytes:
        offset = start
        for entry, blob in zip(entries.values(), blobs, strict=True):
            entry["offset"] = offset
            offset += len(blob) + _pad(len(blob))
        return json.dumps({"arrays": entries, "meta": meta or {}}, allow_nan=False).encode()

    # offsets are written in the header, whose length moves them: settle in a few passes
    start = 0
    for _ in range(8):
        text = header_for(start)
        length = len(text) + _pad(8 + len(text))
        if 8 + length == start:
            break
        start = 8 + length
    text = header_for(start)
    header = text + b" " * (start - 8 - len(text))
    parts = [MAGIC, struct.pack("<I", len(header)), header]
    for blob in blobs:
        parts += [blob, b"\0" * _pad(len(blob))]
    return b"".join(parts)


def unpack_arrays(body: bytes) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays and meta of a :func:`pack_arrays` container (read-only views).

    Raises
    ------
    ValueError
        Not such a container, or truncated.
    """
    if len(body) < 8 or body[:4] != MAGIC:
        raise ValueError("not a typed-array container (no MMA1 magic)")
    (length,) = struct.unpack("<I", body[4:8])
    if 8 + length > len(body):
        raise ValueError("typed-array container: header runs past the end")
    header = json.loads(body[8 : 8 + length].decode("utf-8"))
    arrays = {}
    for name, entry in header["arrays"].items():
        start, nbytes = int(entry["offset"]), int(entry["nbytes"])
        if start % _ALIGN or start + nbytes > len(body):
            raise ValueError(f"typed-array container: array {name!r} misplaced or truncated")
        dtype = np.dtype(entry["dtype"]).newbyteorder("<")
        arrays[name] = np.frombuffer(body, dtype=dtype, count=nbytes // dtype.itemsize,
                                     offset=start).reshape(entry["shape"])  # fmt: skip
    return arrays, header.get("meta", {})
