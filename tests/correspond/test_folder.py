"""The correspondence folder's owner: every record round-trips, bad files are named."""

from __future__ import annotations

import json

import numpy as np
import pytest

from morphable.correspond.folder import (
    CorrespondFolder,
    CorrespondSummary,
    ReferenceRecord,
    RegisteredRecord,
    find_correspond_folder,
    is_correspond_folder,
    read_reference,
    read_reference_mesh,
    read_registered,
    read_registered_mesh,
    read_summary,
    write_reference,
    write_registered,
    write_summary,
)
from morphable.errors import MorphableError
from morphable.geometry import TexturedMesh
from morphable.transforms.similarity import Similarity


def _mesh(rng, n=6, textured=True):
    points = rng.normal(size=(n, 3)) * 30
    triangles = np.array([[0, 1, 2], [2, 3, 4], [3, 4, 5]])
    uv = rng.uniform(size=(n, 2)) if textured else None
    texture = rng.integers(0, 255, (8, 8, 3), dtype=np.uint8) if textured else None
    colours = rng.integers(0, 255, (n, 3), dtype=np.uint8)
    return TexturedMesh(points, triangles, uv=uv, texture=texture, colours=colours)


def _record(scan_id="S1/Happy/000", filled=(1, 4)):
    return RegisteredRecord(
        scan=scan_id,
        subject="S1",
        emotion="happy",
        source=f"/data/{scan_id}.obj",
        to_aligned=Similarity(np.eye(3), 1.25, np.array([1.0, -2.0, 3.5])),
        procrustes_distance_mm=0.75,
        vertex_coverage=4 / 6,
        texture_coverage=0.5,
        missing_landmarks=(3, 9),
        landmarks={"file": "a.pts", "sources": {"file": 68}, "snapped": [], "off_surface": [3]},
        unobserved_method="predict",
        subject_flow=True,
        landmark_prior=False,
        plausibility={"folds": 0, "spikes": 1, "plausible": True},
        filled_vertices=np.array(filled, dtype=np.int64),
        content_sha256="abc",
    )


def test_registered_record_and_mesh_round_trip(rng, tmp_path):
    mesh, record = _mesh(rng), _record()
    write_registered(tmp_path, record, mesh)
    folder = CorrespondFolder(tmp_path)
    assert folder.registered_mesh(record.scan).is_file()
    assert folder.registered_texture(record.scan).is_file()
    back = read_registered(tmp_path, record.scan)
    assert back.as_dict() == record.as_dict()
    assert back.filled_vertices.dtype == np.int64
    np.testing.assert_array_equal(
        back.to_aligned.apply(mesh.points), record.to_aligned.apply(mesh.points)
    )
    again = read_registered_mesh(tmp_path, record.scan)
    np.testing.assert_allclose(again.points, mesh.points, rtol=1e-6)
    np.testing.assert_array_equal(again.colours, mesh.colours)
    # the summary is the record without the vertex list and digest, count included
    summary = record.summary()
    assert "filled_vertices" not in summary and "content_sha256" not in summary
    assert summary["unobserved"] == {"count": 2, "method": "predict", "vertices": "filled_vertices"}


def test_reference_and_summary_round_trip(rng, tmp_path):
    mesh = _mesh(rng, textured=False)
    record = ReferenceRecord(
        warp="tps",
        refine="nicp",
        subject_flow=True,
        landmark_prior=False,
        grid={"step": 2.0},
        texture_width=64,
        cylinder={"radius": 80.0},
        mean_landmarks_aligned_mm=rng.normal(size=(5, 3)),
        mean_landmarks_uv_mm=rng.normal(size=(5, 2)),
        landmark_vertices=np.array([0, 2, 4, 5, 1]),
        gpa={"converged": True, "n_iter": 4},
        scans=("a", "b"),
        contour="slide",
        landmark_smoothing=0.01,
    )
    write_reference(tmp_path, record, mesh)
    back = read_reference(tmp_path)
    assert back.as_dict() == record.as_dict()
    assert (back.contour, back.landmark_smoothing) == ("slide", 0.01)
    # a reference.json written before the option: its 2D landmarks were taken as clicked
    old = {k: v for k, v in record.as_dict().items() if k not in ("contour", "landmark_smoothing")}
    (tmp_path / "reference.json").write_text(json.dumps(old))
    assert (read_reference(tmp_path).contour, read_reference(tmp_path).landmark_smoothing) == (
        "fixed",
        0.0,
    )
    write_reference(tmp_path, record, mesh)
    np.testing.assert_array_equal(back.mean_landmarks_aligned_mm, record.mean_landmarks_aligned_mm)
    assert read_reference_mesh(tmp_path).n_points == mesh.n_points

    summary = CorrespondSummary(
        registered=(_record("a").summary(), _record("b").summary()),
        failed={"z": "landmark file not found", "c": "degenerate"},
        implausible={"b": "folds"},
    )
    write_summary(tmp_path, summary)
    data = json.loads((tmp_path / "correspond.json").read_text())
    assert [f["scan"] for f in data["failed"]] == ["c", "z"]  # sorted
    read = read_summary(tmp_path)
    assert read.as_dict() == summary.as_dict()
    assert read.scans == ("a", "b")
    assert is_correspond_folder(tmp_path) and not is_correspond_folder(tmp_path / "x")
    assert find_correspond_folder(tmp_path / "registered" / "S1" / "a.ply").root == tmp_path
    assert find_correspond_folder(tmp_path / "reference.ply").root == tmp_path
    assert find_correspond_folder(tmp_path / "elsewhere.ply") is None


def test_an_unchanged_mesh_is_not_rewritten(rng, tmp_path):
    import os

    mesh, record = _mesh(rng), _record()
    write_registered(tmp_path, record, mesh)
    ply = CorrespondFolder(tmp_path).registered_mesh(record.scan)
    os.utime(ply, ns=(10**9, 10**9))
    write_registered(tmp_path, record, mesh)  # same digest: the mesh files stay
    assert ply.stat().st_mtime_ns == 10**9


def test_bad_files_are_named(tmp_path):
    with pytest.raises(MorphableError, match="correspond.json: file not found"):
        read_summary(tmp_path)
    (tmp_path / "correspond.json").write_text("{")
    with pytest.raises(MorphableError, match="correspond.json: unreadable JSON"):
        read_summary(tmp_path)
    (tmp_path / "reference.json").write_text(json.dumps({"warp": "tps"}))
    with pytest.raises(MorphableError, match="reference.json: bad reference record"):
        read_reference(tmp_path)
    path = CorrespondFolder(tmp_path).registered_record("a")
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"scan": "a", "to_aligned": {"scale": 1}}))
    with pytest.raises(MorphableError, match="a.json: bad to_aligned"):
        read_registered(tmp_path, "a")
