"""Geomview Object File Format (``.off``): ``OFF``, ``COFF``, ``NOFF``, ``STOFF`` variants.

Layout (``#`` starts a comment; blank lines are ignored)::

    [ST][C][N]OFF          header keyword (counts may follow on the same line)
    n_vertices n_faces n_edges
    x y z [nx ny nz] [r g b [a]] [s t]      one line per vertex
    k i_1 ... i_k [face colour]             one line per face

Reading
    Vertex order is kept. Faces with more than three corners are fan-triangulated
    ``(i_1, i_2, i_3), (i_1, i_3, i_4), ...``; faces with fewer than three corners
    describe no surface and are dropped. Per-vertex colours (``C``) become ``colours``:
    integer tokens are 0-255, tokens with a decimal point or exponent are 0-1 (the
    Geomview rule); alpha is dropped. Per-vertex normals (``N``) become ``normals``,
    ``ST`` texture coordinates become per-vertex ``uv`` (OFF has no texture image). Face
    colours are ignored. The 4D (``4OFF``) and n-dimensional (``nOFF``) variants are
    rejected. The format is read line by line: every vertex and face is on its own line.

Writing
    ``OFF``, with ``C`` (integer RGBA, alpha 255) when the mesh has colours and ``N``
    when it has file normals. Floats use Python's shortest round-trip ``repr``, so
    points and normals read back bit for bit.
"""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path

import numpy as np

from morphable.errors import FormatError
from morphable.geometry import TexturedMesh
from morphable.io.atomic import atomic_write

__all__ = ["read", "write"]

_HEADER = re.compile(r"(ST)?(C)?(N)?(4)?(n)?OFF")


def _content_lines(path: Path) -> list[tuple[int, str]]:
    """Non-empty lines without comments, as ``(1-based line number, text)``."""
    try:
        data = path.read_bytes()
    except OSError as error:
        raise FormatError(path, f"cannot read file ({error.strerror or error})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        if b"\0" in data[:1024]:
            raise FormatError(path, "binary data: not an ASCII OFF file") from None
        text = data.decode("latin-1")
    lines = text.split("\n")
    if "#" in text:
        lines = [line.split("#", 1)[0] for line in lines]
    return [(k + 1, line) for k, line in enumerate(lines) if line.strip()]


def _floats(path: Path, rows: list[tuple[int, str]], split: list[list[str]], width: int,
            what: str) -> np.ndarray:
    """Parse rows of ``width`` number tokens in one call; else name the first bad line."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", DeprecationWarning)
            values = np.fromstring(" ".join(line for _, line in rows), dtype=np.float64, sep=" ")
        return values.reshape(len(rows), width)
    except (ValueError, DeprecationWarning):
        for (number, _), tokens in zip(rows, split, strict=True):
            for token in tokens:
                try:
                    float(token)
                except ValueError:
                    raise FormatError(path, f"{what}: {token[:20]!r} is not a number",
                                      line=number) from None
        raise FormatError(path, f"malformed {what} data") from None


def read(path: str | os.PathLike) -> TexturedMesh:
    """Read an OFF file as a :class:`TexturedMesh` (no texture image).

    Returns
    -------
    TexturedMesh
        ``points`` (n, 3) float64 in file order; ``triangles`` (m, 3) int64; ``colours``
        (n, 3) uint8 for ``COFF``; ``normals`` (n, 3) float64 for ``NOFF``; per-vertex
        ``uv`` (n, 2) float64 for ``STOFF``.

    Raises
    ------
    FormatError
        With the line number: bad header, counts not matching the data, a truncated
        file, malformed numbers, NaN/inf, vertex indices out of range.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> off = pathlib.Path(tempfile.mkdtemp()) / "quad.off"
    >>> _ = off.write_text("OFF\\n4 1 0\\n0 0 0\\n1 0 0\\n1 1 0\\n0 1 0\\n4 0 1 2 3\\n")
    >>> read(off).triangles.tolist()
    [[0, 1, 2], [0, 2, 3]]
    """
    path = Path(path)
    lines = _content_lines(path)
    if not lines:
        raise FormatError(path, "empty file: expected an OFF header")
    header_line, header = lines[0]
    tokens = header.split()
    match = _HEADER.fullmatch(tokens[0])
    if match is None:
        raise FormatError(path, f"not an OFF file: header is {tokens[0][:20]!r}, expected"
                          " OFF, COFF, NOFF, ...", line=header_line)
    st, colour, normal, four, ndim = (g is not None for g in match.groups())
    if four or ndim:
        raise FormatError(path, f"{tokens[0]} (4D or n-dimensional OFF) is not supported",
                          line=header_line)
    rest = lines[1:]
    count_tokens = tokens[1:]
    count_line = header_line
    if not count_tokens:
        if not rest:
            raise FormatError(path, "truncated: no vertex/face counts after the header",
                              line=header_line)
        count_line, counts_text = rest[0]
        count_tokens = counts_text.split()
        rest = rest[1:]
    try:
        counts = [int(t) for t in count_tokens]
    except ValueError:
        raise FormatError(path, f"expected 'n_vertices n_faces n_edges', got"
                          f" {' '.join(count_tokens)[:40]!r}", line=count_line) from None
    if len(counts) not in (2, 3) or min(counts) < 0:
        raise FormatError(path, "expected 'n_vertices n_faces n_edges' (non-negative)",
                          line=count_line)
    n_vertices, n_faces = counts[:2]
    if len(rest) < n_vertices + n_faces:
        found_v = min(len(rest), n_vertices)
        found_f = max(len(rest) - n_vertices, 0)
        last = rest[-1][0] if rest else count_line
        raise FormatError(
            path, f"truncated: header says {n_vertices} vertices and {n_faces} faces, found"
            f" {found_v} vertex and {found_f} face lines", line=last)
    if len(rest) > n_vertices + n_faces:
        extra_line = rest[n_vertices + n_faces][0]
        raise FormatError(path, f"more lines than the header's {n_vertices} vertices and"
                          f" {n_faces} faces", line=extra_line)
    vertex_rows, face_rows = rest[:n_vertices], rest[n_vertices:]

    points, colours, normals, uv = _vertices(path, vertex_rows, colour=colour, normal=normal,
                                             st=st)
    triangles = _faces(path, face_rows, n_vertices)
    try:
        return TexturedMesh(points=points, triangles=triangles, uv=uv, colours=colours,
                            normals=normals)
    except ValueError as error:
        raise FormatError(path, str(error)) from None


def _vertices(path: Path, rows, *, colour: bool, normal: bool, st: bool):
    base = 3 + 3 * normal + 2 * st
    allowed = (base + 3, base + 4) if colour else (base,)
    split = [line.split() for _, line in rows]
    lengths = np.fromiter(map(len, split), dtype=np.int64, count=len(split))
    bad = ~np.isin(lengths, allowed)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        want = " or ".join(map(str, allowed))
        raise FormatError(path, f"vertex line has {lengths[k]} numbers, expected {want}",
                          line=rows[k][0])
    if colour and len(set(lengths.tolist())) > 1:
        k = int(np.flatnonzero(lengths != lengths[0])[0])
        raise FormatError(path, "vertex colours switch between RGB and RGBA", line=rows[k][0])
    width = int(lengths[0]) if len(rows) else base
    values = _floats(path, rows, split, width, "vertex") if rows else np.empty((0, width))
    finite = np.isfinite(values).all(axis=1)
    if not finite.all():
        k = int(np.flatnonzero(~finite)[0])
        raise FormatError(path, "vertex holds NaN or inf", line=rows[k][0])
    points = values[:, :3]
    column = 3
    normals = colours = uv = None
    if normal:
        normals = values[:, 3:6]
        column = 6
    if colour:
        n_channels = width - base
        rgb = values[:, column : column + 3]
        floats = any(
            "." in token or "e" in token or "E" in token
            for tokens in split
            for token in tokens[column : column + n_channels]
        )
        scaled = rgb * 255.0 if floats else rgb
        if (scaled < 0).any() or (scaled > 255).any():
            k = int(np.flatnonzero(((scaled < 0) | (scaled > 255)).any(axis=1))[0])
            scale = "0-1" if floats else "0-255"
            raise FormatError(path, f"vertex colour outside {scale}", line=rows[k][0])
        colours = np.round(scaled).astype(np.uint8)
        column += n_channels
    if st:
        uv = values[:, column : column + 2]
    return points, colours, normals, uv


def _faces(path: Path, rows, n_vertices: int) -> np.ndarray:
    split = [line.split() for _, line in rows]
    if not split:
        return np.empty((0, 3), dtype=np.int64)
    # fast path: all triangles, no face colours
    if all(len(t) == 4 and t[0] == "3" for t in split):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", DeprecationWarning)
                flat = np.fromstring(" ".join(line for _, line in rows), dtype=np.int64, sep=" ")
            corners = flat.reshape(-1, 4)[:, 1:]
        except (ValueError, DeprecationWarning):
            corners = None  # the general path below names the bad line
        if corners is not None:
            _check_range(path, rows, corners, n_vertices)
            return corners
    flat, counts, owners = [], [], []
    for (number, _), tokens in zip(rows, split, strict=True):
        try:
            k = int(tokens[0])
            if k < 0:
                raise ValueError
            corners = [int(t) for t in tokens[1 : 1 + k]]
        except ValueError:
            raise FormatError(path, f"malformed face {' '.join(tokens)[:40]!r}: expected"
                              " 'k i_1 ... i_k'", line=number) from None
        if len(corners) < k:
            raise FormatError(path, f"face says {k} corners but has {len(tokens) - 1}"
                              " numbers", line=number)
        flat.extend(corners)
        counts.append(k)
        owners.append(number)
    flat = np.asarray(flat, dtype=np.int64)
    counts = np.asarray(counts, dtype=np.int64)
    bad = (flat < 0) | (flat >= n_vertices)
    if bad.any():
        face = int(np.searchsorted(np.cumsum(counts), int(np.flatnonzero(bad)[0]), side="right"))
        value = int(flat[np.flatnonzero(bad)[0]])
        raise FormatError(path, f"vertex index {value} out of range ({n_vertices} vertices)",
                          line=owners[face])
    return _fan(flat, counts)


def _check_range(path, rows, corners, n_vertices):
    bad = ((corners < 0) | (corners >= n_vertices)).any(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        value = int(corners[k][(corners[k] < 0) | (corners[k] >= n_vertices)][0])
        raise FormatError(path, f"vertex index {value} out of range ({n_vertices} vertices)",
                          line=rows[k][0])


def _fan(flat: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Fan triangles of polygons given as concatenated corners and corner counts.

    Examples
    --------
    >>> _fan(np.array([0, 1, 2, 3, 7, 8, 4, 5, 6]), np.array([4, 2, 3])).tolist()
    [[0, 1, 2], [0, 2, 3], [4, 5, 6]]
    """
    starts = np.cumsum(counts) - counts
    n_tris = np.maximum(counts - 2, 0)
    first = np.repeat(starts, n_tris)
    j = np.arange(int(n_tris.sum())) - np.repeat(np.cumsum(n_tris) - n_tris, n_tris) + 1
    return np.stack([flat[first], flat[first + j], flat[first + j + 1]], axis=1)


def write(path: str | os.PathLike, mesh: TexturedMesh) -> None:
    """Write ``mesh`` as OFF (``COFF`` with colours, ``NOFF`` with normals), atomically.

    Texture coordinates and images are not written (OFF has no texture image).
    """
    path = Path(path)
    prefix = ("C" if mesh.colours is not None else "") + ("N" if mesh.normals is not None else "")
    columns = [mesh.points]
    if mesh.normals is not None:
        columns.append(mesh.normals)
    float_rows = np.concatenate(columns, axis=1).tolist()
    if mesh.colours is not None:
        colour_rows = mesh.colours.tolist()
        vertex_lines = [
            " ".join(map(repr, row)) + f" {r} {g} {b} 255"
            for row, (r, g, b) in zip(float_rows, colour_rows, strict=True)
        ]
    else:
        vertex_lines = [" ".join(map(repr, row)) for row in float_rows]
    face_lines = [f"3 {a} {b} {c}" for a, b, c in mesh.triangles.tolist()]
    with atomic_write(path, "w", newline="\n") as handle:
        handle.write(f"{prefix}OFF\n# written by morphable\n")
        handle.write(f"{mesh.n_points} {mesh.n_triangles} 0\n")
        if vertex_lines:
            handle.write("\n".join(vertex_lines) + "\n")
        if face_lines:
            handle.write("\n".join(face_lines) + "\n")
