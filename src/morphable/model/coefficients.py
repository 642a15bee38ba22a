"""``coefficients.csv``: identity and expression coefficients of each training scan.

Columns ``scan,subject,emotion,identity_1,...,identity_K,expression_1,...,expression_M,
residual_mm``: coefficients in standard-deviation units of the model's identity and
expression parts (:mod:`morphable.model.expression`), the residual as the mean per-vertex
distance in mm between the scan and its model face. Numbers are written with 6 decimals
(``%.6f``); writing is atomic, reading strict (:class:`~morphable.errors.FormatError`
naming the file, line and problem).
"""

from __future__ import annotations

import csv
import io
import os
import re
from pathlib import Path

import numpy as np

from morphable.errors import FormatError
from morphable.io.atomic import atomic_write
from morphable.model.expression import ScanCoefficients

__all__ = ["read_coefficients_csv", "write_coefficients_csv"]

_KEYS = ("scan", "subject", "emotion")


def write_coefficients_csv(path: str | os.PathLike, table: ScanCoefficients) -> None:
    """Write ``table`` as ``coefficients.csv`` (module docstring), atomically, in its order.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> t = ScanCoefficients(("s1",), ("F1",), ("happy",), np.array([[0.5, -1.0]]),
    ...                      np.array([[2.0]]), np.array([0.25]))
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "coefficients.csv"
    >>> write_coefficients_csv(out, t)
    >>> print(out.read_text(), end="")
    scan,subject,emotion,identity_1,identity_2,expression_1,residual_mm
    s1,F1,happy,0.500000,-1.000000,2.000000,0.250000
    """
    kk, mm = table.identity.shape[1], table.expression.shape[1]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(
        [
            *_KEYS,
            *(f"identity_{i}" for i in range(1, kk + 1)),
            *(f"expression_{i}" for i in range(1, mm + 1)),
            "residual_mm",
        ]
    )
    for j in range(len(table)):
        numbers = [*table.identity[j], *table.expression[j], table.residual_mm[j]]
        writer.writerow(
            [table.ids[j], table.subjects[j], table.emotions[j], *(f"{v:.6f}" for v in numbers)]
        )
    with atomic_write(Path(path), "w") as handle:
        handle.write(buffer.getvalue())


def read_coefficients_csv(path: str | os.PathLike) -> ScanCoefficients:
    """Read a ``coefficients.csv`` written by :func:`write_coefficients_csv`.

    Raises
    ------
    FormatError
        Missing file, a header that is not ``scan,subject,emotion,identity_1..K,
        expression_1..M,residual_mm``, a row of the wrong length or a non-finite number.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise FormatError(path, f"cannot read ({error})") from None
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        raise FormatError(path, "empty file")
    header = rows[0]
    kk = sum(1 for h in header if re.fullmatch(r"identity_\d+", h))
    mm = sum(1 for h in header if re.fullmatch(r"expression_\d+", h))
    expected = [
        *_KEYS,
        *(f"identity_{i}" for i in range(1, kk + 1)),
        *(f"expression_{i}" for i in range(1, mm + 1)),
        "residual_mm",
    ]
    if header != expected:
        raise FormatError(path, f"header must be {','.join(expected)}")
    keys: list[list[str]] = [[], [], []]
    numbers = np.empty((len(rows) - 1, kk + mm + 1))
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(expected):
            raise FormatError(path, f"line {line}: {len(row)} fields, expected {len(expected)}")
        for column, value in zip(keys, row[:3], strict=True):
            column.append(value)
        try:
            values = np.array([float(v) for v in row[3:]])
        except ValueError as error:
            raise FormatError(path, f"line {line}: {error}") from None
        if not np.isfinite(values).all():
            raise FormatError(path, f"line {line}: non-finite number")
        numbers[line - 2] = values
    return ScanCoefficients(
        tuple(keys[0]),
        tuple(keys[1]),
        tuple(keys[2]),
        numbers[:, :kk],
        numbers[:, kk : kk + mm],
        numbers[:, -1],
    )
