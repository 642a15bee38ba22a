"""QA ranks broken landmark sets first and writes a readable report."""

from __future__ import annotations

import csv
import json

import numpy as np

from morphable.geometry.landmarks import Landmarks
from morphable.landmarks.qa import ScanLandmarks, qa_report, shape_residuals, write_qa_report


def random_rotation(rng, dim):
    q, r = np.linalg.qr(rng.normal(size=(dim, dim)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def small_rotation(rng, dim, degrees=10.0):
    axis = rng.normal(size=3)
    angle = np.radians(rng.uniform(-degrees, degrees))
    if dim == 2:
        c, s = np.cos(angle), np.sin(angle)
        return np.array([[c, -s], [s, c]])
    k = np.cross(np.eye(3), axis / np.linalg.norm(axis))
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def batch(rng, n=20, dim=3, noise=0.01, rotate=random_rotation, scale=(0.5, 2.0)):
    """Noisy copies of a random 68-point shape whose outer eye corners are 90 apart."""
    mean = rng.normal(size=(68, dim)) * 50
    mean[36], mean[45] = 0.0, 0.0
    mean[36, 0], mean[45, 0] = -45.0, 45.0
    mean[36:48, 1] -= 60.0  # the eyes above the mouth in an image (y down)
    shapes = []
    for _ in range(n):
        s = mean + rng.normal(scale=noise * 50, size=mean.shape)
        shapes.append(rng.uniform(*scale) * s @ rotate(rng, dim).T + rng.normal(size=dim))
    return shapes


def scan_batch(rng, n=20, dim=3, noise=0.01):
    """A batch as scans in one frame and unit give it: small turns, sizes within 20 %."""
    return batch(rng, n, dim, noise, rotate=small_rotation, scale=(0.8, 1.2))


def test_residuals_ignore_similarity_transforms(rng):
    shapes = batch(rng, noise=0.0)
    residuals, mean = shape_residuals(shapes)
    np.testing.assert_allclose(residuals, 0.0, atol=1e-9)
    assert abs(np.sqrt((mean**2).sum(axis=1).mean()) - 1) < 1e-12


def test_a_corrupted_landmark_set_ranks_first(rng):
    shapes = scan_batch(rng)
    results = [
        ScanLandmarks(f"s{i:02d}", mesh_landmarks=Landmarks(s, "mesh"), source="texture")
        for i, s in enumerate(shapes)
    ]
    broken = shapes[7].copy()
    broken[36:48] = broken[36:48][::-1]  # the eyes swapped left/right
    broken[:17] += rng.normal(scale=20, size=(17, 3))  # the jaw on the wrong structure
    results[7] = ScanLandmarks("s07", mesh_landmarks=Landmarks(broken, "mesh"), source="texture")
    report = qa_report(results)
    assert report[0].scan_id == "s07" and report[0].flagged
    assert any("outlier" in r for r in report[0].reasons)
    assert report[0].robust_z > 3.5
    assert not any(e.flagged for e in report[1:])


def test_failures_and_off_surface_points_are_reported(rng):
    shapes = scan_batch(rng, dim=2)
    results = [
        ScanLandmarks(f"s{i:02d}", texture_landmarks=Landmarks(s), source="texture")
        for i, s in enumerate(shapes)
    ]
    results.append(ScanLandmarks("nofound", error="texture: no face found"))
    status = ("ok",) * 30 + ("off_surface",) * 8 + ("ok",) * 30
    results[3] = ScanLandmarks("s03", Landmarks(shapes[3]), source="texture", status=status)
    report = qa_report(results)
    assert report[0].scan_id == "nofound" and report[0].reasons == ("texture: no face found",)
    assert report[1].scan_id == "s03"
    assert "8 eye/brow/nose/lip point(s) more than" in report[1].reasons[-1]
    assert report[1].n_off_surface == 8
    # Jaw-outline points off the surface are counted but not flagged.
    jaw = ("off_surface",) * 5 + ("ok",) * 63
    results[3] = ScanLandmarks("s03", Landmarks(shapes[3]), source="texture", status=jaw)
    entry = {e.scan_id: e for e in qa_report(results)}["s03"]
    assert entry.n_off_surface == 5 and not entry.flagged


def test_small_batches_are_not_outlier_tested(rng):
    shapes = scan_batch(rng, n=3)
    shapes[0][:17] += rng.normal(scale=10, size=(17, 3))
    results = [
        ScanLandmarks(f"s{i}", mesh_landmarks=Landmarks(s, "mesh"), source="render")
        for i, s in enumerate(shapes)
    ]
    report = qa_report(results)
    assert not any(e.flagged for e in report)
    assert report[0].scan_id == "s0"  # still ranked by residual


def test_report_writers(rng, tmp_path):
    shapes = scan_batch(rng, n=6)
    results = [
        ScanLandmarks(f"s{i}", mesh_landmarks=Landmarks(s, "mesh"), source="texture")
        for i, s in enumerate(shapes)
    ]
    results.append(ScanLandmarks("bad", error="FormatError: x.obj:3: truncated"))
    report = qa_report(results)
    rows = list(csv.DictReader((write_qa_report(tmp_path / "qa.csv", report)).open()))
    assert [r["scan_id"] for r in rows] == [e.scan_id for e in report]
    assert rows[0]["flagged"] == "True" and rows[0]["residual"] == ""
    data = json.loads(write_qa_report(tmp_path / "qa.json", report).read_text())
    assert data[0]["reasons"] == ["FormatError: x.obj:3: truncated"]
    assert data[1]["residual"] is not None


def _rounded(entry):
    """``entry`` as write_qa_report stores it (numbers rounded, NaN kept)."""
    import dataclasses
    import math

    def r(value, digits):
        return value if not math.isfinite(value) else round(value, digits)

    return dataclasses.replace(
        entry,
        residual=r(entry.residual, 6),
        robust_z=r(entry.robust_z, 3),
        worst_point_mm=r(entry.worst_point_mm, 3),
        rotation_deg=r(entry.rotation_deg, 2),
        point_error_mm=tuple(r(v, 3) for v in entry.point_error_mm),
    )


def _same(a, b) -> bool:
    import dataclasses
    import math

    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if field.name == "point_error_mm":
            if len(x) != len(y) or any(not (u == v or (math.isnan(u) and math.isnan(v)))
                                       for u, v in zip(x, y, strict=True)):
                return False
        elif isinstance(x, float) and math.isnan(x):
            if not (isinstance(y, float) and math.isnan(y)):
                return False
        elif x != y:
            return False
    return True


def test_qa_report_round_trips_through_both_files(rng, tmp_path):
    """read_qa_report gives back the QAEntry records write_qa_report wrote, and writing
    them again gives the same bytes."""
    from morphable.landmarks.qa import QAEntry, read_qa_report

    shapes = scan_batch(rng, n=7)
    shapes[2] = shapes[2] + rng.normal(0, 25.0, shapes[2].shape)  # a gross one
    results = [
        ScanLandmarks(f"s{i}", mesh_landmarks=Landmarks(s, "mesh"), source="texture")
        for i, s in enumerate(shapes)
    ]
    results.append(ScanLandmarks("bad", error="texture: no face; render: no face"))
    report = qa_report(results)
    report.append(QAEntry("odd", True, ("manual check",), 0.5, 1.0, 2, "manual",
                          unit="cm", up="+z", manual=True, point_error_mm=(1.0, float("nan"))))
    for name in ("qa.json", "qa.csv"):
        written = write_qa_report(tmp_path / name, report)
        back = read_qa_report(written)
        assert [e.scan_id for e in back] == [e.scan_id for e in report]
        rewritten = write_qa_report(tmp_path / f"again-{name}", back)
        assert rewritten.read_bytes() == written.read_bytes()
        for original, read in zip(report, back, strict=True):
            expected = _rounded(original)
            if name.endswith(".csv"):  # no per-point errors; reasons joined by "; "
                import dataclasses

                expected = dataclasses.replace(
                    expected,
                    point_error_mm=(),
                    reasons=tuple(r for r in "; ".join(expected.reasons).split("; ") if r),
                )
            assert _same(expected, read), (original, read)
    failed = {e.scan_id: e for e in read_qa_report(tmp_path / "qa.json")}["bad"]
    assert failed.reasons == ("texture: no face; render: no face",)


def test_qa_report_reader_names_the_file_and_line(tmp_path):
    import pytest

    from morphable.errors import FormatError
    from morphable.landmarks.qa import read_qa_report

    bad = tmp_path / "landmarks_qa.csv"
    bad.write_text("scan_id,flagged,reasons\na,True,x\nb,maybe,\n")
    with pytest.raises(FormatError, match=r"landmarks_qa\.csv.*line 3.*flagged"):
        read_qa_report(bad)
    bad.write_text("scan_id,reasons\na,x\n")
    with pytest.raises(FormatError, match="flagged"):
        read_qa_report(bad)
    short = tmp_path / "short.csv"  # only the required columns: the rest are defaults
    short.write_text("scan_id,flagged,reasons\nS1,True,eyes off; nose off\nS2,False,\n")
    entries = read_qa_report(short)
    assert entries[0].reasons == ("eyes off", "nose off") and not entries[1].flagged
    (tmp_path / "x.json").write_text('{"scan_id": "a"}')
    with pytest.raises(FormatError, match="list"):
        read_qa_report(tmp_path / "x.json")


def test_the_chin_is_held_to_the_inner_points_gross_limit_the_sliding_contour_is_not(rng):
    from morphable.landmarks.qa import (
        GROSS_ERROR_MM,
        JAW_END_GROSS_ERROR_MM,
        JAW_GROSS_ERROR_MM,
        gross_thresholds,
    )

    limit = gross_thresholds(68)
    assert set(limit[5:12]) == {GROSS_ERROR_MM} and set(limit[17:]) == {GROSS_ERROR_MM}
    assert set(limit[[2, 3, 4, 12, 13, 14]]) == {JAW_GROSS_ERROR_MM}
    assert set(limit[[0, 1, 15, 16]]) == {JAW_END_GROSS_ERROR_MM}
    shapes = scan_batch(rng, n=20, noise=0.002)
    direction = np.array([0.0, 1.0, 0.0])
    chin, contour = shapes[4].copy(), shapes[9].copy()
    chin[8] += 25.0 * direction  # the chin point on the neck
    contour[3] += 25.0 * direction  # a cheek outline point, within what yaw moves it
    shapes[4], shapes[9] = chin, contour
    results = [
        ScanLandmarks(f"s{i:02d}", mesh_landmarks=Landmarks(s, "mesh"), source="texture")
        for i, s in enumerate(shapes)
    ]
    report = {e.scan_id: e for e in qa_report(results)}
    assert any(r.startswith("gross error: point 8 ") for r in report["s04"].reasons)
    assert not any(r.startswith("gross error") for r in report["s09"].reasons)
