"""build.json, outliers.csv, failures.csv: round trips and strict reading (model/build_files)."""

from __future__ import annotations

import math

import pytest

from morphable.errors import FormatError
from morphable.model.build_files import (
    BUILD_FORMAT,
    OutlierRow,
    read_build_summary,
    read_failures,
    read_outliers,
    write_build_summary,
    write_failures,
    write_outliers,
)


def test_build_summary_round_trip(tmp_path):
    summary = {"format": BUILD_FORMAT, "n_faces": 9, "variance": math.nan, "models": {"a": 1}}
    path = write_build_summary(tmp_path / "build.json", summary)
    back = read_build_summary(path)
    assert back.keys() == summary.keys() and math.isnan(back["variance"])
    assert back["models"] == {"a": 1}
    again = write_build_summary(tmp_path / "again.json", back)
    assert again.read_bytes() == path.read_bytes()
    assert path.read_text().startswith('{\n "format": "morphable-build/1",')


def test_build_summary_reader_is_strict(tmp_path):
    with pytest.raises(FormatError, match=r"build\.json: not found"):
        read_build_summary(tmp_path / "build.json")
    (tmp_path / "build.json").write_text("[1]")
    with pytest.raises(FormatError, match="object"):
        read_build_summary(tmp_path / "build.json")
    (tmp_path / "build.json").write_text('{"format": "other/2"}')
    with pytest.raises(FormatError, match="format must be"):
        read_build_summary(tmp_path / "build.json")


def test_outliers_round_trip(tmp_path):
    rows = (
        OutlierRow(1, "F001/Sad/000", "F001", "sad", 3.25, 1.5, True),
        OutlierRow(2, "M001/Happy/000", "M001", "happy", 1.0000004, None, False),
    )
    path = write_outliers(tmp_path / "outliers.csv", rows)
    assert path.read_text().splitlines() == [
        "rank,scan,subject,emotion,shape_score,colour_score,dropped",
        "1,F001/Sad/000,F001,sad,3.250000,1.500000,1",
        "2,M001/Happy/000,M001,happy,1.000000,,0",
    ]
    back = read_outliers(path)
    assert back[0] == rows[0] and back[1].colour_score is None and not back[1].dropped
    assert back[1].shape_score == 1.0  # as written: 6 decimals
    assert write_outliers(tmp_path / "again.csv", back).read_bytes() == path.read_bytes()


def test_outliers_reader_names_the_line(tmp_path):
    path = tmp_path / "outliers.csv"
    path.write_text("rank,scan,subject,emotion,shape_score,colour_score,dropped\n1,a,b,c,x,,0\n")
    with pytest.raises(FormatError, match=r"outliers\.csv: line 2: could not convert"):
        read_outliers(path)
    path.write_text("rank,scan\n1,a\n")
    with pytest.raises(FormatError, match="header must be"):
        read_outliers(path)


def test_failures_round_trip(tmp_path):
    rows = (("a", "landmark", "no face found"), ("b", "build", "b.ply:3: bad\nline"))
    path = write_failures(tmp_path / "failures.csv", rows)
    back = read_failures(path)
    assert back == (("a", "landmark", "no face found"), ("b", "build", "b.ply:3: bad line"))
    assert write_failures(tmp_path / "again.csv", back).read_bytes() == path.read_bytes()
    (tmp_path / "bad.csv").write_text("scan,stage,reason\na,b\n")
    with pytest.raises(FormatError, match="line 2: 2 fields"):
        read_failures(tmp_path / "bad.csv")


def test_build_models_writes_what_the_readers_read(tmp_path):
    """build_models' own files read back through their owner (a small synthetic folder)."""
    import numpy as np

    from morphable.model.build import BuildConfig, build_models
    from tests.model.test_missing_build import _folder, _population

    faces, colours = _population(np.random.default_rng(2), k=6)
    folder = _folder(tmp_path / "corr", faces, colours, [np.array([], int)] * len(faces))
    result = build_models(folder, tmp_path / "out", BuildConfig(evaluate=False, group_by="none"))
    summary = read_build_summary(tmp_path / "out" / "build.json")
    assert summary["n_faces"] == result.n_faces and summary["options"]["group_by"] is None
    ranked = read_outliers(tmp_path / "out" / "outliers.csv")
    assert [r.rank for r in ranked] == list(range(1, result.n_faces + 1))
    assert read_failures(tmp_path / "out" / "failures.csv") == result.failures
