"""STL (``.stl``) triangle soups, ASCII and binary.

STL stores three positions per triangle and no shared vertices. By default the reader
merges vertices whose positions are exactly equal (compared as numbers, so ``-0.0``
equals ``0.0``), numbering them in order of first appearance, so the result is
deterministic and a mesh written by :func:`write` reads back with its own vertex order
whenever its vertex positions are distinct and every vertex is used by a triangle.
``merge=False`` keeps three vertices per triangle (vertex ``3 t + c`` is corner ``c`` of
triangle ``t``). Facet normals and the binary attribute bytes are not kept: normals
follow from the counter-clockwise corner order.

Binary STL stores float32: writing a binary file rounds points to float32. ASCII output
(``ascii=True``) writes float64 ``repr`` and reads back bit for bit.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from morphable.errors import FormatError
from morphable.geometry import TexturedMesh
from morphable.io.atomic import atomic_write

__all__ = ["read", "write"]

_HEADER_BYTES = 80
_RECORD = np.dtype([("normal", "<f4", (3,)), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])
assert _RECORD.itemsize == 50
_NUMBER = r"(\S+)"
_FACET = re.compile(
    r"\s*facet\s+normal\s+\S+\s+\S+\s+\S+\s+outer\s+loop"
    + r"\s+vertex\s+" + r"\s+".join([_NUMBER] * 3)
    + r"\s+vertex\s+" + r"\s+".join([_NUMBER] * 3)
    + r"\s+vertex\s+" + r"\s+".join([_NUMBER] * 3)
    + r"\s+endloop\s+endfacet",
    re.IGNORECASE,
)
_SOLID = re.compile(r"\s*solid[^\n]*", re.IGNORECASE)
_END = re.compile(r"\s*endsolid\b[^\n]*\s*", re.IGNORECASE)
_EXPECTED_FACET = "expected 'facet normal ... outer loop, 3 x vertex x y z, endloop, endfacet'"


def _is_ascii(data: bytes) -> bool:
    """ASCII when the file starts with ``solid`` and its next line is a facet (or the end).

    Binary headers may start with ``solid`` too (some CAD exporters write that); they are
    told apart by what follows the first line.
    """
    if data[:5].lower() != b"solid":
        return False
    newline = data.find(b"\n", 0, 1024)
    if newline < 0:
        return False
    after = data[newline : newline + 1024].lstrip().lower()
    return after.startswith(b"facet") or after.startswith(b"endsolid")


def read(path: str | os.PathLike, *, merge: bool = True) -> TexturedMesh:
    """Read an ASCII or binary STL file.

    Parameters
    ----------
    path : path-like
        The ``.stl`` file; ASCII or binary is decided from its content.
    merge : bool, keyword-only
        Merge exactly equal vertex positions, numbered in order of first appearance
        (default). False keeps ``3 m`` vertices.

    Returns
    -------
    TexturedMesh
        ``points`` (n, 3) float64 in the file's units; ``triangles`` (m, 3) int64 in
        file order, corners in file order.

    Raises
    ------
    FormatError
        A binary file whose size is not ``84 + 50 n``, malformed ASCII (with the line),
        NaN/inf coordinates.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> stl = pathlib.Path(tempfile.mkdtemp()) / "t.stl"
    >>> _ = stl.write_text('''solid t
    ... facet normal 0 0 1 outer loop vertex 0 0 0 vertex 1 0 0 vertex 0 1 0 endloop endfacet
    ... facet normal 0 0 1 outer loop vertex 1 0 0 vertex 1 1 0 vertex 0 1 0 endloop endfacet
    ... endsolid t''')
    >>> mesh = read(stl)
    >>> mesh.n_points, mesh.triangles.tolist()
    (4, [[0, 1, 2], [1, 3, 2]])
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise FormatError(path, f"cannot read file ({error.strerror or error})") from None
    if _is_ascii(data):
        text = data.decode("latin-1")
        corners, starts = _read_ascii(path, text)
        lines = (text, starts)
    else:
        corners, lines = _read_binary(path, data), None
    finite = np.isfinite(corners).all(axis=(1, 2))
    if not finite.all():
        t = int(np.flatnonzero(~finite)[0])
        line = None if lines is None else _line_of(lines[0], _skip_space(lines[0], lines[1][t]))
        raise FormatError(path, f"triangle {t} has a NaN or inf coordinate", line=line)
    points, triangles = _merge(corners) if merge else (
        corners.reshape(-1, 3), np.arange(3 * len(corners), dtype=np.int64).reshape(-1, 3))
    return TexturedMesh(points=points, triangles=triangles)


def _read_binary(path: Path, data: bytes) -> np.ndarray:
    if len(data) < _HEADER_BYTES + 4:
        raise FormatError(path, f"truncated binary STL: {len(data)} bytes, shorter than the"
                          f" {_HEADER_BYTES + 4}-byte header")
    n = int(np.frombuffer(data, "<u4", 1, _HEADER_BYTES)[0])
    expected = _HEADER_BYTES + 4 + 50 * n
    if len(data) != expected:
        raise FormatError(path, f"binary STL header says {n} triangles (84 + 50 x {n} ="
                          f" {expected} bytes) but the file has {len(data)} bytes"
                          + (" (truncated)" if len(data) < expected else ""))
    records = np.frombuffer(data, _RECORD, n, _HEADER_BYTES + 4)
    return records["corners"].astype(np.float64)


def _line_of(text: str, offset: int) -> int:
    return text.count("\n", 0, offset) + 1


def _read_ascii(path: Path, text: str) -> tuple[np.ndarray, np.ndarray]:
    """``(m, 3, 3)`` float64 corners and the text offset where each facet starts."""
    head = _SOLID.match(text)
    pos = head.end()
    matches = list(_FACET.finditer(text, pos))
    starts = np.fromiter((m.start() for m in matches), dtype=np.int64, count=len(matches))
    ends = np.fromiter((m.end() for m in matches), dtype=np.int64, count=len(matches))
    # facets must follow one another with nothing in between
    previous = np.concatenate([[pos], ends[:-1]]) if len(matches) else np.array([], np.int64)
    gaps = np.flatnonzero(starts != previous)
    if gaps.size:
        at = int(previous[gaps[0]])
        raise FormatError(path, _EXPECTED_FACET, line=_line_of(text, _skip_space(text, at)))
    tail_at = int(ends[-1]) if len(matches) else pos
    tail = _END.match(text, tail_at)
    if tail is None or tail.end() != len(text):
        what = _EXPECTED_FACET + " or 'endsolid'"
        if tail is not None:
            what = "unexpected data after 'endsolid'"
            tail_at = tail.end()
        raise FormatError(path, what, line=_line_of(text, _skip_space(text, tail_at)))
    tokens = [value for m in matches for value in m.groups()]
    try:
        corners = np.array(tokens, dtype=str).astype(np.float64).reshape(-1, 3, 3)
    except ValueError:
        for k, token in enumerate(tokens):
            try:
                float(token)
            except ValueError:
                m = matches[k // 9]
                raise FormatError(path, f"{token[:20]!r} is not a number",
                                  line=_line_of(text, m.start(k % 9 + 1))) from None
        raise
    return corners, starts


def _skip_space(text: str, at: int) -> int:
    while at < len(text) and text[at].isspace():
        at += 1
    return at


def _merge(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge equal positions of ``(m, 3, 3)`` corners, numbered by first appearance.

    Examples
    --------
    >>> c = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 0], [0, 1, 0]]])
    >>> points, triangles = _merge(c.astype(float))
    >>> points.tolist(), triangles.tolist()
    ([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]], [[0, 1, 2], [1, 3, 2]])
    """
    flat = np.ascontiguousarray(corners.reshape(-1, 3) + 0.0)  # -0.0 + 0.0 == +0.0
    keys = flat.view(np.dtype((np.void, flat.dtype.itemsize * 3))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # unique rows by first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    points = flat[first[order]]
    return points, rank[inverse.ravel()].reshape(-1, 3).astype(np.int64)


def write(path: str | os.PathLike, mesh: TexturedMesh, *, ascii: bool = False,
          name: str = "morphable") -> None:
    """Write ``mesh`` as STL, binary (default) or ASCII, atomically.

    Facet normals are the triangles' unit normals (zero for degenerate triangles).
    Binary output rounds coordinates to float32; ASCII output writes float64 ``repr``.
    Texture, colours and vertex normals are not written (STL has none).
    """
    path = Path(path)
    corners = mesh.points[mesh.triangles]
    normals = mesh.triangle_normals
    if not ascii:
        records = np.zeros(mesh.n_triangles, dtype=_RECORD)
        records["normal"] = normals
        records["corners"] = corners
        header = f"binary STL written by morphable: {name}".encode()[:_HEADER_BYTES]
        with atomic_write(path, "wb") as handle:
            handle.write(header.ljust(_HEADER_BYTES, b" "))
            handle.write(np.uint32(mesh.n_triangles).tobytes())
            handle.write(records.tobytes())
        return
    lines = [f"solid {name}"]
    for n, (a, b, c) in zip(normals.tolist(), corners.tolist(), strict=True):
        lines.append(
            f"  facet normal {n[0]!r} {n[1]!r} {n[2]!r}\n    outer loop\n"
            f"      vertex {a[0]!r} {a[1]!r} {a[2]!r}\n"
            f"      vertex {b[0]!r} {b[1]!r} {b[2]!r}\n"
            f"      vertex {c[0]!r} {c[1]!r} {c[2]!r}\n    endloop\n  endfacet")
    lines.append(f"endsolid {name}\n")
    with atomic_write(path, "w", newline="\n") as handle:
        handle.write("\n".join(lines))
