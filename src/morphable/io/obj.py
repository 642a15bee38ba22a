"""Wavefront OBJ (+ MTL) meshes: a strict, fast reader and a lossless writer.

Reading
    ``v`` (optionally ``v x y z r g b`` vertex colours in [0, 1], or ``v x y z w`` with
    the weight ignored), ``vt`` (``u [v [w]]``; a missing v is 0, w is ignored), ``vn``,
    and ``f`` with every index form (``v``, ``v/vt``, ``v//vn``, ``v/vt/vn``), positive
    or negative (relative) 1-based indices. Polygons are triangulated as fans in corner
    order (corners 0, j, j + 1). Comments (``#`` to end of line), backslash line
    continuations, ``mtllib`` (relative to the OBJ file), ``usemtl`` and the material's
    ``map_Kd`` (relative to the MTL file, ``-bm 1``-style options tolerated) are
    understood; ``o``, ``g``, ``s``, ``l``, ``p``, ``vp`` and other grouping/display
    statements are ignored. Vertices are never reordered, merged or deduplicated.

    Texture coordinates stay per triangle corner (``uv`` is the ``vt`` array and
    ``triangles_uv`` the faces' vt indices), so UV seams survive. File normals are kept as
    per-vertex ``normals`` only when every corner of each vertex names the same normal
    (value-wise) and every vertex has one; otherwise they are dropped and
    :attr:`TexturedMesh.vertex_normals` recomputes them from the geometry.

    A mesh carries one texture: when the faces use several materials whose ``map_Kd``
    name different image files, :func:`read` raises :class:`FormatError` rather than
    texture some faces with the wrong image.

    The common file (all lines regular, one index form) is parsed in bulk with vectorised
    numpy byte operations; anything irregular, and every error, goes through a per-line
    parser that reports the line number.

Writing
    :func:`write` writes ``v`` (with colours), ``vt``, ``vn`` and ``f v/vt/vn`` with
    shortest round-trip float formatting (``repr``), so reading the file back gives
    bit-identical arrays; with a texture it also writes ``<stem>.mtl`` and the image.
"""

from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from morphable.errors import FormatError
from morphable.geometry import TexturedMesh
from morphable.geometry.ops import per_vertex_values
from morphable.io.atomic import atomic_write
from morphable.io.images import read_image, write_image

__all__ = ["read", "write"]

#: statements that carry no geometry we keep (grouping, smoothing, display, free-form)
_IGNORED = frozenset(
    b"o g s mg l p vp usemap maplib lod bevel c_interp d_interp shadow_obj trace_obj "
    b"cstype deg bmat step curv curv2 surf parm trim hole scrv sp end con ctech stech "
    b"call csh".split()
)
#: map_Kd options and how many arguments each takes (``None``: 1 to 3 numbers)
_MAP_OPTIONS = {
    "-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1,
    "-imfchan": 1, "-texres": 1, "-mm": 2, "-o": None, "-s": None, "-t": None, "-type": 1,
}
_FLOAT_RE = re.compile(rb"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_INT_RE = re.compile(rb"[+-]?\d+")
_NONFINITE = frozenset((b"nan", b"+nan", b"-nan", b"inf", b"+inf", b"-inf", b"infinity",
                        b"+infinity", b"-infinity"))
#: tab, CR, VT, FF → space (byte length is kept, so byte offsets still map to lines)
_WHITESPACE = bytes.maketrans(b"\t\r\x0b\x0c", b"    ")
_NUMBER_BYTES = b"0123456789+-.eE \n"
_INDEX_BYTES = b"0123456789+-/ \n"
#: stand-in for "/" in bulk face parsing; indices are integers, so it cannot collide
_SLASH = 0.5
_SPACE, _NEWLINE = 32, 10


@dataclass
class _Parsed:
    """What an OBJ file holds, in 0-based indices, before materials are resolved."""

    v: np.ndarray
    colours: np.ndarray | None
    vt: np.ndarray | None
    vn: np.ndarray | None
    tri: np.ndarray
    tri_vt: np.ndarray | None
    tri_vn: np.ndarray | None
    mtllibs: list = field(default_factory=list)  # [(name bytes, line)]
    used_materials: list = field(default_factory=list)  # [(name, line)] with faces after


# ---------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------
def read(path: str | os.PathLike) -> TexturedMesh:
    """Read an OBJ file (and its MTL and texture) as a :class:`TexturedMesh`.

    Parameters
    ----------
    path : path-like
        The ``.obj`` file.

    Returns
    -------
    TexturedMesh
        ``points`` (n, 3) float64 in the file's units and frame (millimetres for scans),
        ``triangles`` (m, 3) int64 in file order, ``uv`` (k, 2) float64 = the ``vt``
        rows and ``triangles_uv`` (m, 3) int64 = the faces' vt indices when the faces
        have them, ``texture`` (h, w, 3) uint8 and ``texture_path`` when a used material
        has ``map_Kd``, ``colours`` (n, 3) uint8 from ``v x y z r g b``, ``normals``
        (n, 3) when consistent per vertex (see the module docstring).

    Raises
    ------
    FormatError
        Names the file and, for text errors, the line: malformed or truncated numbers,
        NaN/inf, index 0 or out of range, a face with fewer than 3 corners, faces that
        mix having and lacking texture coordinates, a missing MTL or texture file
        (named), several textures, or no faces at all.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> obj = pathlib.Path(tempfile.mkdtemp()) / "quad.obj"
    >>> _ = obj.write_text("v 0 0 0\\nv 1 0 0\\nv 1 1 0\\nv 0 1 0\\nf 1 2 3 4\\n")
    >>> mesh = read(obj)
    >>> mesh.triangles.tolist()
    [[0, 1, 2], [0, 2, 3]]
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FormatError(path, "no such file") from None
    except OSError as error:
        raise FormatError(path, f"cannot read file ({error.strerror})") from None
    parsed = _parse_fast(data)
    if parsed is None:
        parsed = _parse_slow(path, data)
    return _build(path, parsed)


def _line_of(data: bytes, offset: int) -> int:
    """1-based line number of byte ``offset`` in the original file."""
    return data.count(b"\n", 0, offset) + 1


def _bulk_floats(block: bytes) -> np.ndarray | None:
    """Parse whitespace-separated numbers; None unless the whole text parses."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            return np.fromstring(block, dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            return None


def _block(data: bytes, buf: np.ndarray, line_mask: np.ndarray, starts: np.ndarray,
           lengths: np.ndarray) -> bytes:
    """The bytes of the lines in ``line_mask`` (newlines included), preceded by "\\n"."""
    idx = np.flatnonzero(line_mask)
    if len(idx) == 0:
        return b"\n"
    if idx[-1] - idx[0] + 1 == len(idx):  # contiguous: a slice, no copy of the rest
        return b"\n" + data[starts[idx[0]] : starts[idx[-1]] + lengths[idx[-1]]]
    return b"\n" + buf[np.repeat(line_mask, lengths)].tobytes()


def _regular_rows(block: bytes, prefix: bytes, n_lines: int, widths: tuple) -> np.ndarray | None:
    """Numbers of ``n_lines`` lines that each hold the same count (one of ``widths``)."""
    if n_lines == 0:
        return np.zeros((0, widths[0]))
    rows = _uniform_rows(block, prefix, n_lines)
    if rows is not None:
        return rows if rows.shape[1] in widths and np.isfinite(rows).all() else None
    block = block.replace(b"\n" + prefix, b"\n" + b" " * len(prefix))
    if block.translate(None, _NUMBER_BYTES):
        return None  # letters (nan, inf, typos) or stray characters: per-line parser
    values = _bulk_floats(block.replace(b"\n", b" nan "))
    if values is None or len(values) < 2:
        return None
    values = values[1:]  # the leading "\n"
    width = int(np.argmax(np.isnan(values)))
    if width not in widths or len(values) != n_lines * (width + 1):
        return None
    rows = values.reshape(n_lines, width + 1)
    body = rows[:, :width]
    if not np.isnan(rows[:, width]).all() or not np.isfinite(body).all():
        return None
    return body


def _uniform_rows(block: bytes, prefix: bytes, n_lines: int) -> np.ndarray | None:
    """Lines written by a program (single spaces, same layout): one plain bulk parse.

    The "skeleton" (the block with digits, signs, points and exponents deleted) of such
    a file is the first line's skeleton repeated; with single spaces every gap between
    separators then holds exactly one number, which the count check confirms.
    """
    if b"  " in block or b" \n" in block:
        return None
    skeleton = block.translate(None, b"0123456789+-.eE")
    line_end = skeleton.find(b"\n", 1)
    first = skeleton[1 : line_end + 1]
    if not first.startswith(prefix + b" ") or first[len(prefix) :].strip(b" \n"):
        return None
    if skeleton != b"\n" + first * n_lines:
        return None
    width = first.count(b" ")
    values = _bulk_floats(block.replace(b"\n" + prefix + b" ", b"\n" + b" " * (len(prefix) + 1)))
    if values is None or len(values) != n_lines * width or width == 0:
        return None
    return values.reshape(n_lines, width)


def _bulk_ints(block: bytes) -> np.ndarray | None:
    """Parse whitespace-separated integers; None unless the whole text parses."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            return np.fromstring(block, dtype=np.int64, sep=" ")
        except (ValueError, DeprecationWarning):
            return None


def _uniform_faces(block: bytes, n_lines: int):
    """Faces that all have the same layout (e.g. ``f 1/1 2/2 3/3``): plain int parse.

    See :func:`_uniform_rows` for the skeleton argument; ``1//2`` and ``1/2/3`` share a
    skeleton, so the form is told by whether ``//`` occurs once per corner.
    """
    if b"  " in block or b" \n" in block:
        return None
    skeleton = block.translate(None, b"0123456789+-")
    line_end = skeleton.find(b"\n", 1)
    first = skeleton[1 : line_end + 1]
    if not first.startswith(b"f ") or skeleton != b"\n" + first * n_lines:
        return None
    corners = first[2:-1].split(b" ")
    kind = corners[0]
    if len(corners) < 3 or any(c != kind for c in corners) or kind not in (b"", b"/", b"//"):
        return None
    body = block.replace(b"\nf ", b"\n  ")
    if kind == b"":
        per_corner, form = 1, (False, False)
    elif kind == b"/":
        per_corner, form = 2, (True, False)
    elif b"//" in block:
        if block.count(b"//") != n_lines * len(corners):
            return None
        per_corner, form = 2, (False, True)
        body = body.replace(b"//", b" ")
    else:
        per_corner, form = 3, (True, True)
    values = _bulk_ints(body.replace(b"/", b" ") if per_corner > 1 else body)
    if values is None or len(values) != n_lines * len(corners) * per_corner:
        return None
    counts = np.full(n_lines, len(corners), dtype=np.int64)
    return values.reshape(-1, per_corner), counts, form


def _regular_faces(block: bytes, n_lines: int):
    """Bulk-parse faces that all use one index form; None when irregular.

    Returns ``(corners, counts, form)``: ``corners`` (c, p) int64 raw file indices,
    ``counts`` (f,) corners per face, ``form`` (has_vt, has_vn).
    """
    uniform = _uniform_faces(block, n_lines)
    if uniform is not None:
        return uniform
    block = block.replace(b"\nf ", b"\n  ")
    if block.translate(None, _INDEX_BYTES):
        return None
    if b" /" in block or b"/ " in block or b"/\n" in block or b"///" in block:
        return None
    values = _bulk_floats(block.replace(b"/", b" 0.5 ").replace(b"\n", b" nan "))
    if values is None or len(values) < 2:
        return None
    ends = np.flatnonzero(np.isnan(values))
    if len(ends) != n_lines + 1 or ends[0] != 0:
        return None
    counts = np.diff(ends) - 1  # values per line
    first = values[1 : ends[1]]
    slash = first == _SLASH
    if len(first) < 2 or not slash.any():
        width, number_cols, form = 1, [0], (False, False)
    elif len(first) > 2 and slash[1] and slash[2]:
        width, number_cols, form = 4, [0, 3], (False, True)
    elif len(first) > 3 and slash[1] and slash[3]:
        width, number_cols, form = 5, [0, 2, 4], (True, True)
    else:
        width, number_cols, form = 3, [0, 2], (True, False)
    if (counts % width).any():
        return None
    counts = counts // width
    if (counts < 3).any():
        return None
    numbers = values[~np.isnan(values)].reshape(-1, width)
    is_slash = numbers == _SLASH
    slash_cols = [c for c in range(width) if c not in number_cols]
    if not is_slash[:, slash_cols].all() or is_slash[:, number_cols].any():
        return None
    return numbers[:, number_cols].astype(np.int64), counts, form


def _fan(counts: np.ndarray) -> np.ndarray:
    """(t, 3) corner indices of the fan triangulation of faces with ``counts`` corners."""
    if (counts == 3).all():
        return np.arange(3 * len(counts), dtype=np.int64).reshape(-1, 3)
    first = np.cumsum(counts) - counts
    n_tri = counts - 2
    face = np.repeat(np.arange(len(counts)), n_tri)
    j = np.arange(int(n_tri.sum())) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
    base = first[face]
    return np.stack([base, base + j + 1, base + j + 2], axis=1)


def _resolve(raw: np.ndarray, before: np.ndarray, total: int) -> np.ndarray | None:
    """1-based/negative file indices → 0-based; None when any is 0 or out of range."""
    if raw.size and raw.min() > 0:
        out = raw - 1
    else:
        out = np.where(raw > 0, raw - 1, before + raw)
        if (raw == 0).any() or (out < 0).any():
            return None
    if out.size and out.max() >= total:
        return None
    return out


def _parse_fast(original: bytes) -> _Parsed | None:
    """Vectorised parse of a regular OBJ file; None sends it to :func:`_parse_slow`."""
    data = original
    if b"\\" in data:  # line continuations: replaced by spaces, byte offsets unchanged
        data = data.replace(b"\\\r\n", b"   ").replace(b"\\\n", b"  ")
    data = data.translate(_WHITESPACE)
    if not data.endswith(b"\n"):
        data += b"\n"
    buf = np.frombuffer(data, dtype=np.uint8)
    newlines = np.flatnonzero(buf == _NEWLINE)
    starts = np.empty(len(newlines), dtype=np.int64)
    starts[0] = 0
    starts[1:] = newlines[:-1] + 1
    lengths = newlines - starts + 1
    last = len(data) - 1  # a newline: reading past a line's end sees whitespace
    c0 = buf[starts]
    c1 = buf[np.minimum(starts + 1, last)]
    c2 = buf[np.minimum(starts + 2, last)]
    ws1 = (c1 == _SPACE) | (c1 == _NEWLINE)
    ws2 = (c2 == _SPACE) | (c2 == _NEWLINE)
    is_v = (c0 == ord("v")) & ws1
    is_vt = (c0 == ord("v")) & (c1 == ord("t")) & ws2
    is_vn = (c0 == ord("v")) & (c1 == ord("n")) & ws2
    is_f = (c0 == ord("f")) & ws1
    skip = (c0 == _NEWLINE) | (c0 == ord("#"))
    indented = np.flatnonzero(c0 == _SPACE)
    if len(indented):
        # blank (whitespace-only) lines are fine; indented statements go to the slow path
        if len(indented) > 10_000 or any(
            data[starts[i] : newlines[i]].strip() for i in indented.tolist()
        ):
            return None
        skip[indented] = True
    if b"#" in data:
        hashes = np.flatnonzero(buf == ord("#"))
        line = np.searchsorted(starts, hashes, side="right") - 1
        inline = (hashes != starts[line]) & (c0[line] != ord("#"))
        if inline.any():
            if inline.sum() > 10_000:
                return None
            mutable = bytearray(data)
            for h, li in zip(hashes[inline].tolist(), line[inline].tolist(), strict=True):
                mutable[h : newlines[li]] = b" " * (newlines[li] - h)
            data = bytes(mutable)
            buf = np.frombuffer(data, dtype=np.uint8)
    other = np.flatnonzero(~(is_v | is_vt | is_vn | is_f | skip))

    v = _regular_rows(_block(data, buf, is_v, starts, lengths), b"v", int(is_v.sum()), (3, 4, 6))
    if v is None:
        return None
    colours = None
    if v.shape[1] == 6:
        rgb = v[:, 3:]
        if rgb.min(initial=0.0) < 0.0 or rgb.max(initial=0.0) > 1.0:
            return None
        colours = np.rint(rgb * 255.0).astype(np.uint8)
    v = np.ascontiguousarray(v[:, :3])
    n_vt, n_vn = int(is_vt.sum()), int(is_vn.sum())
    vt = vn = None
    if n_vt:
        vt = _regular_rows(_block(data, buf, is_vt, starts, lengths), b"vt", n_vt, (2, 3))
        if vt is None:
            return None
        vt = np.ascontiguousarray(vt[:, :2])
    if n_vn:
        vn = _regular_rows(_block(data, buf, is_vn, starts, lengths), b"vn", n_vn, (3,))
        if vn is None:
            return None

    parsed = _Parsed(v=v, colours=colours, vt=vt, vn=vn, tri=np.zeros((0, 3), np.int64),
                     tri_vt=None, tri_vn=None)
    face_lines = np.flatnonzero(is_f)
    # statements other than v/vt/vn/f: few, handled one by one
    usemtl = []
    for i in other.tolist():
        tokens = data[starts[i] : newlines[i]].split(None, 1)
        keyword = tokens[0]
        rest = tokens[1].strip() if len(tokens) > 1 else b""
        if keyword == b"mtllib":
            parsed.mtllibs.append((rest, _line_of(original, int(starts[i]))))
        elif keyword == b"usemtl":
            usemtl.append((i, rest))
        elif keyword not in _IGNORED:
            return None  # unknown statement: the per-line parser reports it
    bounds = [i for i, _ in usemtl] + [len(starts)]
    for (i, name), nxt in zip(usemtl, bounds[1:], strict=True):
        lo, hi = np.searchsorted(face_lines, [i, nxt])
        if hi > lo:
            parsed.used_materials.append((name, _line_of(original, int(starts[i]))))

    if len(face_lines) == 0:
        return parsed
    faces = _regular_faces(_block(data, buf, is_f, starts, lengths), len(face_lines))
    if faces is None:
        return None
    raw, counts, (has_vt, has_vn) = faces
    corner_face = None
    negative = raw.size and raw.min() <= 0

    def before(kind_mask: np.ndarray) -> np.ndarray | int:
        nonlocal corner_face
        if not negative:
            return 0
        if corner_face is None:
            corner_face = np.repeat(np.arange(len(counts)), counts)
        return np.cumsum(kind_mask)[face_lines][corner_face]

    column = 0
    vi = _resolve(raw[:, column], before(is_v), len(v))
    if vi is None:
        return None
    vti = vni = None
    if has_vt:
        column += 1
        vti = _resolve(raw[:, column], before(is_vt), n_vt)
        if vti is None:
            return None
    if has_vn:
        column += 1
        vni = _resolve(raw[:, column], before(is_vn), n_vn)
        if vni is None:
            return None
    fan = _fan(counts)
    parsed.tri = vi[fan]
    parsed.tri_vt = None if vti is None else vti[fan]
    parsed.tri_vn = None if vni is None else vni[fan]
    return parsed


def _parse_slow(path: Path, data: bytes) -> _Parsed:
    """Line-by-line parse; raises :class:`FormatError` with the line of any problem."""
    v, colour_rows, vt, vn = [], [], [], []
    faces = []  # (line, [(vi, vti|None, vni|None), ...]) with 0-based indices
    mtllibs, used, usemtl_pending = [], [], None
    has_colours = None
    face_has_vt = None
    lines = data.splitlines()
    n_lines = len(lines)
    i = 0

    def numbers(tokens, line, what, low, high):
        if not low <= len(tokens) <= high:
            want = str(low) if low == high else f"{low} to {high}"
            raise FormatError(path, f"{what} needs {want} numbers, got {len(tokens)}", line=line)
        out = []
        for token in tokens:
            if _FLOAT_RE.fullmatch(token) is None:
                if token.lower() in _NONFINITE:
                    raise FormatError(path, f"non-finite {what} value {token.decode()!r}",
                                      line=line)
                raise FormatError(path, f"malformed number {_show(token)} in {what}", line=line)
            value = float(token)
            if not np.isfinite(value):
                raise FormatError(path, f"{what} value {token.decode()!r} overflows", line=line)
            out.append(value)
        return out

    def index(token, line, count, what):
        if _INT_RE.fullmatch(token) is None:
            raise FormatError(path, f"malformed {what} index {_show(token)}", line=line)
        k = int(token)
        if k == 0:
            raise FormatError(path, f"{what} index 0 is invalid (OBJ indices start at 1)",
                              line=line)
        return k - 1 if k > 0 else count + k

    while i < n_lines:
        line_no = i + 1
        text = lines[i]
        i += 1
        while text.endswith(b"\\") and i < n_lines:  # continuation
            text = text[:-1] + b" " + lines[i]
            i += 1
        if text.endswith(b"\\"):
            text = text[:-1]
        hash_at = text.find(b"#")
        if hash_at >= 0:
            text = text[:hash_at]
        tokens = text.split()
        if not tokens:
            continue
        keyword, args = tokens[0], tokens[1:]
        if keyword == b"v":
            values = numbers(args, line_no, "vertex", 3, 6)
            if len(values) == 5:
                raise FormatError(path, "vertex needs 3, 4 (x y z w) or 6 (x y z r g b) "
                                  "numbers, got 5", line=line_no)
            colour = len(values) == 6
            if has_colours is None:
                has_colours = colour
            elif has_colours != colour:
                raise FormatError(path, "some vertices have colours (v x y z r g b) and "
                                  "others not", line=line_no)
            if colour:
                rgb = values[3:]
                if min(rgb) < 0.0 or max(rgb) > 1.0:
                    raise FormatError(path, "vertex colour outside [0, 1]", line=line_no)
                colour_rows.append(rgb)
            v.append(values[:3])
        elif keyword == b"vt":
            values = numbers(args, line_no, "texture coordinate", 1, 3)
            vt.append((values + [0.0])[:2])
        elif keyword == b"vn":
            vn.append(numbers(args, line_no, "normal", 3, 3))
        elif keyword == b"f":
            if len(args) < 3:
                raise FormatError(path, f"face needs at least 3 corners, got {len(args)}",
                                  line=line_no)
            corners, form = [], None
            for token in args:
                parts = token.split(b"/")
                if len(parts) > 3 or not parts[0]:
                    raise FormatError(path, f"malformed face corner {_show(token)}",
                                      line=line_no)
                this = (len(parts) > 1 and parts[1] != b"", len(parts) == 3)
                if len(parts) == 2 and not parts[1]:
                    raise FormatError(path, f"malformed face corner {_show(token)}",
                                      line=line_no)
                if form is None:
                    form = this
                elif form != this:
                    raise FormatError(path, "face mixes index forms (v, v/vt, v//vn, "
                                      "v/vt/vn) between its corners", line=line_no)
                corners.append((
                    index(parts[0], line_no, len(v), "vertex"),
                    index(parts[1], line_no, len(vt), "texture coordinate") if this[0] else None,
                    index(parts[2], line_no, len(vn), "normal") if this[1] else None,
                ))
            if face_has_vt is None:
                face_has_vt = form[0]
            elif face_has_vt != form[0]:
                raise FormatError(path, "some faces have texture coordinates (v/vt) and "
                                  "others not; cannot keep per-corner UVs", line=line_no)
            faces.append((line_no, corners))
            if usemtl_pending is not None:
                used.append(usemtl_pending)
                usemtl_pending = None
        elif keyword == b"mtllib":
            mtllibs.append((text.split(None, 1)[1].strip() if args else b"", line_no))
        elif keyword == b"usemtl":
            usemtl_pending = (text.split(None, 1)[1].strip() if args else b"", line_no)
        elif keyword not in _IGNORED:
            raise FormatError(path, f"unknown OBJ statement {_show(keyword)}", line=line_no)

    # positive indices may point forwards; check them against the final counts
    totals = (len(v), len(vt), len(vn))
    names = ("vertex", "texture coordinate", "normal")
    tri, tri_vt, tri_vn = [], [], []
    all_vn = all(c[2] is not None for _, corners in faces for c in corners)
    for line_no, corners in faces:
        for corner in corners:
            for k, (value, total) in enumerate(zip(corner, totals, strict=True)):
                if value is not None and not 0 <= value < total:
                    raise FormatError(path, f"{names[k]} index out of range ({total} "
                                      f"{names[k]}{'es' if k == 0 else 's'} defined)",
                                      line=line_no)
        for j in range(1, len(corners) - 1):
            a, b, c = corners[0], corners[j], corners[j + 1]
            tri.append((a[0], b[0], c[0]))
            if face_has_vt:
                tri_vt.append((a[1], b[1], c[1]))
            if all_vn:
                tri_vn.append((a[2], b[2], c[2]))
    return _Parsed(
        v=np.array(v, dtype=np.float64).reshape(-1, 3),
        colours=np.rint(np.array(colour_rows) * 255.0).astype(np.uint8) if has_colours else None,
        vt=np.array(vt, dtype=np.float64).reshape(-1, 2) if vt else None,
        vn=np.array(vn, dtype=np.float64).reshape(-1, 3) if vn else None,
        tri=np.array(tri, dtype=np.int64).reshape(-1, 3),
        tri_vt=np.array(tri_vt, dtype=np.int64).reshape(-1, 3) if face_has_vt else None,
        tri_vn=np.array(tri_vn, dtype=np.int64).reshape(-1, 3) if all_vn and faces else None,
        mtllibs=mtllibs,
        used_materials=used,
    )


def _show(token: bytes) -> str:
    return repr(token.decode("utf-8", "replace"))


def _normals(parsed: _Parsed) -> np.ndarray | None:
    """Per-vertex normals when each vertex's corners agree and every vertex has one."""
    if parsed.vn is None or parsed.tri_vn is None:
        return None
    n = len(parsed.v)
    if len(parsed.vn) == n and np.array_equal(parsed.tri_vn, parsed.tri):
        return parsed.vn
    normals = per_vertex_values(parsed.tri, parsed.tri_vn, parsed.vn, n)
    if normals is None or np.isnan(normals).any():
        return None
    return normals


def _build(path: Path, parsed: _Parsed) -> TexturedMesh:
    if len(parsed.tri) == 0:
        raise FormatError(path, "no faces (empty mesh or point cloud)")
    texture, texture_path = _texture(path, parsed)
    uv = parsed.vt if parsed.tri_vt is not None else None
    try:
        return TexturedMesh(
            points=parsed.v,
            triangles=parsed.tri,
            uv=uv,
            triangles_uv=parsed.tri_vt,
            texture=texture,
            colours=parsed.colours,
            normals=_normals(parsed),
            texture_path=texture_path,
        )
    except ValueError as error:
        raise FormatError(path, str(error)) from None


def _read_mtl(path: Path) -> dict:
    """Material name → (map_Kd file name or None, line of map_Kd)."""
    materials, current = {}, None
    for line_no, raw in enumerate(path.read_bytes().splitlines(), start=1):
        text = raw.split(b"#", 1)[0].strip()
        if not text:
            continue
        parts = text.split(None, 1)
        keyword = parts[0]
        rest = parts[1].strip() if len(parts) > 1 else b""
        if keyword == b"newmtl":
            current = rest.decode("utf-8", "replace")
            materials[current] = (None, line_no)
        elif keyword == b"map_Kd":
            if current is None:
                raise FormatError(path, "map_Kd before any newmtl", line=line_no)
            materials[current] = (_map_file(path, rest, line_no), line_no)
    return materials


def _map_file(path: Path, rest: bytes, line_no: int) -> str:
    """The image name of a ``map_Kd [options] file`` statement."""
    tokens = rest.decode("utf-8", "replace").split()
    k = 0
    while k < len(tokens) and tokens[k].startswith("-") and tokens[k] in _MAP_OPTIONS:
        count = _MAP_OPTIONS[tokens[k]]
        k += 1
        if count is None:  # 1 to 3 numbers
            taken = 0
            while taken < 3 and k < len(tokens) - 1 and _FLOAT_RE.fullmatch(tokens[k].encode()):
                k += 1
                taken += 1
        else:
            k += count
    name = " ".join(tokens[k:])
    if not name:
        raise FormatError(path, "map_Kd names no image file", line=line_no)
    return name


def _texture(path: Path, parsed: _Parsed) -> tuple[np.ndarray | None, Path | None]:
    """Read the one texture that the faces' materials use (or none)."""
    if not parsed.mtllibs:
        return None, None
    materials = {}  # name → (image name, mtl path, line)
    for raw_name, line_no in parsed.mtllibs:
        name = raw_name.decode("utf-8", "replace")
        candidates = [name] if (path.parent / name).is_file() else name.split()
        if not candidates:
            raise FormatError(path, "mtllib names no file", line=line_no)
        for candidate in candidates:
            mtl = path.parent / candidate
            if not mtl.is_file():
                raise FormatError(path, f"material library {candidate!r} not found ({mtl})",
                                  line=line_no)
            for material, (image, image_line) in _read_mtl(mtl).items():
                materials.setdefault(material, (image, mtl, image_line))
    if parsed.used_materials:
        chosen = []
        for raw_name, line_no in parsed.used_materials:
            name = raw_name.decode("utf-8", "replace")
            if name not in materials:
                raise FormatError(path, f"material {name!r} is not defined in the material "
                                  "library", line=line_no)
            chosen.append(materials[name])
    else:
        chosen = list(materials.values())
    textured = {}
    for image, mtl, image_line in chosen:
        if image is not None:
            resolved = mtl.parent / image
            if not resolved.is_file() and "\\" in image:
                resolved = mtl.parent / image.replace("\\", "/")
            textured.setdefault(resolved, (image, mtl, image_line))
    if not textured:
        return None, None
    if len(textured) > 1:
        names = ", ".join(repr(image) for image, _, _ in textured.values())
        raise FormatError(path, f"faces use materials with {len(textured)} different "
                          f"textures ({names}); a TexturedMesh carries one texture")
    resolved, (image, mtl, image_line) = next(iter(textured.items()))
    if not resolved.is_file():
        raise FormatError(mtl, f"texture file {image!r} not found ({resolved})", line=image_line)
    return read_image(resolved), resolved


# ---------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------
def _rows(template: str, columns: list[np.ndarray]) -> str:
    """Format rows with one %-template call (``%r`` is the shortest exact float repr)."""
    if not len(columns[0]):
        return ""
    flat = np.stack(columns, axis=1).ravel().tolist()
    return (template * len(columns[0])) % tuple(flat)


def write(path: str | os.PathLike, mesh: TexturedMesh, *, texture_format: str = "png") -> None:
    """Write ``mesh`` as OBJ; with a texture also ``<stem>.mtl`` and ``<stem>.<format>``.

    Parameters
    ----------
    path : path-like
        The ``.obj`` file to write (atomically; its folder is created).
    mesh : TexturedMesh
    texture_format : str
        Image suffix of the texture file (``"png"``, lossless, by default).

    Notes
    -----
    Floats are written with Python's shortest round-trip representation, so
    :func:`read` returns bit-identical points, UVs and normals. Colours are written as
    ``v x y z r g b`` with ``r = colour / 255``, which :func:`read` rounds back exactly.
    Faces are ``f v/vt/vn`` with the normal index equal to the vertex index.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> target = pathlib.Path(tempfile.mkdtemp()) / "tri.obj"
    >>> mesh = TexturedMesh(points=[[0, 0, 0], [1, 0, 0], [0, 0.1, 0]], triangles=[[0, 1, 2]])
    >>> write(target, mesh)
    >>> print(target.read_text())
    v 0.0 0.0 0.0
    v 1.0 0.0 0.0
    v 0.0 0.1 0.0
    f 1 2 3
    <BLANKLINE>
    >>> read(target).points[2, 1] == 0.1
    np.True_
    """
    path = Path(path)
    texture_format = texture_format.lower().lstrip(".")
    stem = path.stem
    parts = []
    if mesh.texture is not None:
        parts.append(f"mtllib {stem}.mtl\n")
    points = [mesh.points[:, k] for k in range(3)]
    if mesh.colours is not None:
        rgb = mesh.colours.astype(np.float64) / 255.0
        parts.append(_rows("v %r %r %r %r %r %r\n", points + [rgb[:, k] for k in range(3)]))
    else:
        parts.append(_rows("v %r %r %r\n", points))
    if mesh.uv is not None:
        parts.append(_rows("vt %r %r\n", [mesh.uv[:, 0], mesh.uv[:, 1]]))
    if mesh.normals is not None:
        parts.append(_rows("vn %r %r %r\n", [mesh.normals[:, k] for k in range(3)]))
    if mesh.texture is not None:
        parts.append("usemtl material_0\n")
    tri = mesh.triangles + 1
    columns = []
    for k in range(3):
        columns.append(tri[:, k])
        if mesh.uv is not None:
            columns.append(mesh.triangles_uv[:, k] + 1)
        if mesh.normals is not None:
            columns.append(tri[:, k])
    corner = {(False, False): "%d", (True, False): "%d/%d", (False, True): "%d//%d",
              (True, True): "%d/%d/%d"}[(mesh.uv is not None, mesh.normals is not None)]
    parts.append(_rows(f"f {corner} {corner} {corner}\n", columns))
    if mesh.texture is not None:
        image_name = f"{stem}.{texture_format}"
        write_image(path.with_name(image_name), mesh.texture)
        with atomic_write(path.with_name(f"{stem}.mtl"), "w") as handle:
            handle.write(f"newmtl material_0\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nmap_Kd {image_name}\n")
    with atomic_write(path, "w", newline="\n") as handle:
        for part in parts:
            handle.write(part)
