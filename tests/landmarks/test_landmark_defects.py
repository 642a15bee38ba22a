"""Regression tests for the landmark defects of issue 20 (and issue 18.4's QA)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_landmark_run import TEX_H, TEX_W, FakeLandmarker, face_mesh

from morphable.dataset import Dataset, find_scans
from morphable.geometry.landmarks import Landmarks
from morphable.geometry.mesh import TexturedMesh
from morphable.io import write_mesh
from morphable.io.landmarks import write_landmarks
from morphable.landmarks.qa import ScanLandmarks, qa_report
from morphable.landmarks.run import MANUAL_SUFFIX, printable
from morphable.pipeline.landmark import LandmarkConfig, landmark_dataset


def face_points(width: float, height: float, *, flip: bool = False) -> np.ndarray:
    """A face-like 68-point configuration inside a width x height image (y down)."""
    rng = np.random.default_rng(3)
    cx, cy = width / 2, height / 2
    pts = np.empty((68, 2))
    t = np.linspace(-1.2, 1.2, 17)
    pts[:17] = np.column_stack([cx + 0.4 * width * np.sin(t), cy + 0.35 * height * np.cos(t)])
    pts[17:27] = np.column_stack([np.linspace(cx - 0.3 * width, cx + 0.3 * width, 10),
                                  np.full(10, cy - 0.25 * height)])
    pts[27:36] = np.column_stack([np.full(9, cx), np.linspace(cy - 0.15 * height, cy, 9)])
    pts[36:48] = np.column_stack([cx + np.tile(np.linspace(-0.3, 0.3, 6), 2) * width,
                                  np.full(12, cy - 0.15 * height)])
    pts[48:68] = np.column_stack([cx + np.linspace(-0.15, 0.15, 20) * width,
                                  np.full(20, cy + 0.15 * height)])
    pts[36, 0], pts[45, 0] = cx - 0.3 * width, cx + 0.3 * width  # outer eye corners
    pts[30] = cx, cy  # the nose tip, on the mesh's bump
    pts += rng.normal(scale=0.3, size=pts.shape)
    if flip:
        pts[:, 1] = height - 1 - pts[:, 1]
    return pts


def manual(path: Path, points: np.ndarray) -> None:
    write_landmarks(path, Landmarks(points))
    path.with_name(path.name + MANUAL_SUFFIX).write_text("")


@pytest.fixture
def six_scans(tmp_path: Path) -> Path:
    root = tmp_path / "scans"
    for k in range(6):
        write_mesh(root / f"S{k}" / "000.obj", face_mesh(bump=20.0 + k))
    return root


def test_collinear_hand_marked_points_outside_the_image_give_a_report(six_scans):
    """Issue 20: a traceback from qa.shape_residuals -> procrustes, and no QA report."""
    line = np.column_stack([np.linspace(-500, -100, 68), np.linspace(-500, -100, 68)])
    manual(six_scans / "S0" / "000.pts", line)
    result = landmark_dataset(find_scans(six_scans), landmarker=FakeLandmarker())
    assert len(result.report_paths) == 2 and all(p.is_file() for p in result.report_paths)
    first = result.qa[0]
    assert first.scan_id == "S0/000" and first.flagged
    assert any("degenerate" in r for r in first.reasons)


def test_a_five_point_hand_marked_file_is_a_failure_not_landmarked(six_scans):
    """Issue 20: a 5-point manual .pts was counted as landmarked and not flagged."""
    pts = six_scans / "S1" / "000.pts"
    manual(pts, face_points(TEX_W, TEX_H)[:5])
    stale = six_scans / "S1" / "000.mesh.csv"
    stale.write_text("x,y,z\n0,0,0\n")
    result = landmark_dataset(find_scans(six_scans), landmarker=FakeLandmarker())
    assert result.n_landmarked == 5
    (failed,) = result.failed
    assert failed.scan_id == "S1/000" and "5 points" in failed.error
    assert result.qa[0].scan_id == "S1/000" and result.qa[0].severity == 0
    assert pts.read_text().count("\n") == 9  # the hand-marked file is kept as it was
    assert not stale.exists()  # derived from it: removed, so it is not used


def test_an_upside_down_file_is_flagged_first(six_scans):
    """Issue 20: an upside-down 68-point file passed with exit 0."""
    for k in range(6):
        manual(six_scans / f"S{k}" / "000.pts", face_points(TEX_W, TEX_H, flip=k == 4))
    result = landmark_dataset(find_scans(six_scans), landmarker=FakeLandmarker())
    assert result.n_landmarked == 6
    first = result.qa[0]
    assert first.scan_id == "S4/000" and first.severity == 1
    assert any("upside down" in r for r in first.reasons)
    assert not any(e.flagged for e in result.qa[1:])


def test_points_within_snapping_tolerance_are_not_flagged(rng):
    """Issue 20: 7-8 of 9 clean scans flagged for one point just off the surface."""
    shapes = [face_points(TEX_W, TEX_H) + rng.normal(scale=0.5, size=(68, 2)) for _ in range(9)]
    status = ["ok"] * 68
    status[40] = "off_surface"  # an eye point
    near = ScanLandmarks("near", Landmarks(shapes[0]), source="texture", status=tuple(status),
                         distance_px=tuple(2.0 if i == 40 else 0.0 for i in range(68)))
    results = [near] + [
        ScanLandmarks(f"s{i}", Landmarks(s), source="texture") for i, s in enumerate(shapes[1:])
    ]
    assert not any(e.flagged for e in qa_report(results))
    status[36:40] = ["off_surface"] * 4
    far = ScanLandmarks("far", Landmarks(shapes[0]), source="texture", status=tuple(status),
                        distance_px=(9.0,) * 68)
    entry = {e.scan_id: e for e in qa_report([far] + results[1:])}["far"]
    assert entry.flagged and "5 eye/brow/nose/lip point(s) more than 3 px" in entry.reasons[0]


def test_robust_z_has_a_sane_floor():
    """Issue 18: the QA robust z-score could print 28 million (identical shapes)."""
    base = face_points(TEX_W, TEX_H)
    results = [ScanLandmarks(f"s{i}", Landmarks(base), source="texture") for i in range(8)]
    moved = base.copy()
    moved[8] += 0.5
    results.append(ScanLandmarks("moved", Landmarks(moved), source="texture"))
    z = {e.scan_id: e.robust_z for e in qa_report(results)}
    assert 0 < z["moved"] < 100 and all(abs(v) < 1e-6 for k, v in z.items() if k != "moved")


def test_a_partial_run_merges_into_the_existing_report(six_scans):
    """Issue 20: build overwrote landmarks_qa.csv/.json with only the scans it landmarked."""
    dataset = find_scans(six_scans)
    landmark_dataset(dataset, landmarker=FakeLandmarker())
    part = Dataset(dataset.root, dataset.layout, dataset.scans[:2])
    result = landmark_dataset(part, landmarker=FakeLandmarker())
    rows = json.loads((six_scans / "landmarks_qa.json").read_text())
    assert sorted(r["scan_id"] for r in rows) == sorted(s.id for s in dataset)
    assert len(result.qa) == 6 and len(result.scans) == 2


def test_untextured_scans_get_mesh_landmarks_and_a_frame(tmp_path):
    """Issue 20: untextured scans were 'landmarked' with only a .mesh.csv and no word."""
    root = tmp_path / "plain"
    base = face_mesh()
    for k in range(2):
        write_mesh(root / f"P{k}" / "000.obj", TexturedMesh(base.points, base.triangles))
    result = landmark_dataset(
        find_scans(root), LandmarkConfig(up=(0.0, 1.0, 0.0)), landmarker=FakeLandmarker()
    )
    assert result.n_landmarked == 2 and result.n_mesh_only == 2
    for scan in result.scans:
        names = sorted(p.name for p in scan.files)
        assert names == ["000.frame.json", "000.mesh.csv"]
        frame = json.loads((root / scan.scan_id).with_suffix(".frame.json").read_text())
        assert frame["frame"]["unit"] == "mm" and frame["coordinates"] == "mm, scan frame"


def test_messages_lose_binary_bytes():
    text = "a.obj:1: unknown OBJ statement '\x00\x97\ufffd\ufffdq\\x03\\x9d'"
    clean = printable(text)
    assert clean.isascii() and clean.isprintable() and "\\x" not in clean
    assert clean.startswith("a.obj:1: unknown OBJ statement '")
    assert len(printable("x" * 1000)) <= 240
