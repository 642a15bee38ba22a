"""VRML 2.0 (VRML97, ``.wrl``) textured meshes, as the BU-3DFE and BU-4DFE databases ship them.

The scans of both databases are a single ``Shape`` inside a ``Transform``::

    #VRML V2.0 utf8
    Transform { children [ Shape {
        appearance Appearance { texture ImageTexture { url "F0001_NE00WH_F2D.bmp" } }
        geometry IndexedFaceSet {
            coord Coordinate { point [ x y z, ... ] }
            texCoord TextureCoordinate { point [ u v, ... ] }
            coordIndex [ 0, 1, 2, -1, ... ]
            texCoordIndex [ 0, 1, 2, -1, ... ]
    } } ] }

Reading
    The whole file is split into a handful of structural tokens by one regular
    expression; each bracketed block of numbers (``point [...]``, ``coordIndex [...]``)
    is a single token, converted to an array in one numpy call, so a 50k-vertex scan
    parses in a small fraction of a second. Commas, ``#`` comments, ``DEF``/``USE``,
    ``PROTO``/``ROUTE`` statements and unknown nodes and fields are accepted (unknown
    ones are skipped). Polygons with more than three corners are fan-triangulated
    ``(0, 1, 2), (0, 2, 3), ...``; polygons with fewer than three corners describe no
    surface and are dropped. ``ccw FALSE`` faces are reversed so that triangles are
    counter-clockwise (see :mod:`morphable.geometry.conventions`); ``Transform`` nodes
    (translation, rotation, scale, scaleOrientation, center) are applied to the points,
    and skipped when they are the identity, so coordinates are kept bit for bit.
    Texture coordinates are kept per corner (``uv`` + ``triangles_uv``) so UV seams
    survive; without ``texCoordIndex`` the ``coordIndex`` indexes ``texCoord`` (per
    vertex). Per-vertex ``Color`` and ``Normal`` nodes (no ``colorIndex`` /
    ``normalIndex``, one value per point) become ``colours`` and ``normals``; other
    colour and normal bindings are ignored.

Several shapes
    All ``Shape`` nodes with an ``IndexedFaceSet`` are concatenated in file order
    (indices offset). This needs either every shape or no shape to have texture
    coordinates, and at most one distinct texture image (a :class:`TexturedMesh` has
    one); otherwise :class:`~morphable.errors.FormatError` says so. Colours and normals
    are kept only when every shape has them.

Writing
    :func:`write` produces the same layout, with the texture image written beside the
    ``.wrl`` (``<stem>.bmp`` by default). Floats are written with Python's shortest
    round-trip representation (``repr``), so reading a written file gives back exactly
    the same float64 arrays.
"""

from __future__ import annotations

import gzip
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from morphable.errors import FormatError
from morphable.geometry import TexturedMesh
from morphable.io.atomic import atomic_write
from morphable.io.images import read_image, write_image

__all__ = ["read", "write"]

_HEADER = "#VRML V2.0"
_GZIP_MAGIC = b"\x1f\x8b"

#: Structural tokens. A ``[...]`` holding only number characters is one token, so the
#: big point and index blocks are matched by the regex engine in one go.
_TOKEN = re.compile(
    r"""
     (?P<numbers>\[[\s\d.,eE+\-]*\])
    |(?P<string>"(?:[^"\\]|\\.)*")
    |(?P<punct>[\[\]{}])
    |(?P<word>[^\s,\[\]{}"]+)
    |(?P<space>[\s,]+)
    |(?P<bad>.)
    """,
    re.VERBOSE | re.DOTALL,
)
_NUMERIC_WORD = re.compile(r"[+-]?(?:\d|\.\d|nan|inf)", re.IGNORECASE)
_NUMBER_ITEM = re.compile(r"[^\s,]+")
#: Statements skipped with the given number of following tokens.
_SKIP_STATEMENTS = {"ROUTE": 3}  # ROUTE a.b TO c.d: three more tokens
_INTERFACE_WORDS = {"eventIn", "eventOut", "field", "exposedField"}


# -- parsed values ------------------------------------------------------------------------
@dataclass
class _Numbers:
    """Raw text of a run of numbers, with where it starts in the file text."""

    text: str
    offset: int
    item_offsets: list[int] | None = None  # when assembled from separate tokens

    def offset_of(self, k: int) -> int:
        """Text offset of the ``k``-th number (for error lines)."""
        if self.item_offsets is not None:
            return self.item_offsets[min(k, len(self.item_offsets) - 1)]
        for i, match in enumerate(_NUMBER_ITEM.finditer(self.text)):
            if i == k:
                return self.offset + match.start()
        return self.offset


@dataclass
class _Word:
    text: str
    offset: int


@dataclass
class _Strings:
    values: list[str]
    offset: int


@dataclass
class _Node:
    type: str
    offset: int
    fields: dict[str, object] = field(default_factory=dict)


class _Parser:
    """Recursive-descent parser over the structural tokens of a VRML 2.0 file."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self.text = text
        self.tokens = [
            (m.lastgroup, m.group(), m.start())
            for m in _TOKEN.finditer(text)
            if m.lastgroup != "space"
        ]
        self.pos = 0
        self.defs: dict[str, _Node] = {}

    # -- helpers --------------------------------------------------------------------------
    def line(self, offset: int) -> int:
        return self.text.count("\n", 0, offset) + 1

    def error(self, message: str, offset: int | None = None) -> FormatError:
        line = None if offset is None else self.line(offset)
        return FormatError(self.path, message, line=line)

    def peek(self, ahead: int = 0):
        i = self.pos + ahead
        return self.tokens[i] if i < len(self.tokens) else None

    def next(self, context: str, opened_at: int | None = None):
        token = self.peek()
        if token is None:
            where = "" if opened_at is None else f" (opened at line {self.line(opened_at)})"
            raise self.error(f"unexpected end of file in {context}{where}: truncated file or"
                             " unbalanced brackets", len(self.text))
        if token[0] == "bad":
            raise self.error(f"unexpected character {token[1]!r} (unterminated string?)", token[2])
        self.pos += 1
        return token

    # -- grammar --------------------------------------------------------------------------
    def parse(self) -> list[_Node]:
        roots = []
        while self.peek() is not None:
            statement = self.statement("the top level")
            if statement is not None:
                roots.append(statement)
        return roots

    def statement(self, context: str, opened_at: int | None = None) -> _Node | None:
        kind, text, offset = self.next(context, opened_at)
        if kind == "word" and text in ("PROTO", "EXTERNPROTO"):
            self.next(f"{text} name", offset)
            self.skip_value(f"{text} interface", offset)
            self.skip_value(f"{text} body", offset)
            return None
        if kind == "word" and text in _SKIP_STATEMENTS:
            for _ in range(_SKIP_STATEMENTS[text]):
                self.next(text, offset)
            return None
        if kind != "word":
            raise self.error(f"expected a node in {context}, found {text[:20]!r}", offset)
        return self.node_after(text, offset)

    def node_after(self, word: str, offset: int) -> _Node | None:
        """Parse a node whose first word (type, ``DEF``, ``USE`` or ``NULL``) is consumed."""
        if word == "NULL":
            return None
        if word == "USE":
            _, name, _ = self.next("USE", offset)
            try:
                return self.defs[name]
            except KeyError:
                raise self.error(f"USE of undefined name {name!r}", offset) from None
        def_name = None
        if word == "DEF":
            _, def_name, _ = self.next("DEF", offset)
            kind, word, offset = self.next(f"DEF {def_name}", offset)
            if kind != "word":
                raise self.error(f"expected a node type after DEF {def_name}", offset)
        kind, text, brace_at = self.next(f"node {word}", offset)
        if text != "{":
            raise self.error(f"expected '{{' after node type {word!r}, found {text[:20]!r}",
                             brace_at)
        node = _Node(word, offset)
        while True:
            kind, text, at = self.next(f"node {word}", brace_at)
            if text == "}":
                break
            if kind != "word":
                raise self.error(f"expected a field name in node {word}, found {text[:20]!r}", at)
            if text in _SKIP_STATEMENTS:
                for _ in range(_SKIP_STATEMENTS[text]):
                    self.next(text, at)
                continue
            if text in ("PROTO", "EXTERNPROTO"):
                self.pos -= 1
                self.statement(f"node {word}", brace_at)
                continue
            if text in _INTERFACE_WORDS:  # Script interface: "field SFType name value"
                keyword = text
                self.next(keyword, at)  # the field type
                _, text, at = self.next(keyword, at)  # the field name
                if keyword.startswith("event") and not (
                    self.peek() is not None and self.peek()[1] == "IS"
                ):
                    continue
            if self.peek() is not None and self.peek()[1] == "IS":
                self.pos += 2  # "field IS protoField" inside a PROTO body
                continue
            node.fields[text] = self.value(f"field {text} of {word}", at)
        if def_name is not None:
            self.defs[def_name] = node
        return node

    def value(self, context: str, opened_at: int):
        kind, text, offset = self.next(context, opened_at)
        if kind == "numbers":
            return _Numbers(text[1:-1], offset + 1)
        if kind == "string":
            return _Strings([_unquote(text)], offset)
        if text == "[":
            return self.list_value(context, offset)
        if kind == "word":
            if text in ("TRUE", "FALSE"):
                return _Word(text, offset)
            if _NUMERIC_WORD.match(text):
                words, offsets = [text], [offset]
                while (token := self.peek()) is not None and token[0] == "word" and (
                    _NUMERIC_WORD.match(token[1])
                ):
                    words.append(token[1])
                    offsets.append(token[2])
                    self.pos += 1
                return _Numbers(" ".join(words), offset, offsets)
            return self.node_after(text, offset)
        raise self.error(f"unexpected {text[:20]!r} in {context}", offset)

    def list_value(self, context: str, opened_at: int):
        nodes, strings, words, offsets = [], [], [], []
        while True:
            kind, text, offset = self.next(context, opened_at)
            if text == "]":
                break
            if kind == "string":
                strings.append(_unquote(text))
            elif kind == "word" and (_NUMERIC_WORD.match(text) or text in ("TRUE", "FALSE")):
                words.append(text)
                offsets.append(offset)
            elif kind == "word":
                node = self.node_after(text, offset)
                if node is not None:
                    nodes.append(node)
            else:
                raise self.error(f"unexpected {text[:20]!r} in {context}", offset)
        if nodes:
            return nodes
        if strings:
            return _Strings(strings, opened_at)
        return _Numbers(" ".join(words), opened_at, offsets or None)

    def skip_value(self, context: str, opened_at: int) -> None:
        """Skip one token, or a balanced ``[...]`` / ``{...}`` group."""
        kind, text, offset = self.next(context, opened_at)
        if text not in ("[", "{"):
            return
        depth = 1
        while depth:
            _, text, _ = self.next(context, offset)
            depth += text in ("[", "{")
            depth -= text in ("]", "}")


def _unquote(token: str) -> str:
    return re.sub(r"\\(.)", r"\1", token[1:-1])


# -- reading ------------------------------------------------------------------------------
def _decode(path: Path) -> str:
    try:
        data = path.read_bytes()
    except OSError as error:
        raise FormatError(path, f"cannot read file ({error.strerror or error})") from None
    if data[:2] == _GZIP_MAGIC:
        try:
            data = gzip.decompress(data)
        except (OSError, EOFError) as error:
            raise FormatError(path, f"corrupt gzip-compressed VRML ({error})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def _check_header(path: Path, text: str) -> None:
    first = text[: text.find("\n")] if "\n" in text else text
    first = first.lstrip("\ufeff").strip()
    if first.startswith(_HEADER):
        return
    if first.startswith("#VRML V1.0"):
        raise FormatError(path, "VRML 1.0 file; only VRML 2.0 (VRML97, header"
                          " '#VRML V2.0 utf8') is supported", line=1)
    raise FormatError(path, f"not a VRML 2.0 file: first line is {first[:40]!r}, expected"
                      " '#VRML V2.0 utf8'", line=1)


class _ShapeReader:
    """Turns the parsed node tree into arrays, reporting errors against the file."""

    def __init__(self, parser: _Parser):
        self.p = parser

    def numbers(self, node: _Node, name: str, width: int, *, integer: bool = False):
        """Field ``name`` of ``node`` as an ``(k, width)`` (or flat, width 0) array."""
        value = node.fields.get(name)
        if value is None:
            return None
        if isinstance(value, _Word | _Strings) or isinstance(value, list):
            raise self.p.error(f"{node.type}.{name} must hold numbers", _offset(value, node))
        dtype = np.int64 if integer else np.float64
        text = value.text.replace(",", " ")
        if not text.strip():
            flat = np.empty(0, dtype=dtype)
        else:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("error", DeprecationWarning)
                    flat = np.fromstring(text, dtype=dtype, sep=" ")
            except (ValueError, DeprecationWarning):
                raise self._bad_number(node, name, value, integer) from None
        if not integer and not np.isfinite(flat).all():
            k = int(np.flatnonzero(~np.isfinite(flat))[0])
            raise self.p.error(f"{node.type}.{name} holds NaN or inf (number {k + 1})",
                               value.offset_of(k))
        if width:
            if flat.size % width:
                raise self.p.error(
                    f"{node.type}.{name} has {flat.size} numbers, not a multiple of {width}",
                    value.offset)
            flat = flat.reshape(-1, width)
        return flat, value

    def _bad_number(self, node, name, value: _Numbers, integer: bool) -> FormatError:
        kind = int if integer else float
        for k, match in enumerate(_NUMBER_ITEM.finditer(value.text)):
            item = match.group()
            try:
                kind(item)
            except ValueError:
                what = "an integer" if integer else "a number"
                return self.p.error(f"{node.type}.{name}: {item[:20]!r} is not {what}",
                                    value.offset_of(k))
        return self.p.error(f"{node.type}.{name}: malformed numbers", value.offset)

    def child(self, node: _Node, name: str, required_type: str | None = None) -> _Node | None:
        value = node.fields.get(name)
        if value is None:
            return None
        if not isinstance(value, _Node):
            raise self.p.error(f"{node.type}.{name} must be a node", _offset(value, node))
        return value

    def flag(self, node: _Node, name: str, default: bool) -> bool:
        value = node.fields.get(name)
        if value is None:
            return default
        if not isinstance(value, _Word):
            raise self.p.error(f"{node.type}.{name} must be TRUE or FALSE", _offset(value, node))
        return value.text == "TRUE"

    def polygons(self, geometry: _Node, name: str, n_targets: int, target: str):
        """Index field as a flat array ending in -1, checked against ``n_targets``."""
        got = self.numbers(geometry, name, 0, integer=True)
        if got is None:
            return None, None
        index, value = got
        if index.size and index[-1] != -1:
            index = np.append(index, -1)  # the final terminator is optional
        bad = (index < -1) | (index >= n_targets)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise self.p.error(
                f"IndexedFaceSet.{name} index {int(index[k])} out of range"
                f" ({n_targets} {target})", value.offset_of(k))
        return index, value

    def shape(self, shape: _Node, matrix: np.ndarray | None):
        geometry = self.child(shape, "geometry")
        if geometry is None or geometry.type != "IndexedFaceSet":
            return None
        coord = self.child(geometry, "coord")
        if coord is None or "point" not in coord.fields:
            raise self.p.error("IndexedFaceSet has no 'coord Coordinate { point [...] }'",
                               geometry.offset)
        points, _ = self.numbers(coord, "point", 3)
        coord_index, coord_value = self.polygons(geometry, "coordIndex", len(points), "points")
        if coord_index is None:
            coord_index = np.empty(0, dtype=np.int64)
        corners = _fan(coord_index)
        triangles = coord_index[corners]

        uv = triangles_uv = None
        tex_coord = self.child(geometry, "texCoord")
        if tex_coord is not None and "point" in tex_coord.fields:
            uv, _ = self.numbers(tex_coord, "point", 2)
            tex_index, tex_value = self.polygons(geometry, "texCoordIndex", len(uv),
                                                 "texture coordinates")
            if tex_index is None or tex_index.size == 0:
                if triangles.size and triangles.max() >= len(uv):
                    k = int(np.flatnonzero(coord_index >= len(uv))[0])
                    raise self.p.error(
                        f"coordIndex {int(coord_index[k])} indexes texCoord (no texCoordIndex)"
                        f" but there are only {len(uv)} texture coordinates",
                        coord_value.offset_of(k))
                triangles_uv = triangles
            else:
                if tex_index.size != coord_index.size:
                    raise self.p.error(
                        f"texCoordIndex has {tex_index.size} entries but coordIndex has"
                        f" {coord_index.size} (counting -1 terminators)", tex_value.offset)
                mismatch = (tex_index == -1) != (coord_index == -1)
                if mismatch.any():
                    k = int(np.flatnonzero(mismatch)[0])
                    raise self.p.error(
                        "texCoordIndex polygons do not match coordIndex polygons (a -1"
                        f" terminator at entry {k + 1} of one but not the other)",
                        tex_value.offset_of(k))
                triangles_uv = tex_index[corners]
        if not self.flag(geometry, "ccw", True):
            triangles = triangles[:, [0, 2, 1]]
            triangles_uv = None if triangles_uv is None else triangles_uv[:, [0, 2, 1]]

        colours = self._per_vertex(geometry, "color", "color", "colorIndex", "colorPerVertex",
                                   len(points))
        if colours is not None:
            colours = np.round(np.clip(colours, 0.0, 1.0) * 255.0).astype(np.uint8)
        normals = self._per_vertex(geometry, "normal", "vector", "normalIndex",
                                   "normalPerVertex", len(points))
        if matrix is not None:
            points = points @ matrix[:3, :3].T + matrix[:3, 3]
            if normals is not None:
                normals = normals @ np.linalg.inv(matrix[:3, :3])
                normals /= np.linalg.norm(normals, axis=1, keepdims=True).clip(1e-300)
            if np.linalg.det(matrix[:3, :3]) < 0:  # a mirror turns the winding round
                triangles = triangles[:, [0, 2, 1]]
                triangles_uv = None if triangles_uv is None else triangles_uv[:, [0, 2, 1]]
        url = self._texture_url(shape)
        return _ShapeArrays(points, triangles, uv, triangles_uv, colours, normals, url,
                            shape.offset)

    def _per_vertex(self, geometry, node_field, value_field, index_field, per_vertex_field, n):
        node = self.child(geometry, node_field)
        if node is None or value_field not in node.fields:
            return None
        values, _ = self.numbers(node, value_field, 3)
        index = geometry.fields.get(index_field)
        has_index = isinstance(index, _Numbers) and index.text.replace(",", " ").strip()
        if has_index or not self.flag(geometry, per_vertex_field, True) or len(values) != n:
            return None
        return values

    def _texture_url(self, shape: _Node) -> _Strings | None:
        appearance = self.child(shape, "appearance")
        if appearance is None:
            return None
        texture = self.child(appearance, "texture")
        if texture is None or texture.type != "ImageTexture":
            return None
        url = texture.fields.get("url")
        if url is None:
            return None
        if not isinstance(url, _Strings) or not url.values:
            raise self.p.error("ImageTexture.url must be a string or a list of strings",
                               _offset(url, texture))
        return url


@dataclass
class _ShapeArrays:
    points: np.ndarray
    triangles: np.ndarray
    uv: np.ndarray | None
    triangles_uv: np.ndarray | None
    colours: np.ndarray | None
    normals: np.ndarray | None
    url: _Strings | None
    offset: int


def _offset(value, node: _Node) -> int:
    if isinstance(value, list):
        return value[0].offset if value else node.offset
    return getattr(value, "offset", node.offset)


def _fan(index: np.ndarray) -> np.ndarray:
    """Positions in a ``-1``-terminated index list of the fan triangles of each polygon.

    Returns ``(t, 3)`` int64 positions ``(s, s + j, s + j + 1)`` for ``j = 1 .. L - 2`` of
    each polygon starting at ``s`` with ``L`` corners; polygons with ``L < 3`` give none.

    Examples
    --------
    >>> _fan(np.array([0, 1, 2, 3, -1, 4, 5, 6, -1]))
    array([[0, 1, 2],
           [0, 2, 3],
           [5, 6, 7]])
    """
    ends = np.flatnonzero(index == -1)
    starts = np.concatenate([[0], ends[:-1] + 1]) if ends.size else ends
    lengths = ends - starts
    n_tris = np.maximum(lengths - 2, 0)
    total = int(n_tris.sum())
    first = np.repeat(starts, n_tris)
    # j runs 1 .. L-2 within each polygon: a running count restarted per polygon
    offsets = np.cumsum(n_tris) - n_tris
    j = np.arange(total) - np.repeat(offsets, n_tris) + 1
    return np.stack([first, first + j, first + j + 1], axis=1).astype(np.int64)


def _rotation(axis_angle: np.ndarray) -> np.ndarray:
    axis, angle = axis_angle[:3], axis_angle[3]
    norm = np.linalg.norm(axis)
    if norm == 0 or angle == 0:
        return np.eye(3)
    x, y, z = axis / norm
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def _transform_matrix(reader: _ShapeReader, node: _Node) -> np.ndarray:
    """The 4x4 matrix of a VRML ``Transform``: ``T C R SR S SR^-1 C^-1`` (VRML97 6.52)."""

    def vec(name, default):
        got = reader.numbers(node, name, 0)
        if got is None:
            return np.asarray(default, dtype=np.float64)
        values, value = got
        if values.size != len(default):
            raise reader.p.error(f"Transform.{name} needs {len(default)} numbers",
                                 value.offset)
        return values

    def affine(linear=None, shift=None):
        m = np.eye(4)
        if linear is not None:
            m[:3, :3] = linear
        if shift is not None:
            m[:3, 3] = shift
        return m

    t = vec("translation", [0, 0, 0])
    c = vec("center", [0, 0, 0])
    r = _rotation(vec("rotation", [0, 0, 1, 0]))
    s = vec("scale", [1, 1, 1])
    sr = _rotation(vec("scaleOrientation", [0, 0, 1, 0]))
    return (affine(shift=t) @ affine(shift=c) @ affine(r) @ affine(sr) @ affine(np.diag(s))
            @ affine(sr.T) @ affine(shift=-c))


def _collect_shapes(reader: _ShapeReader, nodes, matrix, out: list) -> None:
    for node in nodes:
        if node is None:
            continue
        if node.type == "Shape":
            out.append((node, matrix))
            continue
        here = matrix
        if node.type == "Transform":
            local = _transform_matrix(reader, node)
            if not np.array_equal(local, np.eye(4)):
                here = local if matrix is None else matrix @ local
        children = []
        if node.type == "Switch":
            choice = reader.numbers(node, "whichChoice", 0, integer=True)
            which = -1 if choice is None or choice[0].size != 1 else int(choice[0][0])
            options = node.fields.get("choice") or []
            options = options if isinstance(options, list) else [options]
            children = [options[which]] if 0 <= which < len(options) else []
        elif node.type == "LOD":
            levels = node.fields.get("level") or []
            levels = levels if isinstance(levels, list) else [levels]
            children = levels[:1]  # the most detailed level
        else:
            for value in node.fields.values():
                if isinstance(value, _Node):
                    children.append(value)
                elif isinstance(value, list):
                    children.extend(value)
        _collect_shapes(reader, children, here, out)


def _resolve_texture(path: Path, url: _Strings) -> list[Path]:
    """Candidate texture files for ``url``, relative to the ``.wrl``'s folder."""
    candidates = []
    for value in url.values:
        name = value[len("file://"):] if value.startswith("file://") else value
        candidate = Path(name)
        if not candidate.is_absolute():
            candidate = path.parent / candidate
        candidates.append(candidate)
    return candidates


def _find_existing(candidates: list[Path]) -> Path | None:
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    # BU-3DFE urls and file names sometimes differ in letter case (".bmp" vs ".BMP")
    for candidate in candidates:
        folder = candidate.parent
        if folder.is_dir():
            lower = candidate.name.lower()
            for entry in folder.iterdir():
                if entry.name.lower() == lower and entry.is_file():
                    return entry
    return None


def _strip_comments(text: str) -> str:
    """``text`` without ``#`` comments (kept inside strings); newlines are kept.

    Walks from one ``#`` to the next with :meth:`str.find`, so a 10 MB scan with a few
    header comments costs next to nothing.

    Examples
    --------
    >>> _strip_comments('url "a#b.bmp" # the texture\\npoint [ 1 2 3 ] # done')
    'url "a#b.bmp" \\npoint [ 1 2 3 ] '
    """
    pieces, i = [], 0
    while (hash_at := text.find("#", i)) >= 0:
        quote = text.find('"', i, hash_at)
        if quote >= 0:  # a string opens before the '#': copy it whole
            j = quote + 1
            while (close := text.find('"', j)) >= 0:
                backslashes = len(text[j:close]) - len(text[j:close].rstrip("\\"))
                if backslashes % 2 == 0:
                    break
                j = close + 1
            if close < 0:  # unterminated: leave it to the tokenizer to report
                break
            pieces.append(text[i : close + 1])
            i = close + 1
            continue
        pieces.append(text[i:hash_at])
        newline = text.find("\n", hash_at)
        i = len(text) if newline < 0 else newline
    pieces.append(text[i:])
    return "".join(pieces)


def read(path: str | os.PathLike, *, load_texture: bool = True) -> TexturedMesh:
    """Read a VRML 2.0 ``.wrl`` (optionally gzip-compressed) as a :class:`TexturedMesh`.

    Parameters
    ----------
    path : path-like
        The ``.wrl`` file. Texture ``url`` values are relative to its folder.
    load_texture : bool, keyword-only
        Read the ``ImageTexture`` image (default). When False the image is not read
        (nor required to exist); ``texture_path`` still names it.

    Returns
    -------
    TexturedMesh
        ``points`` (n, 3) float64 in the file's units (millimetres for BU-3DFE/4DFE) and
        frame, in file order; ``triangles`` (m, 3) int64 (fan-triangulated polygons, in
        file order); ``uv`` (k, 2) float64 and ``triangles_uv`` (m, 3) int64 per corner;
        ``texture`` (h, w, 3) uint8 and ``texture_path``; ``colours`` / ``normals`` from
        per-vertex ``Color`` / ``Normal`` nodes.

    Raises
    ------
    FormatError
        Names the file, the line where it applies, and the problem: not VRML 2.0,
        unbalanced brackets or truncation, no ``Coordinate``, indices out of range,
        ``texCoordIndex`` not matching ``coordIndex``, NaN/inf, a missing texture file,
        several shapes that cannot be merged into one mesh.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> wrl = pathlib.Path(tempfile.mkdtemp()) / "quad.wrl"
    >>> _ = wrl.write_text('''#VRML V2.0 utf8
    ... Shape { geometry IndexedFaceSet {
    ...   coord Coordinate { point [ 0 0 0, 1 0 0, 1 1 0, 0 1 0 ] }
    ...   coordIndex [ 0, 1, 2, 3, -1 ] } }''')
    >>> mesh = read(wrl)
    >>> mesh.triangles.tolist()
    [[0, 1, 2], [0, 2, 3]]
    """
    path = Path(path)
    text = _decode(path)
    _check_header(path, text)
    body_start = text.find("\n") + 1 if "\n" in text else len(text)
    body = text[body_start:]
    body = _strip_comments(body)
    # keep offsets relative to the full text so error lines count the header line
    parser = _Parser(path, "\n" + body)
    roots = parser.parse()
    reader = _ShapeReader(parser)
    shapes: list = []
    _collect_shapes(reader, roots, None, shapes)
    arrays = [a for a in (reader.shape(s, m) for s, m in shapes) if a is not None]
    if not arrays:
        raise FormatError(path, "no Shape with an IndexedFaceSet geometry")
    return _assemble(path, parser, arrays, load_texture=load_texture)


def _assemble(path: Path, parser: _Parser, arrays: list[_ShapeArrays], *,
              load_texture: bool) -> TexturedMesh:
    with_uv = [a.uv is not None for a in arrays]
    if any(with_uv) and not all(with_uv):
        first_without = arrays[with_uv.index(False)]
        raise parser.error(
            f"{len(arrays)} shapes, some with texture coordinates and some without; a"
            " TexturedMesh needs texture coordinates on every triangle", first_without.offset)
    urls = [a.url for a in arrays if a.url is not None]
    if len({tuple(u.values) for u in urls}) > 1:
        names = sorted({u.values[0] for u in urls})
        raise parser.error(f"shapes use {len(names)} different textures ({', '.join(names)});"
                           " a TexturedMesh holds one", urls[1].offset)

    if len(arrays) == 1:
        a = arrays[0]
        points, triangles, uv, triangles_uv = a.points, a.triangles, a.uv, a.triangles_uv
        colours, normals = a.colours, a.normals
        if uv is not None and triangles_uv is triangles and len(uv) == len(points):
            triangles_uv = None  # per-vertex: the mesh shares its triangles
    else:
        offsets = np.cumsum([0] + [len(a.points) for a in arrays])
        points = np.concatenate([a.points for a in arrays])
        triangles = np.concatenate([a.triangles + o for a, o in zip(arrays, offsets, strict=False)])
        uv = triangles_uv = None
        if all(with_uv):
            uv_offsets = np.cumsum([0] + [len(a.uv) for a in arrays])
            uv = np.concatenate([a.uv for a in arrays])
            triangles_uv = np.concatenate(
                [a.triangles_uv + o for a, o in zip(arrays, uv_offsets, strict=False)])
        colours = (np.concatenate([a.colours for a in arrays])
                   if all(a.colours is not None for a in arrays) else None)
        normals = (np.concatenate([a.normals for a in arrays])
                   if all(a.normals is not None for a in arrays) else None)

    texture = texture_path = None
    if urls:
        candidates = _resolve_texture(path, urls[0])
        found = _find_existing(candidates)
        if found is None and load_texture:
            names = ", ".join(repr(u) for u in urls[0].values)
            raise parser.error(f"texture file {names} not found (looked in {path.parent})",
                               urls[0].offset)
        texture_path = found or candidates[0]
        if load_texture:
            texture = read_image(texture_path)
    try:
        return TexturedMesh(points=points, triangles=triangles, uv=uv, triangles_uv=triangles_uv,
                            texture=texture, colours=colours, normals=normals,
                            texture_path=texture_path)
    except ValueError as error:
        raise FormatError(path, str(error)) from None


# -- writing ------------------------------------------------------------------------------
def _float_rows(array: np.ndarray, indent: str) -> str:
    """Rows of floats in shortest round-trip form, one row a line, comma-separated rows."""
    return ",\n".join(indent + " ".join(map(repr, row)) for row in array.tolist())


def _index_rows(triangles: np.ndarray, indent: str) -> str:
    return ",\n".join(f"{indent}{a}, {b}, {c}, -1" for a, b, c in triangles.tolist())


def write(path: str | os.PathLike, mesh: TexturedMesh, *, texture_name: str | None = None,
          write_texture: bool = True) -> None:
    """Write ``mesh`` as a BU-3DFE-style VRML 2.0 file (atomically).

    Parameters
    ----------
    path : path-like
        Destination ``.wrl``.
    mesh : TexturedMesh
        Points, triangles, and where present per-corner ``uv`` / ``triangles_uv``,
        texture, per-vertex colours (``Color``) and normals (``Normal``).
    texture_name : str, optional, keyword-only
        File name of the texture image, relative to the ``.wrl``'s folder; its suffix
        picks the image format. Default ``"<stem>.bmp"`` as in BU-3DFE.
    write_texture : bool, keyword-only
        Write ``mesh.texture`` to ``texture_name`` (default). When the mesh has texture
        coordinates and a ``texture_path`` but no texture image, the ``url`` points at
        ``texture_path`` (relative where possible) and no image is written.

    Notes
    -----
    Floats are written with ``repr`` (shortest round-trip form): reading the file back
    gives identical float64 arrays. Colours are written as ``c / 255`` and read back
    exactly by rounding.
    """
    path = Path(path)
    url = None
    if mesh.uv is not None and mesh.texture is not None:
        url = texture_name or f"{path.stem}.bmp"
        if write_texture:
            write_image(path.parent / url, mesh.texture)
    elif mesh.uv is not None and mesh.texture_path is not None:
        try:
            url = Path(os.path.relpath(mesh.texture_path, path.parent)).as_posix()
        except ValueError:  # another drive on Windows
            url = Path(mesh.texture_path).as_posix()

    ind = "          "
    parts = ["#VRML V2.0 utf8\n\n# written by morphable\nTransform {\n  children [\n"
             "    Shape {\n"]
    if url is not None:
        escaped = url.replace("\\", "\\\\").replace('"', '\\"')
        parts.append(f'      appearance Appearance {{\n        texture ImageTexture {{\n'
                     f'          url "{escaped}"\n        }}\n      }}\n')
    parts.append("      geometry IndexedFaceSet {\n        solid FALSE\n")
    parts.append(f"        coord Coordinate {{\n          point [\n"
                 f"{_float_rows(mesh.points, ind)}\n          ]\n        }}\n")
    if mesh.uv is not None:
        parts.append(f"        texCoord TextureCoordinate {{\n          point [\n"
                     f"{_float_rows(mesh.uv, ind)}\n          ]\n        }}\n")
    if mesh.colours is not None:
        parts.append(f"        color Color {{\n          color [\n"
                     f"{_float_rows(mesh.colours / 255.0, ind)}\n          ]\n        }}\n")
    if mesh.normals is not None:
        parts.append(f"        normal Normal {{\n          vector [\n"
                     f"{_float_rows(mesh.normals, ind)}\n          ]\n        }}\n")
    parts.append(f"        coordIndex [\n{_index_rows(mesh.triangles, ind)}\n        ]\n")
    if mesh.uv is not None:
        parts.append(f"        texCoordIndex [\n{_index_rows(mesh.triangles_uv, ind)}\n"
                     "        ]\n")
    parts.append("      }\n    }\n  ]\n}\n")
    with atomic_write(path, "w", newline="\n") as handle:
        handle.write("".join(parts))
