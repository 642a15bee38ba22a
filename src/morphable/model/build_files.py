"""The build stage's own files: ``build.json``, ``outliers.csv`` and ``failures.csv``.

One owner per file: :func:`morphable.model.build.build_models` and the build stage
(:mod:`morphable.pipeline.build`) write them here, and every consumer reads them here. The
model files themselves are :mod:`morphable.model.h5` (``model.h5``, ``models/<group>.h5``)
and ``coefficients.csv`` is :mod:`morphable.model.coefficients`.

``build.json``
    One JSON object, ``"format": "morphable-build/1"``, with what went in and what was
    built (:func:`~morphable.model.build.build_models` documents the keys); written with
    one-space indentation and NaN allowed, ending in a newline.
``outliers.csv``
    ``rank, scan, subject, emotion, shape_score, colour_score, dropped``: every face ranked
    by its whitened shape coefficient norm (scores with 6 decimals, the colour score empty
    when not computed; ``dropped`` 0 or 1).
``failures.csv``
    ``scan, stage, reason``: one row per scan that did not go into the model, its reason
    on one line.

Writing is atomic; reading is strict (:class:`~morphable.errors.FormatError` naming the
file, the line and the problem).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from morphable.errors import FormatError
from morphable.io.atomic import atomic_write

__all__ = [
    "BUILD_FORMAT",
    "BUILD_JSON",
    "FAILURES_CSV",
    "OUTLIERS_CSV",
    "OutlierRow",
    "read_build_summary",
    "read_failures",
    "read_outliers",
    "write_build_summary",
    "write_failures",
    "write_outliers",
]

#: File names under a build folder.
BUILD_JSON = "build.json"
OUTLIERS_CSV = "outliers.csv"
FAILURES_CSV = "failures.csv"
#: The ``format`` of ``build.json``.
BUILD_FORMAT = "morphable-build/1"
OUTLIER_COLUMNS = ("rank", "scan", "subject", "emotion", "shape_score", "colour_score", "dropped")
_FAILURE_COLUMNS = ("scan", "stage", "reason")


def write_build_summary(path: str | os.PathLike, summary: dict) -> Path:
    """Write ``build.json`` (``summary`` as given, keys in its order), atomically."""
    path = Path(path)
    with atomic_write(path, "w") as handle:
        json.dump(summary, handle, indent=1, allow_nan=True)
        handle.write("\n")
    return path


def read_build_summary(path: str | os.PathLike) -> dict:
    """Read a ``build.json`` written by :func:`write_build_summary`.

    Raises
    ------
    FormatError
        Missing or unreadable file, not a JSON object, or another ``format``.
    """
    path = Path(path)
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FormatError(path, "not found (run `morphable build`)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise FormatError(path, f"unreadable JSON ({error})") from None
    if not isinstance(summary, dict):
        raise FormatError(path, "build.json must hold a JSON object")
    if summary.get("format") != BUILD_FORMAT:
        raise FormatError(path, f"format must be {BUILD_FORMAT!r}, got {summary.get('format')!r}")
    return summary


@dataclass(frozen=True)
class OutlierRow:
    """One face's line of ``outliers.csv``.

    Attributes
    ----------
    rank : int
        1 for the most outlying face.
    scan, subject, emotion : str
    shape_score : float
        Norm of the face's whitened shape coefficients (standard deviations).
    colour_score : float or None
        The same for colour, on a subspace of the same size; None when not computed.
    dropped : bool
        Left out of the models as an outlier.
    """

    rank: int
    scan: str
    subject: str
    emotion: str
    shape_score: float
    colour_score: float | None
    dropped: bool


def write_outliers(path: str | os.PathLike, rows: Iterable[OutlierRow]) -> Path:
    """Write ``outliers.csv`` (module docstring), atomically, rows in the given order."""
    path = Path(path)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(list(OUTLIER_COLUMNS))
    for row in rows:
        writer.writerow(
            [
                row.rank,
                row.scan,
                row.subject,
                row.emotion,
                f"{row.shape_score:.6f}",
                "" if row.colour_score is None else f"{row.colour_score:.6f}",
                int(row.dropped),
            ]
        )
    with atomic_write(path, "w") as handle:
        handle.write(buffer.getvalue())
    return path


def _rows(path: Path, columns: tuple[str, ...]) -> list[tuple[int, list[str]]]:
    """(line number, fields) of each data row of a CSV whose header is ``columns``."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise FormatError(path, f"cannot read ({error})") from None
    try:
        rows = list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as error:
        raise FormatError(path, f"unreadable CSV ({error})") from None
    if not rows or tuple(rows[0]) != columns:
        raise FormatError(path, f"header must be {','.join(columns)}")
    out = []
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(columns):
            raise FormatError(path, f"line {line}: {len(row)} fields, expected {len(columns)}")
        out.append((line, row))
    return out


def read_outliers(path: str | os.PathLike) -> tuple[OutlierRow, ...]:
    """Read an ``outliers.csv`` written by :func:`write_outliers`, in file order.

    Raises
    ------
    FormatError
        Missing file, another header, a row of the wrong length, or a bad number.
    """
    path = Path(path)
    found = []
    for line, (rank, scan, subject, emotion, shape, colour, dropped) in _rows(
        path, OUTLIER_COLUMNS
    ):
        try:
            shape_score = float(shape)
            colour_score = None if colour == "" else float(colour)
            if dropped not in ("0", "1"):
                raise ValueError(f"dropped must be 0 or 1, got {dropped!r}")
            row = OutlierRow(
                int(rank), scan, subject, emotion, shape_score, colour_score, dropped == "1"
            )
        except ValueError as error:
            raise FormatError(path, f"line {line}: {error}") from None
        if not math.isfinite(shape_score):
            raise FormatError(path, f"line {line}: non-finite shape_score")
        found.append(row)
    return tuple(found)


def write_failures(path: str | os.PathLike, failures: Iterable[tuple[str, str, str]]) -> Path:
    """Write ``failures.csv`` (header ``scan,stage,reason``) atomically.

    Parameters
    ----------
    path : path-like
    failures : iterable of (str, str, str)
        ``(scan, stage, reason)`` rows, written in the given order; multi-line messages
        (tracebacks of parsers) are joined onto one line.
    """
    path = Path(path)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(list(_FAILURE_COLUMNS))
    for row in failures:
        # one line per scan: multi-line messages (tracebacks of parsers) are joined
        writer.writerow([" ".join(str(part).split()) for part in row])
    with atomic_write(path, "w") as handle:
        handle.write(buffer.getvalue())
    return path


def read_failures(path: str | os.PathLike) -> tuple[tuple[str, str, str], ...]:
    """Read a ``failures.csv`` written by :func:`write_failures`: ``(scan, stage, reason)``
    per row, in file order.

    Raises
    ------
    FormatError
        Missing file, another header or a row of the wrong length.
    """
    return tuple(
        (scan, stage, reason) for _, (scan, stage, reason) in _rows(Path(path), _FAILURE_COLUMNS)
    )
