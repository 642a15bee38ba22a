"""Landmark files: iBUG ``.pts``, menpo ``.ljson``, BU-3DFE ``.bnd`` and ``.csv``.

Every reader returns a :class:`morphable.geometry.Landmarks` and every writer takes one
and writes atomically. In memory, 2D landmarks follow the pixel convention of
:mod:`morphable.geometry.conventions` (``(x, y)``, pixel centres at integers from 0);
the file conventions differ and are converted here:

``.pts`` (iBUG / 300-W)
    ``version: 1``, ``n_points: N``, ``{``, N lines ``x y``, ``}``. Coordinates are
    **1-based** on disk: readers subtract 1, writers add 1 (so a round trip is exact up
    to the rounding of that shift). 2D image landmarks only.
``.ljson`` (menpo, versions 1, 2 and 3; written as version 2)
    Version 2: ``{"version": 2, "labels": [{"label": name, "mask": [indices]}],
    "landmarks": {"points": [[...], ...], "connectivity": [[i, j], ...]}}``. Version 3
    (menpo's own ``james.ljson``, ``lenna.ljson``): ``{"version": 3, "groups": {name:
    {version 2's "labels" and "landmarks"}}}``, several named sets in one file; the
    reader takes the one named ``group=`` or, by default, the only one, else the first
    with 68 points, else the first. Version 1 (landmarker.io): ``{"version": 1,
    "groups": [{"label": name, "landmarks": [{"point": [...]}, ...]}]}``, points listed
    group by group; when the groups are the iBUG 68 parts under the names menpo and
    landmarker.io use (``chin``/``jaw``, ``leye``/``left_eye``, ``reyebrow`` ...; see
    :data:`IBUG_LJSON_PARTS`), the points are put into iBUG order whatever the order of
    the groups in the file. menpo stores image points as ``[y, x]`` (row, column): they
    are swapped to and from ``(x, y)``. 3D points are ``[x, y, z]`` (space ``"mesh"``).
    Labels become groups; connectivity is not kept (written empty). menpo writes
    ``null`` for a missing point: the reader raises, naming the point, since
    :class:`Landmarks` holds finite points only.
``.bnd`` (BU-3DFE)
    83 lines ``index x y z`` (or ``x y z``): 3D mesh landmarks with the
    :data:`~morphable.geometry.BU3DFE_83_GROUPS`. The leading index is ignored unless
    ``index_is_vertex=True``, which takes it as the 0-based vertex of each landmark.
``.csv``
    A header row naming the columns ``x, y`` or ``x, y, z``; optional ``group`` (group
    names of the point, ``;``-separated, may be empty), ``vertex`` (vertex index) and
    ``name`` / ``label`` (accepted and ignored: :class:`Landmarks` has no point names).
    Groups read from a file list their points in file order.

:func:`read_landmarks` / :func:`write_landmarks` choose the format by suffix.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from morphable.errors import FormatError
from morphable.geometry import Landmarks
from morphable.io.atomic import atomic_write

__all__ = [
    "BND_POINTS",
    "IBUG_LJSON_PARTS",
    "LANDMARK_SUFFIXES",
    "MeshLandmarkFile",
    "read_bnd",
    "read_csv",
    "read_landmarks",
    "read_ljson",
    "read_mesh_csv",
    "read_pts",
    "write_bnd",
    "write_csv",
    "write_landmarks",
    "write_mesh_csv",
    "write_ljson",
    "write_pts",
]

#: Feature points in a BU-3DFE ``.bnd`` file (Yin et al., FG 2006).
BND_POINTS = 83
#: iBUG 68 parts as menpo and landmarker.io name them in ``.ljson`` groups: name ->
#: (first, stop) iBUG index range. Left and right are the image's (menpo's convention).
IBUG_LJSON_PARTS = {
    "chin": (0, 17), "jaw": (0, 17),
    "leyebrow": (17, 22), "left_eyebrow": (17, 22),
    "reyebrow": (22, 27), "right_eyebrow": (22, 27),
    "nose": (27, 36),
    "leye": (36, 42), "left_eye": (36, 42),
    "reye": (42, 48), "right_eye": (42, 48),
    "mouth": (48, 68),
}  # fmt: skip
#: iBUG ``.pts`` files are 1-based (Matlab convention); memory is 0-based.
_PTS_ORIGIN = 1.0


def _read_text(path: Path) -> str:
    try:
        data = path.read_bytes()
    except OSError as error:
        raise FormatError(path, f"cannot read file ({error.strerror or error})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def _landmarks(path: Path, points, space, groups=None, vertex_indices=None) -> Landmarks:
    try:
        return Landmarks(np.asarray(points, dtype=np.float64).reshape(-1, 2 if space == "image"
                                                                      else 3),
                         space=space, groups=groups or {}, vertex_indices=vertex_indices)
    except ValueError as error:
        raise FormatError(path, str(error)) from None


def _float(path: Path, token: str, line: int | None, what: str = "coordinate") -> float:
    try:
        value = float(token)
    except ValueError:
        raise FormatError(path, f"{what} {token[:20]!r} is not a number", line=line) from None
    if not math.isfinite(value):
        raise FormatError(path, f"{what} {token[:20]!r} is not finite", line=line)
    return value


# -- iBUG .pts -----------------------------------------------------------------------------
def read_pts(path: str | os.PathLike) -> Landmarks:
    """Read an iBUG ``.pts`` file as 0-based image landmarks ``(n, 2)`` (x, y) pixels.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> pts = pathlib.Path(tempfile.mkdtemp()) / "face.pts"
    >>> _ = pts.write_text("version: 1\\nn_points: 2\\n{\\n1 1\\n10.5 20\\n}\\n")
    >>> read_pts(pts).points.tolist()
    [[0.0, 0.0], [9.5, 19.0]]
    """
    path = Path(path)
    lines = _read_text(path).splitlines()
    n_points = None
    k = 0
    while k < len(lines) and lines[k].strip() != "{":
        line = lines[k].strip()
        k += 1
        if not line:
            continue
        key, colon, value = line.partition(":")
        if not colon:
            raise FormatError(path, f"missing '{{' before the points: expected 'key: value'"
                              f" header lines, got {line[:40]!r}", line=k)
        if key.strip() == "n_points":
            try:
                n_points = int(value)
            except ValueError:
                raise FormatError(path, f"n_points {value.strip()[:20]!r} is not an integer",
                                  line=k) from None
    if k == len(lines):
        raise FormatError(path, "missing '{' before the points")
    if n_points is None:
        raise FormatError(path, "missing 'n_points:' header line", line=k + 1)
    open_line = k + 1
    points = []
    k += 1
    while k < len(lines) and lines[k].strip() != "}":
        line = lines[k].strip()
        k += 1
        if not line:
            continue
        tokens = line.split()
        if len(tokens) != 2:
            raise FormatError(path, f"expected 'x y', got {line[:40]!r}", line=k)
        points.append([_float(path, t, k) for t in tokens])
    if k == len(lines):
        raise FormatError(path, f"missing '}}' closing the points opened at line {open_line}")
    trailing = [i + 1 for i in range(k + 1, len(lines)) if lines[i].strip()]
    if trailing:
        raise FormatError(path, "unexpected data after '}'", line=trailing[0])
    if len(points) != n_points:
        raise FormatError(path, f"n_points is {n_points} but {len(points)} points are listed",
                          line=k + 1)
    return _landmarks(path, np.reshape(points, (-1, 2)) - _PTS_ORIGIN, "image")


def write_pts(path: str | os.PathLike, landmarks: Landmarks) -> None:
    """Write 2D image landmarks as an iBUG ``.pts`` file (1-based on disk), atomically."""
    if landmarks.space != "image":
        raise ValueError(".pts holds 2D image landmarks; got space='mesh'")
    rows = (landmarks.points + _PTS_ORIGIN).tolist()
    body = "".join(f"{x!r} {y!r}\n" for x, y in rows)
    with atomic_write(path, "w", newline="\n") as handle:
        handle.write(f"version: 1\nn_points: {len(rows)}\n{{\n{body}}}\n")


# -- menpo .ljson --------------------------------------------------------------------------
def _ljson_points(path: Path, raw, where: str) -> np.ndarray:
    if not isinstance(raw, list) or not raw:
        raise FormatError(path, f"{where} must be a non-empty list of points")
    dims = {len(p) if isinstance(p, list) else -1 for p in raw}
    if len(dims) != 1 or dims.pop() not in (2, 3):
        raise FormatError(path, f"{where}: every point must be a list of 2 or 3 numbers")
    for k, point in enumerate(raw):
        if any(v is None for v in point):
            raise FormatError(path, f"{where}: point {k} is null (missing); landmarks must"
                              " all be present")
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in point):
            raise FormatError(path, f"{where}: point {k} holds a value that is not a number")
    points = np.asarray(raw, dtype=np.float64)
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise FormatError(path, f"{where}: point {int(np.flatnonzero(bad)[0])} is not finite")
    return points


def _ljson_labels(path: Path, labels, where: str) -> dict[str, np.ndarray]:
    groups: dict[str, np.ndarray] = {}
    for k, label in enumerate(labels or []):
        try:
            name, mask = label["label"], label["mask"]
        except (TypeError, KeyError):
            raise FormatError(path, f"{where}[{k}] needs 'label' and 'mask'") from None
        if isinstance(mask, list) and mask and all(isinstance(v, bool) for v in mask):
            mask = [i for i, v in enumerate(mask) if v]  # a boolean mask
        if not isinstance(mask, list) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in mask
        ):
            raise FormatError(path, f"{where}[{k}] ({name!r}) mask must be point indices")
        groups[str(name)] = np.asarray(mask, dtype=np.int64)
    return groups


def _ljson_v1(path: Path, data: dict) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Points and groups of a version-1 file, in iBUG order when its groups are iBUG's."""
    raw, names, sizes = [], [], []
    for k, group in enumerate(data.get("groups") or []):
        try:
            name, members = group["label"], [p["point"] for p in group["landmarks"]]
        except (TypeError, KeyError):
            raise FormatError(path, f"groups[{k}] needs 'label' and 'landmarks' with"
                              " 'point' entries") from None
        raw.extend(members)
        names.append(str(name))
        sizes.append(len(members))
    points = _ljson_points(path, raw, "groups[].landmarks")
    starts = np.cumsum([0] + sizes[:-1]).tolist()
    parts = [IBUG_LJSON_PARTS.get(n.lower()) for n in names]
    ibug = (
        len(points) == 68
        and all(part is not None and part[1] - part[0] == size
                for part, size in zip(parts, sizes, strict=True))
        and sorted(i for part in parts for i in range(*part)) == list(range(68))
    )
    if not ibug:
        groups = {n: np.arange(s0, s0 + size)
                  for n, s0, size in zip(names, starts, sizes, strict=True)}
        return points, groups
    order = np.empty(68, dtype=np.int64)
    groups = {}
    for name, s0, (lo, hi) in zip(names, starts, parts, strict=True):
        order[lo:hi] = np.arange(s0, s0 + hi - lo)
        groups[name] = np.arange(lo, hi)
    return points[order], groups


def read_ljson(path: str | os.PathLike, *, group: str | None = None) -> Landmarks:
    """Read a menpo ``.ljson`` file (version 1, 2 or 3; module docstring).

    2D points are menpo's ``[y, x]`` and are returned as ``(x, y)`` image landmarks; 3D
    points are ``[x, y, z]`` mesh landmarks. Labels become groups.

    Parameters
    ----------
    path : path-like
    group : str, keyword-only, optional
        Version 3: the landmark set to read (default: the only one, else the first with
        68 points, else the first).
    """
    path = Path(path)
    try:
        data = json.loads(_read_text(path))
    except json.JSONDecodeError as error:
        raise FormatError(path, f"invalid JSON: {error.msg}", line=error.lineno) from None
    if not isinstance(data, dict):
        raise FormatError(path, "expected a JSON object")
    version = data.get("version")
    if version == 3:
        sets = data.get("groups")
        if not isinstance(sets, dict) or not sets:
            raise FormatError(path, "version 3 needs a non-empty 'groups' object")
        if group is not None:
            if group not in sets:
                raise FormatError(path, f"no landmark group {group!r} (groups:"
                                  f" {', '.join(map(str, sets))})")
            name = group
        else:
            def n_points(key):
                body = sets[key].get("landmarks") if isinstance(sets[key], dict) else None
                pts = body.get("points") if isinstance(body, dict) else None
                return len(pts) if isinstance(pts, list) else 0

            names = list(sets)
            name = next((n for n in names if n_points(n) == 68), names[0])
        data = sets[name]
        if not isinstance(data, dict):
            raise FormatError(path, f"groups[{name!r}] must be an object")
        version, where = 2, f"groups[{name!r}]."
    else:
        where = ""
    if version == 2:
        body = data.get("landmarks")
        if not isinstance(body, dict):
            raise FormatError(path, f"{where}landmarks must be an object" if where
                              else "version 2 needs a 'landmarks' object")
        points = _ljson_points(path, body.get("points"), f"{where}landmarks.points")
        groups = _ljson_labels(path, data.get("labels"), f"{where}labels")
    elif version == 1:
        points, groups = _ljson_v1(path, data)
    else:
        raise FormatError(path, f"unsupported ljson version {version!r} (1, 2 or 3 supported)")
    if points.shape[1] == 2:
        return _landmarks(path, points[:, ::-1], "image", groups)  # menpo [y, x] -> (x, y)
    return _landmarks(path, points, "mesh", groups)


def write_ljson(path: str | os.PathLike, landmarks: Landmarks) -> None:
    """Write landmarks as a menpo version-2 ``.ljson`` file (image points as ``[y, x]``)."""
    points = landmarks.points[:, ::-1] if landmarks.space == "image" else landmarks.points
    document = {
        "version": 2,
        "labels": [{"label": name, "mask": idx.tolist()} for name, idx in
                   landmarks.groups.items()],
        "landmarks": {"points": points.tolist(), "connectivity": []},
    }
    with atomic_write(path, "w", newline="\n") as handle:
        json.dump(document, handle, indent=1)
        handle.write("\n")


# -- BU-3DFE .bnd --------------------------------------------------------------------------
def read_bnd(path: str | os.PathLike, *, index_is_vertex: bool = False) -> Landmarks:
    """Read a BU-3DFE ``.bnd`` file: 83 mesh landmarks ``(83, 3)`` in millimetres.

    Parameters
    ----------
    path : path-like
        The ``.bnd`` file: 83 lines ``index x y z`` or ``x y z``.
    index_is_vertex : bool, keyword-only
        Take the leading index of each line as the 0-based vertex the landmark sits on
        (``vertex_indices``). Default False: the index is ignored.
    """
    path = Path(path)
    rows, indices, lines = [], [], []
    width = None
    for number, line in enumerate(_read_text(path).splitlines(), start=1):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) not in (3, 4) or (width is not None and len(tokens) != width):
            want = "3 or 4" if width is None else str(width)
            raise FormatError(path, f"expected {want} numbers ('index x y z' or 'x y z'), got"
                              f" {len(tokens)}", line=number)
        width = len(tokens)
        rows.append([_float(path, t, number) for t in tokens[-3:]])
        indices.append(tokens[0] if width == 4 else None)
        lines.append(number)
    if len(rows) != BND_POINTS:
        raise FormatError(path, f"expected {BND_POINTS} landmarks in a .bnd file, found"
                          f" {len(rows)}")
    vertex_indices = None
    if index_is_vertex:
        if width != 4:
            raise FormatError(path, "index_is_vertex=True but the lines have no index column")
        try:
            vertex_indices = np.array([int(t) for t in indices], dtype=np.int64)
        except ValueError:
            bad = next(k for k, t in enumerate(indices) if not t.lstrip("-").isdigit())
            raise FormatError(path, f"index {indices[bad]!r} is not an integer",
                              line=lines[bad]) from None
        if (vertex_indices < 0).any():
            bad = int(np.flatnonzero(vertex_indices < 0)[0])
            raise FormatError(path, "negative vertex index", line=lines[bad])
    return _landmarks(path, rows, "mesh", vertex_indices=vertex_indices)


def write_bnd(path: str | os.PathLike, landmarks: Landmarks) -> None:
    """Write 83 mesh landmarks as a BU-3DFE ``.bnd`` file (``index x y z`` lines).

    The index column holds ``vertex_indices`` where the landmarks have them, else the
    0-based landmark number.
    """
    if landmarks.space != "mesh" or landmarks.n_points != BND_POINTS:
        raise ValueError(f".bnd holds {BND_POINTS} 3D mesh landmarks; got"
                         f" {landmarks.n_points} in space {landmarks.space!r}")
    index = (np.arange(BND_POINTS) if landmarks.vertex_indices is None
             else landmarks.vertex_indices).tolist()
    body = "".join(f"{i} {x!r} {y!r} {z!r}\n"
                   for i, (x, y, z) in zip(index, landmarks.points.tolist(), strict=True))
    with atomic_write(path, "w", newline="\n") as handle:
        handle.write(body)


# -- CSV -----------------------------------------------------------------------------------
_GROUP_SEPARATOR = ";"


def read_csv(path: str | os.PathLike) -> Landmarks:
    """Read landmarks from a CSV file with a header row (see module docstring)."""
    path = Path(path)
    reader = csv.reader(io.StringIO(_read_text(path), newline=""))
    try:
        header = next(reader)
    except StopIteration:
        raise FormatError(path, "empty file: expected a header row (x,y or x,y,z)") from None
    except csv.Error as error:
        raise FormatError(path, f"malformed CSV ({error})", line=1) from None
    columns = [c.strip().lower() for c in header]
    for required in ("x", "y"):
        if required not in columns:
            raise FormatError(path, f"header has no {required!r} column (columns:"
                              f" {', '.join(columns)})", line=1)
    if len(set(columns)) != len(columns):
        raise FormatError(path, "header repeats a column name", line=1)
    coordinate_columns = [columns.index(c) for c in ("x", "y", "z") if c in columns]
    group_column = columns.index("group") if "group" in columns else None
    vertex_column = columns.index("vertex") if "vertex" in columns else None
    points, vertices = [], []
    groups: dict[str, list[int]] = {}
    try:
        for row in reader:
            line = reader.line_num
            if not any(cell.strip() for cell in row):
                continue
            if len(row) != len(columns):
                raise FormatError(path, f"{len(row)} fields, header has {len(columns)}",
                                  line=line)
            points.append([_float(path, row[c], line, columns[c]) for c in coordinate_columns])
            if group_column is not None:
                for name in row[group_column].split(_GROUP_SEPARATOR):
                    if name.strip():
                        groups.setdefault(name.strip(), []).append(len(points) - 1)
            if vertex_column is not None:
                cell = row[vertex_column].strip()
                if not cell.isdigit():
                    raise FormatError(path, f"vertex {cell[:20]!r} is not a non-negative"
                                      " integer", line=line)
                vertices.append(int(cell))
    except csv.Error as error:
        raise FormatError(path, f"malformed CSV ({error})", line=reader.line_num) from None
    if not points:
        raise FormatError(path, "no landmark rows after the header")
    space = "mesh" if "z" in columns else "image"
    return _landmarks(path, points, space, groups,
                      vertex_indices=vertices if vertex_column is not None else None)


def write_csv(path: str | os.PathLike, landmarks: Landmarks) -> None:
    """Write landmarks as CSV: ``x,y[,z],group[,vertex]``, floats in round-trip form.

    Raises ``ValueError`` for a group name containing ``;`` (the group separator).
    """
    buffer = io.StringIO(newline="")
    _write_csv_rows(buffer, landmarks)
    with atomic_write(path, "w", newline="") as handle:
        handle.write(buffer.getvalue())


def _write_csv_rows(
    buffer: io.StringIO, landmarks: Landmarks, extra: Mapping[str, Sequence[str]] | None = None
) -> None:
    """The CSV of :func:`write_csv` into ``buffer``, with ``extra`` columns (name -> one
    text per point) after the group (and vertex) column."""
    names = list(landmarks.groups)
    for name in names:
        if _GROUP_SEPARATOR in name:
            raise ValueError(f"group name {name!r} contains {_GROUP_SEPARATOR!r}")
    membership: list[list[str]] = [[] for _ in range(landmarks.n_points)]
    for name, idx in landmarks.groups.items():
        for i in idx.tolist():
            if name not in membership[i]:
                membership[i].append(name)
    extra = dict(extra or {})
    columns = ["x", "y", "z"][: landmarks.points.shape[1]] + ["group"]
    if landmarks.vertex_indices is not None:
        columns.append("vertex")
    columns += list(extra)
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for i, point in enumerate(landmarks.points.tolist()):
        row = [repr(v) for v in point] + [_GROUP_SEPARATOR.join(membership[i])]
        if landmarks.vertex_indices is not None:
            row.append(str(int(landmarks.vertex_indices[i])))
        row += [str(values[i]) for values in extra.values()]
        writer.writerow(row)


@dataclass(frozen=True, eq=False)
class MeshLandmarkFile:
    """A landmark stage's ``<scan>.mesh.csv`` (``morphable.landmarks.run``).

    Attributes
    ----------
    landmarks : Landmarks
        ``space="mesh"``: (l, 3) mm, scan frame (as :func:`read_csv` reads them).
    status : tuple of str
        Per point, the ``status`` column (``ok``, ``ambiguous``, ``snapped``,
        ``off_surface``, ...); ``""`` for every point when the file has none.
    source : tuple of str
        Per point, the ``source`` column (``texture``, ``render``, ``manual``); ``""``
        when the file has none.
    """

    landmarks: Landmarks
    status: tuple[str, ...]
    source: tuple[str, ...]


def read_mesh_csv(path: str | os.PathLike) -> MeshLandmarkFile:
    """Read a ``.mesh.csv``: its mesh landmarks with each point's status and source.

    Raises
    ------
    FormatError
        Names the file: malformed, or not 3D (no ``z`` column).
    """
    path = Path(path)
    landmarks = read_csv(path)
    if landmarks.space != "mesh":
        raise FormatError(path, "mesh landmarks need x, y and z columns")
    rows = [r for r in csv.reader(io.StringIO(_read_text(path), newline="")) if any(
        cell.strip() for cell in r)]
    columns = [c.strip().lower() for c in rows[0]]

    def column(name: str) -> tuple[str, ...]:
        if name not in columns:
            return ("",) * landmarks.n_points
        return tuple(r[columns.index(name)].strip() for r in rows[1:])

    return MeshLandmarkFile(landmarks, column("status"), column("source"))


def write_mesh_csv(
    path: str | os.PathLike,
    landmarks: Landmarks,
    status: Sequence[str],
    source: Sequence[str],
) -> None:
    """Write mesh landmarks with each point's status and source, atomically: the columns
    :func:`read_mesh_csv` reads back (``x,y,z,group,status,source``).

    Raises
    ------
    ValueError
        ``landmarks`` is not 3D, or ``status`` / ``source`` do not hold one entry per point.
    """
    if landmarks.space != "mesh":
        raise ValueError(f"mesh landmarks must be 3D, got space {landmarks.space!r}")
    if len(status) != landmarks.n_points or len(source) != landmarks.n_points:
        raise ValueError(
            f"{landmarks.n_points} landmarks but {len(status)} statuses and {len(source)} sources"
        )
    buffer = io.StringIO(newline="")
    _write_csv_rows(buffer, landmarks, {"status": status, "source": source})
    with atomic_write(path, "w", newline="") as handle:
        handle.write(buffer.getvalue())


# -- dispatch ------------------------------------------------------------------------------
_READERS = {".pts": read_pts, ".ljson": read_ljson, ".bnd": read_bnd, ".csv": read_csv}
_WRITERS = {".pts": write_pts, ".ljson": write_ljson, ".bnd": write_bnd, ".csv": write_csv}
LANDMARK_SUFFIXES = tuple(_READERS)


def read_landmarks(path: str | os.PathLike, *, expected: int | None = None) -> Landmarks:
    """Read a landmark file, choosing the format by suffix (``.pts``, ``.ljson``,
    ``.bnd``, ``.csv``).

    Parameters
    ----------
    path : path-like
        The landmark file.
    expected : int, optional, keyword-only
        Required number of landmarks (e.g. 68); a different count raises.

    Raises
    ------
    FormatError
        Unknown suffix, a malformed file, or ``expected`` not matched
        ("expected 68 landmarks, found 67").
    """
    path = Path(path)
    try:
        reader = _READERS[path.suffix.lower()]
    except KeyError:
        raise FormatError(path, f"unknown landmark format {path.suffix!r} (known:"
                          f" {', '.join(LANDMARK_SUFFIXES)})") from None
    if not path.is_file():
        raise FormatError(path, "no such file" if not path.exists() else "not a file")
    landmarks = reader(path)
    if expected is not None and landmarks.n_points != expected:
        raise FormatError(path, f"expected {expected} landmarks, found {landmarks.n_points}")
    return landmarks


def write_landmarks(path: str | os.PathLike, landmarks: Landmarks) -> None:
    """Write ``landmarks`` atomically, choosing the format by suffix."""
    path = Path(path)
    try:
        writer = _WRITERS[path.suffix.lower()]
    except KeyError:
        raise FormatError(path, f"unknown landmark format {path.suffix!r} (known:"
                          f" {', '.join(LANDMARK_SUFFIXES)})") from None
    writer(path, landmarks)
