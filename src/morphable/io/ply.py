"""Stanford PLY meshes (ASCII and binary, either byte order): strict reader, lossless writer.

Reading
    The ``vertex`` element gives ``x, y, z`` (any numeric type), optional normals
    ``nx, ny, nz``, colours ``red, green, blue`` (uchar, other integers up to 255, or
    floats in [0, 1]; ``alpha`` ignored; ``diffuse_red`` etc. accepted too) and
    per-vertex texture coordinates ``s, t`` / ``u, v`` / ``texture_u, texture_v``. The
    ``face`` element gives ``vertex_indices`` (or ``vertex_index``), a list of any integer
    type, polygons triangulated as fans (corners 0, j, j + 1), and optionally MeshLab's
    per-face ``texcoord`` list (two floats per corner), which becomes per-corner UVs so
    seams survive. ``comment TextureFile <name>`` (relative to the PLY file) is read as
    the texture. Other elements and properties, lists included, are skipped.

    Binary bodies are read with numpy structured dtypes: elements whose list properties
    all have the length of the first record (all triangles, the usual case) are one
    ``frombuffer`` view; variable-length lists fall back to a record walk followed by a
    vectorised gather.

Writing
    :func:`write` writes ``binary_little_endian`` (default) or ASCII: ``double x, y, z``,
    ``double nx, ny, nz`` when the mesh has normals, ``uchar red, green, blue`` when it
    has colours, ``double s, t`` when the UVs are per vertex, else MeshLab-style per-face
    ``texcoord`` lists (in double, so the round trip is bit-exact), and
    ``comment TextureFile <stem>.png`` plus the image when there is a texture.
"""

from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from morphable.errors import FormatError
from morphable.geometry import TexturedMesh
from morphable.io.atomic import atomic_write
from morphable.io.images import read_image, write_image

__all__ = ["read", "write"]

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_UV_NAMES = (("s", "t"), ("u", "v"), ("texture_u", "texture_v"), ("texture_s", "texture_t"))
_COLOUR_NAMES = (("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue"))
_FACE_INDEX_NAMES = ("vertex_indices", "vertex_index")
_NUMBER_BYTES = b"0123456789+-.eE \n"
_FLOAT_RE = re.compile(rb"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_LINES = "\0lines"  # key of an ASCII element's record line numbers (not a property name)
_END_HEADER = re.compile(rb"^end_header[ \t]*\r?\n", re.MULTILINE)


@dataclass(frozen=True)
class _Property:
    name: str
    dtype: str  # numpy type code without byte order ("f4")
    count_dtype: str | None = None  # list length type; None for a scalar


@dataclass(frozen=True)
class _Element:
    name: str
    count: int
    properties: tuple
    line: int  # header line of the element statement


# ---------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------
def read(path: str | os.PathLike) -> TexturedMesh:
    """Read a PLY mesh (ASCII or binary) with its texture.

    Parameters
    ----------
    path : path-like
        The ``.ply`` file.

    Returns
    -------
    TexturedMesh
        ``points`` (n, 3) float64 in the file's units (millimetres for scans) and vertex
        order, ``triangles`` (m, 3) int64, ``normals``, ``colours`` (uint8) and ``uv``
        when present (per vertex: ``triangles_uv`` is ``triangles``; per face corner:
        ``uv`` (3m, 2) and ``triangles_uv`` ``arange(3m).reshape(m, 3)``), ``texture``
        and ``texture_path`` from ``comment TextureFile``.

    Raises
    ------
    FormatError
        Bad header (line named), truncated body (fewer bytes or values than the header
        promises), malformed ASCII numbers (line named), NaN/inf, vertex index out of
        range, a face with fewer than 3 corners, a missing texture file (named), no
        vertex x/y/z or no faces.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> target = pathlib.Path(tempfile.mkdtemp()) / "quad.ply"
    >>> _ = target.write_text("ply\\nformat ascii 1.0\\nelement vertex 4\\n"
    ...     "property float x\\nproperty float y\\nproperty float z\\n"
    ...     "element face 1\\nproperty list uchar int vertex_indices\\nend_header\\n"
    ...     "0 0 0\\n1 0 0\\n1 1 0\\n0 1 0\\n4 0 1 2 3\\n")
    >>> read(target).triangles.tolist()
    [[0, 1, 2], [0, 2, 3]]
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FormatError(path, "no such file") from None
    except OSError as error:
        raise FormatError(path, f"cannot read file ({error.strerror})") from None
    endian, elements, comments, body, header_lines = _header(path, data)
    if endian is None:
        values = _read_ascii(path, data[body:], elements, header_lines)
    else:
        values = _read_binary(path, data, body, elements, endian)
    return _build(path, elements, values, comments)


def _header(path: Path, data: bytes):
    """Parse the header: (byte order or None, elements, comments, body offset, lines)."""
    if not (data.startswith(b"ply\n") or data.startswith(b"ply\r\n")):
        raise FormatError(path, "not a PLY file (no 'ply' magic line)", line=1)
    end = _END_HEADER.search(data)
    if end is None:
        raise FormatError(path, "bad header: no 'end_header' line (truncated file?)")
    try:
        text = data[: end.start()].decode("ascii")
    except UnicodeDecodeError:
        raise FormatError(path, "bad header: non-ASCII bytes before end_header") from None
    lines = text.splitlines()
    endian, fmt_seen, comments = None, False, []
    elements: list[tuple[str, int, list, int]] = []
    for line_no, line in enumerate(lines[1:], start=2):
        tokens = line.split()
        if not tokens:
            continue
        keyword = tokens[0]
        if keyword == "format":
            if len(tokens) != 3 or tokens[1] not in _FORMATS:
                raise FormatError(path, f"bad header: unknown format {line.strip()!r}",
                                  line=line_no)
            endian, fmt_seen = _FORMATS[tokens[1]], True
        elif keyword in ("comment", "obj_info"):
            comments.append(line.split(None, 1)[1] if len(tokens) > 1 else "")
        elif keyword == "element":
            if len(tokens) != 3 or not tokens[2].isdigit():
                raise FormatError(path, f"bad header: malformed element {line.strip()!r}",
                                  line=line_no)
            elements.append((tokens[1], int(tokens[2]), [], line_no))
        elif keyword == "property":
            if not elements:
                raise FormatError(path, "bad header: property before any element",
                                  line=line_no)
            if len(tokens) == 3 and tokens[1] in _TYPES:
                prop = _Property(tokens[2], _TYPES[tokens[1]])
            elif (len(tokens) == 5 and tokens[1] == "list" and tokens[2] in _TYPES
                  and tokens[3] in _TYPES and _TYPES[tokens[2]][0] in "iu"):
                prop = _Property(tokens[4], _TYPES[tokens[3]], _TYPES[tokens[2]])
            else:
                raise FormatError(path, f"bad header: malformed property {line.strip()!r}",
                                  line=line_no)
            elements[-1][2].append(prop)
        else:
            raise FormatError(path, f"bad header: unknown statement {keyword!r}", line=line_no)
    if not fmt_seen:
        raise FormatError(path, "bad header: no format line")
    return (
        endian,
        [_Element(name, count, tuple(props), line) for name, count, props, line in elements],
        comments,
        end.end(),
        len(lines) + 1,
    )


def _record_dtype(element: _Element, endian: str, counts: list[int]) -> np.dtype:
    """Structured dtype of one record, lists fixed at ``counts`` (one per list property)."""
    fields, k = [], 0
    for j, prop in enumerate(element.properties):
        if prop.count_dtype is None:
            fields.append((f"p{j}", endian + prop.dtype))
        else:
            fields.append((f"n{j}", endian + prop.count_dtype))
            fields.append((f"p{j}", endian + prop.dtype, (counts[k],)))
            k += 1
    return np.dtype(fields)


def _truncated(path: Path, element: _Element, need: int, have: int) -> FormatError:
    return FormatError(
        path, f"truncated: element '{element.name}' ({element.count} records) needs "
        f"{need} more bytes, the file has {max(have, 0)}"
    )


def _read_binary(path: Path, data: bytes, offset: int, elements, endian: str) -> dict:
    """Element name → {property name: array (scalars) or (values, counts) (lists)}."""
    buf = np.frombuffer(data, dtype=np.uint8)
    out = {}
    for element in elements:
        props = element.properties
        n = element.count
        list_props = [j for j, p in enumerate(props) if p.count_dtype is not None]
        result = {}
        if not list_props or n == 0:
            dtype = _record_dtype(element, endian, [0] * len(list_props))
            need = dtype.itemsize * n
            if offset + need > len(data):
                raise _truncated(path, element, need, len(data) - offset)
            records = np.frombuffer(data, dtype=dtype, count=n, offset=offset)
            for j, prop in enumerate(props):
                if prop.count_dtype is None:
                    result[prop.name] = records[f"p{j}"]
                else:
                    result[prop.name] = (np.zeros(0, prop.dtype), np.zeros(0, np.int64))
            offset += need
        else:
            # fast path: every list as long as in the first record
            counts, pos = [], offset
            for prop in props:
                size = np.dtype(prop.dtype).itemsize
                if prop.count_dtype is None:
                    pos += size
                    continue
                csize = np.dtype(prop.count_dtype).itemsize
                if pos + csize > len(data):
                    raise _truncated(path, element, pos + csize - offset, len(data) - offset)
                count = int(np.frombuffer(data, endian + prop.count_dtype, 1, pos)[0])
                counts.append(max(count, 0))
                pos += csize + max(count, 0) * size
            dtype = _record_dtype(element, endian, counts)
            need = dtype.itemsize * n
            records = None
            if offset + need <= len(data):
                records = np.frombuffer(data, dtype=dtype, count=n, offset=offset)
                if not all((records[f"n{j}"] == c).all()
                           for j, c in zip(list_props, counts, strict=True)):
                    records = None
            if records is not None:
                for j, prop in enumerate(props):
                    if prop.count_dtype is None:
                        result[prop.name] = records[f"p{j}"]
                    else:
                        c = records[f"p{j}"].shape[1] if records[f"p{j}"].ndim == 2 else 1
                        result[prop.name] = (records[f"p{j}"].reshape(-1),
                                             np.full(n, c, dtype=np.int64))
                offset += need
            else:
                result, offset = _walk_binary(path, data, buf, offset, element, endian)
        out[element.name] = result
    return out


def _walk_binary(path, data, buf, offset, element, endian):
    """Variable-length lists: find each record's fields, then gather them vectorised."""
    props = element.properties
    scalar_pos = {j: [] for j, p in enumerate(props) if p.count_dtype is None}
    list_pos = {j: [] for j, p in enumerate(props) if p.count_dtype is not None}
    list_cnt = {j: [] for j in list_pos}
    layout = []
    for j, prop in enumerate(props):
        size = np.dtype(prop.dtype).itemsize
        if prop.count_dtype is None:
            layout.append((j, size, None, 0, False))
        else:
            cdt = np.dtype(prop.count_dtype)
            layout.append((j, size, "little" if endian == "<" else "big", cdt.itemsize,
                           cdt.kind == "i"))
    pos, end = offset, len(data)
    for _ in range(element.count):
        for j, size, order, csize, signed in layout:
            if order is None:
                scalar_pos[j].append(pos)
                pos += size
            else:
                if pos + csize > end:
                    raise _truncated(path, element, pos + csize - offset, end - offset)
                count = int.from_bytes(data[pos : pos + csize], order, signed=signed)
                if count < 0:
                    raise FormatError(path, f"negative list length in element '{element.name}'")
                list_pos[j].append(pos + csize)
                list_cnt[j].append(count)
                pos += csize + count * size
    if pos > end:
        raise _truncated(path, element, pos - offset, end - offset)
    result = {}
    for j, prop in enumerate(props):
        dtype = np.dtype(endian + prop.dtype)
        size = dtype.itemsize
        if prop.count_dtype is None:
            starts = np.asarray(scalar_pos[j], dtype=np.int64)
            counts = None
        else:
            counts = np.asarray(list_cnt[j], dtype=np.int64)
            first = np.asarray(list_pos[j], dtype=np.int64)
            within = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
            starts = np.repeat(first, counts) + within * size
        raw = buf[starts[:, None] + np.arange(size)].reshape(-1)
        values = raw.view(dtype)
        result[prop.name] = values if counts is None else (values, counts)
    return result, pos


def _bulk_floats(block: bytes) -> np.ndarray | None:
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            return np.fromstring(block, dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            return None


def _read_ascii(path: Path, body: bytes, elements, header_lines: int) -> dict:
    """ASCII body: one record per line; returns the same layout as :func:`_read_binary`."""
    lines = body.translate(bytes.maketrans(b"\t\r", b"  ")).split(b"\n")
    # records are the non-blank lines, in order
    nonblank = [k for k, line in enumerate(lines) if line.strip()]
    out, cursor = {}, 0
    for element in elements:
        n = element.count
        if cursor + n > len(nonblank):
            raise FormatError(path, f"truncated: element '{element.name}' needs {n} lines, "
                              f"{len(nonblank) - cursor} left")
        rows = nonblank[cursor : cursor + n]
        cursor += n
        out[element.name] = _ascii_element(path, lines, rows, element, header_lines)
        out[element.name][_LINES] = header_lines + 1 + np.asarray(rows, dtype=np.int64)
    return out


def _ascii_element(path, lines, rows, element, header_lines):
    props = element.properties
    n = len(rows)
    block = b"\n".join(lines[k] for k in rows) + b"\n"
    values = None
    if n and not block.translate(None, _NUMBER_BYTES):
        values = _bulk_floats(block.replace(b"\n", b" nan "))
    if values is not None and len(values) > 1:
        ends = np.flatnonzero(np.isnan(values))
        if len(ends) == n and len(values) == n * (ends[0] + 1):
            table = values.reshape(n, ends[0] + 1)[:, :-1]
            result, col = {}, 0
            for prop in props:
                if col >= table.shape[1]:
                    break
                if prop.count_dtype is None:
                    result[prop.name] = table[:, col]
                    col += 1
                    continue
                counts = table[:, col]
                c = int(counts[0])
                if not (counts == c).all() or c < 0 or col + 1 + c > table.shape[1]:
                    break
                result[prop.name] = (table[:, col + 1 : col + 1 + c].reshape(-1),
                                     np.full(n, c, dtype=np.int64))
                col += 1 + c
            else:
                if col == table.shape[1] and np.isfinite(table).all():
                    return result
    # irregular rows, or an error to locate: one line at a time
    scalars = {p.name: np.empty(n) for p in props if p.count_dtype is None}
    lists = {p.name: ([], []) for p in props if p.count_dtype is not None}
    for r, k in enumerate(rows):
        line_no = header_lines + 1 + k
        tokens = lines[k].split()
        t = 0

        def number(token, line_no=line_no):
            if token.lower().lstrip(b"+-") in (b"nan", b"inf", b"infinity"):
                raise FormatError(path, f"NaN/inf value in element '{element.name}'",
                                  line=line_no)
            if _FLOAT_RE.fullmatch(token) is None:
                raise FormatError(path, f"malformed number {token.decode('utf-8', 'replace')!r}"
                                  f" in element '{element.name}'", line=line_no)
            value = float(token)
            if not np.isfinite(value):
                raise FormatError(path, "value overflows to inf", line=line_no)
            return value

        for prop in props:
            if t >= len(tokens):
                raise FormatError(path, f"element '{element.name}' record has too few values "
                                  f"(truncated?)", line=line_no)
            if prop.count_dtype is None:
                scalars[prop.name][r] = number(tokens[t])
                t += 1
            else:
                count = number(tokens[t])
                if count != int(count) or count < 0:
                    raise FormatError(path, f"bad list length {tokens[t].decode()!r}",
                                      line=line_no)
                count = int(count)
                if t + 1 + count > len(tokens):
                    raise FormatError(path, f"element '{element.name}' list has fewer values "
                                      f"than its length {count} (truncated?)", line=line_no)
                lists[prop.name][0].extend(number(x) for x in tokens[t + 1 : t + 1 + count])
                lists[prop.name][1].append(count)
                t += 1 + count
        if t != len(tokens):
            raise FormatError(path, f"element '{element.name}' record has {len(tokens) - t} "
                              "values more than its properties", line=line_no)
    result = dict(scalars)
    for name, (flat, counts) in lists.items():
        result[name] = (np.asarray(flat, dtype=np.float64), np.asarray(counts, dtype=np.int64))
    return result


def _first(mapping: dict, options) -> tuple | None:
    for names in options:
        if all(name in mapping for name in names):
            return names
    return None


def _finite(path: Path, array: np.ndarray, what: str, lines=None) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if not np.isfinite(array).all():
        row = int(np.flatnonzero(~np.isfinite(array).reshape(len(array), -1).all(axis=1))[0])
        line = None if lines is None else int(lines[row])
        raise FormatError(path, f"{what} holds NaN or inf (first at vertex {row})", line=line)
    return array


def _integral(path: Path, values: np.ndarray, what: str) -> np.ndarray:
    if values.dtype.kind == "f":
        if not (np.isfinite(values) & (values == np.floor(values))).all():
            raise FormatError(path, f"{what} are not all integers")
    return values.astype(np.int64)


def _build(path: Path, elements, values: dict, comments: list[str]) -> TexturedMesh:
    vertex = values.get("vertex")
    if vertex is None or not all(k in vertex for k in "xyz"):
        raise FormatError(path, "no vertex element with x, y, z properties")
    for name in ("x", "y", "z"):
        if isinstance(vertex[name], tuple):
            raise FormatError(path, f"vertex property {name} is a list")
    points = _finite(path, np.stack([vertex[k] for k in "xyz"], axis=1), "vertex x, y, z",
                     vertex.get(_LINES))
    n = len(points)
    normals = None
    if all(k in vertex for k in ("nx", "ny", "nz")):
        normals = _finite(path, np.stack([vertex[k] for k in ("nx", "ny", "nz")], axis=1),
                          "normals")
    colours = None
    names = _first(vertex, _COLOUR_NAMES)
    if names is not None:
        rgb = np.stack([np.asarray(vertex[k], dtype=np.float64) for k in names], axis=1)
        header_types = {p.name: p.dtype for e in elements if e.name == "vertex"
                        for p in e.properties}
        if any(header_types[k][0] == "f" for k in names):
            if not np.isfinite(rgb).all() or rgb.min(initial=0) < 0 or rgb.max(initial=0) > 1:
                raise FormatError(path, "float vertex colours outside [0, 1]")
            colours = np.rint(rgb * 255.0).astype(np.uint8)
        else:
            if rgb.min(initial=0) < 0 or rgb.max(initial=0) > 255 or (rgb != np.floor(rgb)).any():
                raise FormatError(path, "integer vertex colours outside 0..255")
            colours = rgb.astype(np.uint8)
    uv = triangles_uv = None
    names = _first(vertex, _UV_NAMES)
    if names is not None:
        uv = _finite(path, np.stack([vertex[k] for k in names], axis=1), "texture coordinates")

    face = values.get("face")
    key = None if face is None else next((k for k in _FACE_INDEX_NAMES if k in face), None)
    if key is None or not isinstance(face[key], tuple):
        raise FormatError(path, "no faces (no face element with a vertex_indices list)")
    flat, counts = face[key]
    if len(counts) == 0:
        raise FormatError(path, "no faces (empty mesh or point cloud)")
    flat = _integral(path, flat, "face vertex indices")
    if (counts < 3).any():
        bad = int(np.flatnonzero(counts < 3)[0])
        raise FormatError(path, f"face {bad} has {counts[bad]} corners (needs at least 3)")
    if flat.size and (flat.min() < 0 or flat.max() >= n):
        bad = int(flat.min() if flat.min() < 0 else flat.max())
        face_no = int(np.searchsorted(np.cumsum(counts), np.flatnonzero(flat == bad)[0],
                                      side="right"))
        lines = face.get(_LINES)
        raise FormatError(path, f"face {face_no}: vertex index {bad} out of range "
                          f"({n} vertices)", line=None if lines is None else int(lines[face_no]))
    fan = _fan(counts)
    triangles = flat[fan]
    if "texcoord" in face and isinstance(face["texcoord"], tuple):
        tc, tc_counts = face["texcoord"]
        if not np.array_equal(tc_counts, 2 * counts):
            bad = int(np.flatnonzero(tc_counts != 2 * counts)[0])
            raise FormatError(path, f"face {bad}: texcoord list has {tc_counts[bad]} values "
                              f"for {counts[bad]} corners (needs 2 per corner)")
        uv = _finite(path, np.asarray(tc, dtype=np.float64).reshape(-1, 2),
                     "face texcoord")
        triangles_uv = fan
    texture = texture_path = None
    for comment in comments:
        parts = comment.split(None, 1)
        if len(parts) == 2 and parts[0].lower() == "texturefile":
            name = parts[1].strip()
            texture_path = path.parent / name
            if not texture_path.is_file():
                raise FormatError(path, f"texture file {name!r} not found ({texture_path})")
            texture = read_image(texture_path)
            break
    try:
        return TexturedMesh(points=points, triangles=triangles, uv=uv, triangles_uv=triangles_uv,
                            texture=texture, colours=colours, normals=normals,
                            texture_path=texture_path)
    except ValueError as error:
        raise FormatError(path, str(error)) from None


def _fan(counts: np.ndarray) -> np.ndarray:
    """(t, 3) corner indices of the fan triangulation of faces with ``counts`` corners."""
    counts = np.asarray(counts, dtype=np.int64)
    if (counts == 3).all():
        return np.arange(3 * len(counts), dtype=np.int64).reshape(-1, 3)
    first = np.cumsum(counts) - counts
    n_tri = counts - 2
    face = np.repeat(np.arange(len(counts)), n_tri)
    j = np.arange(int(n_tri.sum())) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
    base = first[face]
    return np.stack([base, base + j + 1, base + j + 2], axis=1)


# ---------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------
def write(path: str | os.PathLike, mesh: TexturedMesh, *, binary: bool = True) -> None:
    """Write ``mesh`` as PLY (and its texture as ``<stem>.png`` beside it).

    Parameters
    ----------
    path : path-like
        The ``.ply`` file to write (atomically).
    mesh : TexturedMesh
    binary : bool
        ``binary_little_endian`` (default; bit-exact) or ASCII (shortest round-trip
        float text, also exact).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> target = pathlib.Path(tempfile.mkdtemp()) / "tri.ply"
    >>> mesh = TexturedMesh(points=[[0, 0, 0], [1, 0, 0], [0, 0.1, 0]], triangles=[[0, 1, 2]])
    >>> write(target, mesh, binary=False)
    >>> print(target.read_text().split("end_header\\n")[1], end="")
    0.0 0.0 0.0
    1.0 0.0 0.0
    0.0 0.1 0.0
    3 0 1 2
    """
    path = Path(path)
    n, m = mesh.n_points, mesh.n_triangles
    vertex_fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    vertex_columns = [mesh.points[:, 0], mesh.points[:, 1], mesh.points[:, 2]]
    if mesh.normals is not None:
        vertex_fields += [("nx", "<f8"), ("ny", "<f8"), ("nz", "<f8")]
        vertex_columns += [mesh.normals[:, k] for k in range(3)]
    if mesh.colours is not None:
        vertex_fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        vertex_columns += [mesh.colours[:, k] for k in range(3)]
    per_vertex_uv = None
    if mesh.uv is not None:
        per_vertex_uv = mesh.per_vertex_uv()
        if per_vertex_uv is not None and np.isnan(per_vertex_uv).any():
            per_vertex_uv = None  # unused vertices have no coordinate: write per face
        if per_vertex_uv is not None:
            vertex_fields += [("s", "<f8"), ("t", "<f8")]
            vertex_columns += [per_vertex_uv[:, 0], per_vertex_uv[:, 1]]
    per_face_uv = mesh.uv is not None and per_vertex_uv is None
    header = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
              "comment written by morphable"]
    image_name = f"{path.stem}.png"
    if mesh.texture is not None:
        header.append(f"comment TextureFile {image_name}")
    names = {"<f8": "double", "u1": "uchar"}
    header.append(f"element vertex {n}")
    header += [f"property {names[t]} {name}" for name, t in vertex_fields]
    header += [f"element face {m}", "property list uchar int vertex_indices"]
    if per_face_uv:
        header.append("property list uchar double texcoord")
    header.append("end_header")
    if mesh.triangles.size and mesh.triangles.max() > np.iinfo(np.int32).max:
        raise ValueError("too many vertices for int32 PLY indices")

    if mesh.texture is not None:
        write_image(path.with_name(image_name), mesh.texture)
    with atomic_write(path, "wb") as handle:
        handle.write(("\n".join(header) + "\n").encode("ascii"))
        if binary:
            vertices = np.empty(n, dtype=vertex_fields)
            for (name, _), column in zip(vertex_fields, vertex_columns, strict=True):
                vertices[name] = column
            handle.write(vertices.tobytes())
            face_fields = [("n", "u1"), ("v", "<i4", (3,))]
            if per_face_uv:
                face_fields += [("nt", "u1"), ("t", "<f8", (6,))]
            faces = np.empty(m, dtype=face_fields)
            faces["n"] = 3
            faces["v"] = mesh.triangles
            if per_face_uv:
                faces["nt"] = 6
                faces["t"] = mesh.corner_uv.reshape(m, 6)
            handle.write(faces.tobytes())
        else:
            template = " ".join("%d" if t == "u1" else "%r" for _, t in vertex_fields) + "\n"
            handle.write(_rows(template, vertex_columns).encode("ascii"))
            columns = [np.full(m, 3)] + [mesh.triangles[:, k] for k in range(3)]
            template = "%d %d %d %d"
            if per_face_uv:
                corner = mesh.corner_uv.reshape(m, 6)
                columns += [np.full(m, 6.0)] + [corner[:, k] for k in range(6)]
                template += " %d" + " %r" * 6
            handle.write(_rows(template + "\n", columns).encode("ascii"))


def _rows(template: str, columns: list[np.ndarray]) -> str:
    """Format rows with one %-template call (``%r``: shortest exact float text)."""
    if not len(columns[0]):
        return ""
    cells = [np.asarray(c).tolist() for c in columns]
    flat = [value for row in zip(*cells, strict=True) for value in row]
    return (template * len(columns[0])) % tuple(flat)
