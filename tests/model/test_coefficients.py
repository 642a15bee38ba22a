"""Tests for morphable.model.coefficients: coefficients.csv round trip and strict reading."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.errors import FormatError
from morphable.model.coefficients import read_coefficients_csv, write_coefficients_csv
from morphable.model.expression import ScanCoefficients


def test_round_trip_and_header(tmp_path, rng):
    table = ScanCoefficients(
        ("a", "b,c", "d"), ("F1", "F1", "M2"), ("neutral", "happy", "sad"),
        rng.normal(size=(3, 4)), rng.normal(size=(3, 2)), np.abs(rng.normal(size=3)),
    )
    path = tmp_path / "coefficients.csv"
    write_coefficients_csv(path, table)
    header = path.read_text().splitlines()[0]
    assert header == (
        "scan,subject,emotion,identity_1,identity_2,identity_3,identity_4,"
        "expression_1,expression_2,residual_mm"
    )
    back = read_coefficients_csv(path)
    assert back.ids == table.ids and back.emotions == table.emotions
    np.testing.assert_allclose(back.identity, table.identity, atol=5e-7)
    np.testing.assert_allclose(back.expression, table.expression, atol=5e-7)
    np.testing.assert_allclose(back.residual_mm, table.residual_mm, atol=5e-7)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("scan,subject,identity_1,residual_mm\n", "header must be"),
        ("scan,subject,emotion,identity_1,residual_mm\na,b,c,1\n", "line 2: 4 fields"),
        ("scan,subject,emotion,identity_1,residual_mm\na,b,c,x,1\n", "line 2"),
        ("scan,subject,emotion,identity_1,residual_mm\na,b,c,nan,1\n", "non-finite"),
    ],
)
def test_strict_reading(tmp_path, text, message):
    path = tmp_path / "c.csv"
    path.write_text(text)
    with pytest.raises(FormatError, match=message) as info:
        read_coefficients_csv(path)
    assert str(path) in str(info.value)
