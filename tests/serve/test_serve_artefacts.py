"""The files of other stages that ``morphable serve`` reads (:mod:`morphable.serve.artefacts`).

Where the owning stage has a writer, each reader is checked against what it writes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from morphable.serve import artefacts

SCAN = "scans/F001/Happy/000"


def test_the_qa_order_is_read_back_from_the_landmark_stage_s_report(tmp_path):
    from morphable.landmarks.qa import QAEntry, write_qa_report

    entries = [
        QAEntry("F001/Happy/000", True, ("no landmark file",), float("nan"), float("nan"), 0, ""),
        QAEntry("M001/Sad/000", True, ("outlier", "2 points off the surface"), 0.3, 4.1, 2,
                "texture"),  # fmt: skip
        QAEntry("F001/Neutral/000", False, (), 0.01, -0.2, 0, "manual"),
    ]
    path = write_qa_report(artefacts.qa_report_path(tmp_path), entries)
    assert path == tmp_path / "landmarks_qa.csv"
    assert artefacts.read_qa_order(path) == [
        {"id": e.scan_id, "flagged": e.flagged, "reasons": list(e.reasons)} for e in entries
    ]
    write_qa_report(path, [])
    assert artefacts.read_qa_order(path) == []


@pytest.mark.parametrize(
    "content, problem",
    [
        (b"scan_id,flagged\nF001,true\n", "no 'reasons' column"),
        (b"scan_id,flagged,reasons\n\xff\xfe,true,\n", "codec can't decode"),
    ],
)
def test_a_malformed_qa_report_is_a_value_error(tmp_path, content, problem):
    path = tmp_path / "landmarks_qa.csv"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=problem):
        artefacts.read_qa_order(path)
    with pytest.raises(ValueError, match="No such file"):
        artefacts.read_qa_order(tmp_path / "missing.csv")


@pytest.mark.parametrize("mapping", ["barycentric", "nearest"])
def test_the_mesh_csv_says_the_mapping_it_was_made_with(served, tmp_path, mapping):
    from morphable.dataset import find_scans
    from morphable.io.landmarks import read_landmarks
    from morphable.landmarks.run import landmark_mesh, write_mesh_landmarks

    scan = find_scans(served)[SCAN]
    texture = read_landmarks(served / f"{SCAN}.pts")
    result = landmark_mesh(scan.load(), mapping=mapping, texture_landmarks=texture)
    path = write_mesh_landmarks(tmp_path / "000.mesh.csv", result)
    assert artefacts.mesh_landmarks_mapping(path) == mapping
    assert artefacts.mesh_landmarks_mapping(tmp_path / "none.mesh.csv") == "barycentric"


def test_the_manual_marker_is_what_the_landmark_stage_looks_for(tmp_path):
    from morphable.landmarks.run import MANUAL_SUFFIX, is_manual

    pts = tmp_path / "000.pts"
    assert not is_manual(pts)
    artefacts.mark_manual(pts.with_name(pts.name + MANUAL_SUFFIX))
    assert is_manual(pts)
    text = (tmp_path / f"000.pts{MANUAL_SUFFIX}").read_text()
    assert text.startswith("corrected by hand in `morphable serve`, 20") and text.endswith("\n")


def test_stage_outputs_are_known_by_their_records(tmp_path):
    assert not artefacts.is_stage_output(tmp_path)
    for record in ("correspond.json", "build.json"):
        folder = tmp_path / record
        folder.mkdir()
        (folder / record).write_text("{}\n")
        assert artefacts.is_stage_output(folder)


@pytest.mark.parametrize(
    "name, kind",
    [
        ("scans/F001/Happy/000.obj", "raw"),
        ("scans/F001/Happy/000.gt.ply", "truth"),
        ("corr/registered/F001/Happy/000.ply", "registered"),
        ("corr/reference.ply", "reference"),
        ("build/faces/mean.ply", "preview"),
        ("faces.obj", "raw"),
    ],
)
def test_mesh_kinds(name, kind):
    assert artefacts.mesh_kind(name) == kind


def test_the_reference_s_landmarks_are_found_from_a_registered_face(tmp_path):
    root = tmp_path
    corr = root / "out" / "corr"
    face = corr / "registered" / "F001" / "Happy" / "000.ply"
    assert artefacts.correspondence_folder(face, root) == corr
    assert artefacts.correspondence_folder(corr / "reference.ply", root) == corr
    assert artefacts.correspondence_folder(root / "scans" / "000.ply", root) is None
    # a served folder named registered is not inside a correspondence folder
    served = root / "registered"
    assert artefacts.correspondence_folder(served / "000.ply", served) is None
    record = artefacts.reference_record(corr)
    assert record == corr / "reference.json"
    corr.mkdir(parents=True)
    assert artefacts.read_reference_landmarks(record) is None  # no file
    for bad in ("{", '{"grid": 1}', '{"landmark_vertices": []}', '{"landmark_vertices": [3, -1]}',
                '{"landmark_vertices": [[1, 2]]}', '{"landmark_vertices": "x"}'):  # fmt: skip
        record.write_text(bad)
        assert artefacts.read_reference_landmarks(record) is None, bad
    record.write_text(json.dumps({"landmark_vertices": [4, 0, 17], "warp": "tps"}))
    indices = artefacts.read_reference_landmarks(record)
    np.testing.assert_array_equal(indices, [4, 0, 17])
    assert indices.dtype.kind == "i"


def test_emotion_models_are_looked_for_where_build_writes_them(tmp_path):
    (tmp_path / "models").mkdir()
    for name in ("model.h5", "other.h5", "models/happy.h5", "models/neutral.h5", "notes.txt"):
        (tmp_path / name).write_bytes(b"")
    assert artefacts.emotion_model_files(tmp_path / "model.h5") == [
        tmp_path / n for n in ("model.h5", "other.h5", "models/happy.h5", "models/neutral.h5")
    ]
    beside = artefacts.emotion_model_files(tmp_path / "models" / "happy.h5")
    assert beside == [tmp_path / "models" / n for n in ("happy.h5", "neutral.h5")] + [
        Path(tmp_path / "models").parent / "model.h5"
    ]


def test_landmark_files_beside_a_mesh_are_named_as_the_landmark_stage_names_them(served):
    from morphable.dataset import find_scans
    from morphable.landmarks.run import landmark_paths

    dataset = find_scans(served)
    scan = dataset[SCAN]
    csv_path, pts_path = artefacts.landmark_files_beside(scan.path)
    files = landmark_paths(dataset, scan, None)
    assert (csv_path, pts_path) == (files["mesh"], files["pts"])
    assert artefacts.landmark_files_beside(Path("a/000.gt.ply")) == (
        Path("a/000.gt.mesh.csv"), Path("a/000.gt.pts")
    )  # fmt: skip
