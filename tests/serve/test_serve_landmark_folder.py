"""``morphable serve PATH --landmarks DIR``: the review on the layout of ``landmark --out DIR``.

A round trip through the real commands: ``morphable landmark SCANS --out DIR`` (its
detector replaced by the scans' ground truth), the review's answers and save, then
``morphable landmark`` again, which must keep the hand-corrected points. Also: the
landmark folder is guarded like the served one, and its real path is never sent.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from serve_helpers import NO_PTS, SCANS, call

from morphable.io.landmarks import read_landmarks
from morphable.landmarks.detect import NO_FACE, DetectionResult
from morphable.landmarks.run import MANUAL_SUFFIX, is_manual, read_mesh_landmarks

SCAN = "F001/Happy/000"  # ids are relative to the served folder, here the dataset itself
LABEL = "<landmarks>"


class TruthLandmarker:
    """Finds the scan's true 68 points in its texture image (by content); nothing else."""

    def __init__(self, scans: Path):
        from morphable.io import read_mesh

        self.truth = {}
        for scan_id in SCANS:
            mesh = read_mesh(scans / f"{scan_id}.obj")
            points = read_landmarks(scans / f"{scan_id}.gt.pts").points[:68]
            self.truth[mesh.texture.tobytes()] = points

    def detect(self, image):
        from morphable.geometry import Landmarks

        points = self.truth.get(np.ascontiguousarray(image).tobytes())
        if points is None:
            return DetectionResult(None, float("nan"), None, NO_FACE)
        h, w = image.shape[:2]
        return DetectionResult(Landmarks(points, "image"), 1.0, (0, 0, w - 1, h - 1), "", 0, 1)


def snapshot(root: Path) -> dict[str, tuple[int, int]]:
    out = {}
    for folder, _dirs, files in os.walk(root):
        for name in files:
            st = (Path(folder) / name).lstat()
            out[(Path(folder) / name).relative_to(root).as_posix()] = (st.st_size, st.st_mtime_ns)
    return out


def run_landmark(scans: Path, out: Path, monkeypatch) -> None:
    """``morphable landmark SCANS --out OUT`` through the CLI, with :class:`TruthLandmarker`."""
    from morphable.cli import main

    detector = TruthLandmarker(scans)
    monkeypatch.setattr("morphable.pipeline.landmark.default_landmarker", lambda: detector)
    try:
        main(["landmark", str(scans), "--out", str(out)])
    except SystemExit as exit_info:  # typer exits 0 on success
        assert not exit_info.code, exit_info.code


@pytest.fixture
def layout(served_copy, tmp_path, monkeypatch) -> tuple[Path, Path]:
    """``(scans, lm)``: the served dataset and its ``landmark --out lm`` folder, outside it.

    The scans keep their 112-point ``.pts`` beside them; ``lm`` holds 68-point ones, so
    an answer with 68 points came from ``lm``.
    """
    scans, lm = served_copy / "scans", tmp_path / "elsewhere" / "lm"
    run_landmark(scans, lm, monkeypatch)
    assert (lm / "landmarks_qa.csv").is_file() and (lm / f"{SCAN}.pts").is_file()
    return scans, lm


def test_round_trip_with_morphable_landmark_out(layout, server_for, monkeypatch):
    scans, lm = layout
    url = server_for(scans, landmarks=lm)
    status, info, _ = call(url, "/api/info")
    assert status == 200 and info["landmarks"] == "lm" and info["n_scans"] == 3

    # the list: the QA order of lm/landmarks_qa.csv, landmark files found in lm
    with (lm / "landmarks_qa.csv").open(encoding="utf-8") as handle:
        qa_order = [line.split(",")[0] for line in handle.read().splitlines()[1:]]
    status, listing, _ = call(url, "/api/scans")
    assert status == 200 and listing["qa_source"] == f"{LABEL}/landmarks_qa.csv"
    assert [s["id"] for s in listing["scans"]] == qa_order
    assert all(s["has_pts"] and not s["manual"] for s in listing["scans"])

    # one scan: lm's 68 points, not the 112 beside the scan
    status, scan, _ = call(url, f"/api/scan?id={SCAN}")
    assert status == 200 and scan["pts"] == f"{LABEL}/{SCAN}.pts" and not scan["manual"]
    np.testing.assert_allclose(scan["points"], read_landmarks(lm / f"{SCAN}.pts").points)
    assert read_landmarks(scans / f"{SCAN}.pts").n_points == 112

    # save: lm's three files change, nothing under the served folder
    moved = np.array(scan["points"])
    moved[30] += [6.5, -4.0]
    before_scans, before_lm = snapshot(scans), snapshot(lm)
    status, body, _ = call(url, "/api/scan/save", {"id": SCAN, "points": moved.tolist()})
    assert status == 200, body
    assert body["written"] == [f"{LABEL}/{SCAN}.pts", f"{LABEL}/{SCAN}.pts{MANUAL_SUFFIX}",
                               f"{LABEL}/{SCAN}.mesh.csv"]  # fmt: skip
    assert snapshot(scans) == before_scans
    changed = {k for k, v in snapshot(lm).items() if before_lm.get(k) != v}
    assert changed == {f"{SCAN}.pts", f"{SCAN}.pts{MANUAL_SUFFIX}", f"{SCAN}.mesh.csv"}
    np.testing.assert_allclose(read_landmarks(lm / f"{SCAN}.pts").points, moved, atol=1e-9)
    assert is_manual(lm / f"{SCAN}.pts")
    assert {s["id"]: s["manual"] for s in call(url, "/api/scans")[1]["scans"]}[SCAN]
    assert call(url, f"/api/scan?id={SCAN}")[1]["manual"] is True
    served_mesh_csv = (lm / f"{SCAN}.mesh.csv").read_text()

    # the mesh viewer takes the scan's landmarks from lm too
    status, view, _ = call(url, "/api/mesh/render", {"path": f"{SCAN}.obj", "size": 96})
    assert status == 200 and view["landmarks"] == 68, view
    assert view["landmarks_source"] == f"{LABEL}/{SCAN}.mesh.csv"

    # morphable landmark again: the corrected .pts is kept and used (source manual)
    saved, before_lm = (lm / f"{SCAN}.pts").read_bytes(), snapshot(lm)
    run_landmark(scans, lm, monkeypatch)
    assert (lm / f"{SCAN}.pts").read_bytes() == saved and is_manual(lm / f"{SCAN}.pts")
    rewritten = {k for k, v in snapshot(lm).items() if before_lm.get(k) != v}
    assert "F001/Neutral/000.pts" in rewritten and f"{SCAN}.pts" not in rewritten  # it ran
    rows = (lm / f"{SCAN}.mesh.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert {row.split(",")[header.index("source")] for row in rows[1:]} == {"manual"}
    assert (lm / f"{SCAN}.mesh.csv").read_text() == served_mesh_csv  # the same mapping
    assert read_mesh_landmarks(lm / f"{SCAN}.mesh.csv").n_points == 68


def test_reading_writes_nothing_in_either_folder(layout, server_for):
    scans, lm = layout
    url = server_for(scans, landmarks=lm)
    before = snapshot(scans), snapshot(lm)
    for path, body in (
        ("/api/info", None),
        ("/api/scans", None),
        (f"/api/scan?id={SCAN}", None),
        (f"/api/scan/texture?id={SCAN}", None),
        ("/api/scan/render", {"id": SCAN, "size": 64, "wireframe": True}),
        ("/api/mesh/render", {"path": f"{SCAN}.obj", "size": 64}),
    ):
        assert call(url, path, body)[0] == 200, path
    assert (snapshot(scans), snapshot(lm)) == before


def test_a_new_landmark_file_is_created_in_the_folder(layout, server_for):
    scans, lm = layout
    for path in lm.joinpath(*NO_PTS.split("/")).parent.glob("000.*"):
        path.unlink()  # as if detection had failed on that scan
    url = server_for(scans, landmarks=lm)
    status, scan, _ = call(url, f"/api/scan?id={NO_PTS}")
    assert status == 200 and scan["points"] is None
    assert scan["problem"].startswith(f"{LABEL}/{NO_PTS}.pts: no landmark file yet")
    assert "--out DIR" in scan["problem"]
    rows = {s["id"]: s for s in call(url, "/api/scans")[1]["scans"]}
    assert not rows[NO_PTS]["has_pts"] and rows[SCAN]["has_pts"]
    points = read_landmarks(lm / f"{SCAN}.pts").points
    status, body, _ = call(url, "/api/scan/save", {"id": NO_PTS, "points": points.tolist()})
    assert status == 200 and body["written"][0] == f"{LABEL}/{NO_PTS}.pts"
    assert read_landmarks(lm / f"{NO_PTS}.pts").n_points == 68
    assert not (scans / f"{NO_PTS}.pts").exists()


def test_without_a_qa_report_the_folder_s_pts_are_ranked(layout, server_for):
    scans, lm = layout
    (lm / "landmarks_qa.csv").unlink()
    url = server_for(scans, landmarks=lm)
    status, listing, _ = call(url, "/api/scans")
    assert status == 200 and listing["qa_source"].startswith(f"no {LABEL}/landmarks_qa.csv")
    assert {s["id"] for s in listing["scans"]} == set(SCANS)
    assert all(s["has_pts"] for s in listing["scans"])


def test_scan_ids_that_match_nothing_in_the_folder_are_pointed_out(layout, server_for):
    scans, lm = layout
    url = server_for(scans.parent, landmarks=lm)  # the parent: ids are scans/F001/...
    status, listing, _ = call(url, "/api/scans")
    assert status == 200 and not any(s["has_pts"] for s in listing["scans"])
    assert "serve the folder given to `morphable landmark" in listing["qa_source"]


def test_the_landmark_folder_s_path_is_never_sent(layout, server_for):
    scans, lm = layout
    (lm / "F001" / "Neutral" / "000.pts").write_text("version: 1\nn_points: 3\n{\n1 2\n}\n")
    url = server_for(scans, landmarks=lm)
    answers = [
        call(url, "/api/info"),
        call(url, "/api/scans"),
        call(url, "/api/scan?id=F001/Neutral/000"),
        call(url, "/api/scan/render", {"id": "F001/Neutral/000", "size": 64}),
        call(url, "/api/mesh/render", {"path": "F001/Neutral/000.obj", "size": 64}),
        call(url, f"/api/scan?id={SCAN}"),
        call(url, "/api/scan/save", {"id": SCAN, "points": [[1.0, 1.0]] * 5}),
    ]
    problem = answers[2][1]["problem"]
    assert problem.startswith(f"{LABEL}/F001/Neutral/000.pts"), problem
    assert answers[3][0] == 422 and answers[3][1]["error"].startswith(f"{LABEL}/F001/Neutral")
    assert answers[6][0] == 400 and f"{LABEL}/{SCAN}.pts holds 68" in answers[6][1]["error"]
    for _status, body, _ in answers:
        text = json.dumps(body)
        assert str(lm) not in text and str(lm.parent) not in text, text[:300]


def test_links_out_of_the_landmark_folder_are_refused(layout, server_for, tmp_path):
    scans, lm = layout
    outside = tmp_path / "outside"
    (lm / "F001").rename(outside)
    (lm / "F001").symlink_to(outside, target_is_directory=True)
    qa = lm / "landmarks_qa.csv"
    qa.rename(outside / "qa.csv")
    qa.symlink_to(outside / "qa.csv")
    before = snapshot(outside)
    url = server_for(scans, landmarks=lm)
    points = read_landmarks(outside / "Happy" / "000.pts").points.tolist()
    for status, body, _ in (
        call(url, f"/api/scan?id={SCAN}"),
        call(url, "/api/scan/render", {"id": SCAN, "size": 64}),
        call(url, "/api/scan/save", {"id": SCAN, "points": points}),
    ):
        assert status == 403 and "outside the landmark folder" in body["error"], body
    assert snapshot(outside) == before
    # the scans of the other subject are still served; the linked QA report is not read
    status, scan, _ = call(url, "/api/scan?id=M001/Neutral/000")
    assert status == 200 and scan["points"] is not None
    (lm / "F001").unlink()
    status, listing, _ = call(url, "/api/scans")
    assert status == 200 and "leads outside the landmark folder" in listing["qa_source"]


def test_cli_serve_rejects_a_missing_landmark_folder(served, tmp_path, capsys):
    from morphable.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["serve", str(served), "--landmarks", str(tmp_path / "nope")])
    assert exit_info.value.code == 1
    assert "nope: landmark folder is not a folder" in capsys.readouterr().err
