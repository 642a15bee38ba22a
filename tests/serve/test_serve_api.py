"""The ``morphable serve`` server without a browser: a real server on 127.0.0.1.

Path safety (every way out of the served folder is refused), the save endpoint (what
lands on disk, and nothing else), error answers for bad files and requests, the model
explorer's arithmetic, and the CLI.
"""

from __future__ import annotations

import base64
import http.client
import io
import json
import os
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import pytest
from PIL import Image
from scipy import stats
from serve_helpers import NO_PTS, call

from morphable.io.landmarks import read_landmarks
from morphable.landmarks.run import MANUAL_SUFFIX, is_manual, read_mesh_landmarks

SCAN = "scans/F001/Happy/000"  # ids are relative to the served folder


def raw_get(url: str, target: str, headers=None) -> tuple[int, dict | bytes]:
    """GET with the request target sent verbatim (no client-side normalisation)."""
    parts = urlsplit(url)
    connection = http.client.HTTPConnection(parts.hostname, parts.port, timeout=30)
    try:
        connection.putrequest("GET", target, skip_host=headers is not None and "Host" in headers)
        for key, value in (headers or {}).items():
            connection.putheader(key, value)
        connection.endheaders()
        response = connection.getresponse()
        body = response.read()
        kind = response.getheader("Content-Type") or ""
        return response.status, json.loads(body) if kind.startswith("application/json") else body
    finally:
        connection.close()


def snapshot(root: Path) -> dict[str, tuple[int, int]]:
    """Every file under root (links not followed) with its size and mtime."""
    out = {}
    for folder, _dirs, files in os.walk(root):
        for name in files:
            path = Path(folder) / name
            st = path.lstat()
            out[path.relative_to(root).as_posix()] = (st.st_size, st.st_mtime_ns)
    return out


def decode(data_url: str) -> np.ndarray:
    assert data_url.startswith("data:image/png;base64,")
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(data_url.split(",", 1)[1]))))


# -- path safety ------------------------------------------------------------------------------
@pytest.fixture
def outside(served_copy, tmp_path) -> tuple[Path, Path]:
    """A served copy with links pointing out of it, and the outside folder they point to."""
    out = tmp_path / "outside"
    out.mkdir()
    (out / "secret.obj").write_bytes((served_copy / f"{SCAN}.obj").read_bytes())
    (out / "secret.h5").write_bytes((served_copy / "plain.h5").read_bytes())
    (served_copy / "link.obj").symlink_to(out / "secret.obj")
    (served_copy / "linked").symlink_to(out, target_is_directory=True)
    return served_copy, out


@pytest.mark.parametrize(
    "target",
    [
        "/api/model?path=../outside/secret.h5",
        "/api/model?path=%2e%2e%2foutside%2fsecret.h5",
        "/api/model?path=%2E%2E/outside/secret.h5",
        "/api/model?path=scans/..%2f..%2foutside%2fsecret.h5",
        "/api/model?path=%2ftmp%2fsecret.h5",
        "/api/model?path=/etc/passwd",
        "/api/model?path=linked/secret.h5",
        "/api/model?path=linked%2fsecret.h5",
        "/api/model?path=scans\\..\\..\\x.h5",
        "/api/model?path=a%00b.h5",
        "/api/scan?id=../outside/secret",
        "/api/scan?id=%2e%2e%2f%2e%2e%2fetc%2fpasswd",
        "/api/scan/texture?id=/etc/passwd",
    ],
)
def test_paths_outside_the_folder_are_refused(outside, server_for, target):
    root, _ = outside
    url = server_for(root)
    status, body = raw_get(url, target)
    assert status == 403, (status, body)
    assert isinstance(body, dict) and body["error"]


def test_symlinked_files_and_folders_pointing_out_are_refused(outside, server_for):
    root, out = outside
    url = server_for(root)
    for path in ("link.obj", "linked/secret.obj"):
        status, body, _ = call(url, "/api/mesh/render", {"path": path})
        assert status == 403 and "outside the served folder" in body["error"]
    for path in ("../outside/secret.obj", str(out / "secret.obj"), "scans/../../x.obj"):
        status, body, _ = call(url, "/api/mesh/render", {"path": path})
        assert status == 403, body
    # the listing does not follow the linked folder either
    status, body, _ = call(url, "/api/meshes")
    assert status == 200 and not any(m["path"].startswith("linked/") for m in body["meshes"])


def test_a_texture_named_outside_the_folder_is_refused(outside, server_for):
    root, out = outside
    (out / "secret.png").write_bytes((root / f"{SCAN}.png").read_bytes())
    mtl = root / f"{SCAN}.mtl"
    mtl.write_text(mtl.read_text().replace("map_Kd 000.png", f"map_Kd {out / 'secret.png'}"))
    url = server_for(root)
    for status, body, _ in (
        call(url, f"/api/scan/texture?id={SCAN}"),
        call(url, "/api/mesh/render", {"path": f"{SCAN}.obj"}),
    ):
        assert status == 403 and "texture lies outside" in body["error"], body


@pytest.mark.parametrize(
    "target",
    ["/static/../app.py", "/static/..%2fapp.py", "/static/%2e%2e/api.py", "/static/nope.js",
     "/../../etc/passwd", "/static//etc/passwd"],
)  # fmt: skip
def test_static_files_are_served_by_name_only(served, server_for, target):
    url = server_for(served)
    status, body = raw_get(url, target)
    assert status == 404 and "error" in body


def test_pages_and_scripts_are_served(served, server_for):
    url = server_for(served)
    for page in ("/", "/review", "/viewer", "/explorer", "/static/review.js", "/static/style.css"):
        status, body = raw_get(url, page)
        assert status == 200 and len(body) > 100, page


def test_foreign_host_and_origin_are_refused(served, server_for):
    url = server_for(served)
    status, body = raw_get(url, "/api/info", headers={"Host": "evil.example:80"})
    assert status == 403
    status, body, _ = call(
        url, "/api/scan/save", {"id": SCAN, "points": [[1, 1]]}, headers={"Origin": "http://evil.example"}
    )
    assert status == 403 and "cross-origin" in body["error"]


# -- save endpoint ----------------------------------------------------------------------------
def test_save_writes_pts_marker_and_mesh_landmarks_only(served_copy, server_for):
    url = server_for(served_copy)
    pts = served_copy / f"{SCAN}.pts"
    before_points = read_landmarks(pts).points
    assert not is_manual(pts)
    status, scan, _ = call(url, f"/api/scan?id={SCAN}")
    assert status == 200 and len(scan["points"]) == 112 and scan["groups"][68] == "right_eye_extra"
    before = snapshot(served_copy)
    moved = before_points.copy()
    moved[30] += [7.25, -3.5]
    moved[90] += [-2.0, 1.0]
    status, body, _ = call(url, "/api/scan/save", {"id": SCAN, "points": moved.tolist()})
    assert status == 200, body
    assert body["written"] == [f"{SCAN}.pts", f"{SCAN}.pts{MANUAL_SUFFIX}",
                               f"{SCAN}.mesh.csv"]  # fmt: skip
    after = read_landmarks(pts)
    np.testing.assert_allclose(after.points, moved, atol=1e-9)
    np.testing.assert_allclose(after.points[30] - before_points[30], [7.25, -3.5], atol=1e-9)
    assert is_manual(pts)
    mesh_lm = read_mesh_landmarks(served_copy / f"{SCAN}.mesh.csv")
    assert mesh_lm.n_points == 112
    changed = {k for k, v in snapshot(served_copy).items() if before.get(k) != v}
    assert changed == {f"{SCAN}.pts", f"{SCAN}.pts.manual", f"{SCAN}.mesh.csv"}
    # the list now says corrected by hand
    status, listing, _ = call(url, "/api/scans")
    assert {s["id"]: s["manual"] for s in listing["scans"]}[SCAN] is True


def test_morphable_landmark_keeps_the_hand_corrected_file(served_copy, server_for):
    from morphable.dataset import find_scans
    from morphable.pipeline.landmark import LandmarkConfig, landmark_dataset

    url = server_for(served_copy)
    pts = served_copy / f"{SCAN}.pts"
    moved = read_landmarks(pts).points + 0.5
    assert call(url, "/api/scan/save", {"id": SCAN, "points": moved.tolist()})[0] == 200
    saved = pts.read_bytes()

    class NoDetector:  # hand-corrected scans are never detected; others fail cleanly
        def detect(self, image):
            raise RuntimeError("no detector in this test")

    data = find_scans(served_copy / "scans").select(subjects={"F001"})
    result = landmark_dataset(
        data, LandmarkConfig(scheme=112), landmarker=NoDetector(), write_report=False
    )
    by_id = {s.scan_id: s for s in result.scans}
    assert by_id["F001/Happy/000"].source == "manual" and pts.read_bytes() == saved


@pytest.mark.parametrize(
    ("points", "status", "words"),
    [
        ("short", 400, "112"),
        ("nan", 400, "finite"),
        ("outside", 400, "texture image"),
        ("notalist", 400, "list"),
    ],
)
def test_bad_saves_are_refused_and_write_nothing(served_copy, server_for, points, status, words):
    url = server_for(served_copy)
    good = read_landmarks(served_copy / f"{SCAN}.pts").points
    payload = {
        "short": good[:68].tolist(),
        "nan": [[float("nan"), 1.0]] + good[1:].tolist(),
        "outside": [[1e6, 5.0]] + good[1:].tolist(),
        "notalist": "12 13",
    }[points]
    before = snapshot(served_copy)
    code, body, _ = call(url, "/api/scan/save", {"id": SCAN, "points": payload})
    assert code == status and words in body["error"], body
    assert snapshot(served_copy) == before


def test_save_of_an_unknown_or_escaping_scan_is_refused(served_copy, server_for):
    url = server_for(served_copy)
    pts = [[10.0, 10.0]] * 68
    before = snapshot(served_copy)
    assert call(url, "/api/scan/save", {"id": "F001/Sad/000", "points": pts})[0] == 404
    assert call(url, "/api/scan/save", {"id": "../../tmp/x", "points": pts})[0] == 403
    assert call(url, "/api/scan/save", {"points": pts})[0] == 400
    assert snapshot(served_copy) == before


def test_a_scan_without_landmarks_is_listed_first_and_saved_as_new(served_copy, server_for):
    url = server_for(served_copy)
    no_pts = f"scans/{NO_PTS}"
    status, listing, _ = call(url, "/api/scans")
    first = listing["scans"][:2]  # the unreadable bad/broken.obj is a "scan" without .pts too
    assert {s["id"] for s in first} == {"bad/broken", no_pts}
    assert all(s["flagged"] and "no landmark file" in s["reasons"][0] for s in first)
    assert not any(s["flagged"] for s in listing["scans"][2:])
    status, scan, _ = call(url, f"/api/scan?id={no_pts}")
    assert status == 200 and scan["points"] is None and "no landmark file" in scan["problem"]
    points = read_landmarks(served_copy / f"{SCAN}.pts").points
    assert call(url, "/api/scan/save", {"id": no_pts, "points": points.tolist()})[0] == 200
    assert read_landmarks(served_copy / f"{no_pts}.pts").n_points == 112
    status, body, _ = call(url, "/api/scan?id=bad/broken")
    assert status == 422 and body["error"].startswith("bad/broken.obj")


def test_build_outputs_are_not_scans_to_review(served_copy, server_for):
    faces = served_copy / "out" / "faces" / "mixed"
    faces.mkdir(parents=True)
    (served_copy / "out" / "build.json").write_text("{}")
    (faces / "mean.obj").write_bytes((served_copy / f"{SCAN}.obj").read_bytes())
    url = server_for(served_copy)
    scans = [s["id"] for s in call(url, "/api/scans")[1]["scans"]]
    meshes = [m["path"] for m in call(url, "/api/meshes")[1]["meshes"]]
    assert SCAN in scans and not any(i.startswith("out/") for i in scans)
    assert "out/faces/mixed/mean.obj" in meshes


def test_the_qa_report_orders_the_list(served_copy, server_for):
    from morphable.landmarks.qa import QAEntry, write_qa_report

    entries = [
        QAEntry("F001/Neutral/000", True, ("landmark shape is an outlier",), 0.3, 9, 0, "texture"),
        QAEntry("M001/Neutral/000", False, (), 0.01, 0.0, 0, "texture"),
        QAEntry("F001/Happy/000", False, (), 0.01, -0.5, 0, "texture"),
    ]
    write_qa_report(served_copy / "scans" / "landmarks_qa.csv", entries)
    url = server_for(served_copy / "scans")
    status, listing, _ = call(url, "/api/scans")
    assert [s["id"] for s in listing["scans"]] == [e.scan_id for e in entries]
    assert listing["scans"][0]["reasons"] == ["landmark shape is an outlier"]
    assert listing["qa_source"] == "landmarks_qa.csv"


def test_serving_a_folder_above_the_scans_keeps_the_qa_order(served_copy, server_for):
    """Issue 20: `morphable landmark ROOT/scans` wrote scans/landmarks_qa.csv; serve ROOT."""
    from morphable.landmarks.qa import QAEntry, write_qa_report

    entries = [
        QAEntry("F001/Neutral/000", True, ("landmark shape is an outlier",), 0.3, 9, 0, "texture"),
        QAEntry("M001/Neutral/000", False, (), 0.01, 0.0, 0, "texture"),
        QAEntry("F001/Happy/000", False, (), 0.01, -0.5, 0, "texture"),
    ]
    write_qa_report(served_copy / "scans" / "landmarks_qa.csv", entries)
    url = server_for(served_copy)
    status, listing, _ = call(url, "/api/scans")
    ids = [s["id"] for s in listing["scans"]]
    assert status == 200 and ids[:3] == [f"scans/{e.scan_id}" for e in entries], ids
    assert listing["scans"][0]["flagged"] and not listing["scans"][1]["flagged"]
    assert listing["scans"][0]["reasons"] == ["landmark shape is an outlier"]
    assert listing["qa_source"] == "scans/landmarks_qa.csv"
    # the computed ranking (no report) differs: the report's order is the one kept
    (served_copy / "scans" / "landmarks_qa.csv").unlink()
    status, computed, _ = call(url, "/api/scans")
    assert computed["qa_source"].startswith("no landmarks_qa.csv")
    assert [s["id"] for s in computed["scans"]][:3] != ids[:3]


def test_reports_of_two_landmarked_folders_list_the_flagged_of_both_first(served_copy, server_for):
    from morphable.landmarks.qa import QAEntry, write_qa_report

    other = served_copy / "more"
    (other / "M002" / "Sad").mkdir(parents=True)
    (other / "M002" / "Sad" / "000.obj").write_bytes((served_copy / f"{SCAN}.obj").read_bytes())
    write_qa_report(served_copy / "scans" / "landmarks_qa.csv", [
        QAEntry("F001/Happy/000", False, (), 0.01, 0.0, 0, "texture"),
        QAEntry("F001/Neutral/000", False, (), 0.01, -0.5, 0, "texture"),
    ])  # fmt: skip
    write_qa_report(other / "landmarks_qa.csv", [
        QAEntry("M002/Sad/000", True, ("no landmark file",), float("nan"), float("nan"), 0, ""),
    ])  # fmt: skip
    (served_copy / "scans" / "M001" / "landmarks_qa.csv").write_bytes(b"scan_id\nx\n")
    url = server_for(served_copy)
    listing = call(url, "/api/scans")[1]
    ids = [s["id"] for s in listing["scans"]]
    assert ids[:3] == ["more/M002/Sad/000", "scans/F001/Happy/000", "scans/F001/Neutral/000"]
    assert listing["qa_source"] == (
        "more/landmarks_qa.csv, scans/landmarks_qa.csv; scans/M001/landmarks_qa.csv unreadable "
        '(scans/M001/landmarks_qa.csv: line 2: "no \'flagged\' column")'
    )
    assert "scans/M001/Neutral/000" in ids[3:]  # in no report: listed after, unflagged


# -- error answers ----------------------------------------------------------------------------
def test_bad_files_give_messages_and_the_server_goes_on(served, server_for):
    url = server_for(served)
    status, body, _ = call(url, "/api/mesh/render", {"path": "bad/broken.obj"})
    assert status == 422 and body["error"].startswith("bad/broken.obj"), body
    status, body, _ = call(url, "/api/model?path=bad/not_a_model.h5")
    assert status == 422 and "bad/not_a_model.h5" in body["error"] and "HDF5" in body["error"]
    status, body, _ = call(url, "/api/mesh/render", {"path": "scans/missing.obj"})
    assert status == 404 and "missing.obj" in body["error"]
    status, body, _ = call(url, "/api/mesh/render", {"path": "plain.h5"})
    assert status == 400 and "not a mesh file" in body["error"]
    status, body, _ = call(url, "/api/nothing")
    assert status == 404
    status, body, _ = call(url, "/api/meshes", {"x": 1})
    assert status == 405
    assert call(url, "/api/info")[0] == 200


def test_malformed_requests_get_json_errors(served, server_for):
    url = server_for(served)
    parts = urlsplit(url)
    connection = http.client.HTTPConnection(parts.hostname, parts.port, timeout=30)
    for body, kind, expected in [
        (b"{not json", "application/json", 400),
        (b"[1, 2]", "application/json", 400),
        (b"{}", "text/plain", 415),
    ]:
        connection.request("POST", "/api/model/face", body, {"Content-Type": kind})
        response = connection.getresponse()
        assert response.status == expected and "error" in json.loads(response.read())
    connection.close()
    status, body, _ = call(url, "/api/model/face", {"path": "build/model.h5", "shape": ["a"]})
    assert status == 400
    status, body, _ = call(url, "/api/model/face", {"path": "build/model.h5", "shape": [50.0]})
    assert status == 400 and "sigma" in body["error"]
    status, body, _ = call(url, "/api/model/face", {"path": "build/model.h5", "yaw": "left"})
    assert status == 400 and "yaw" in body["error"]


def test_the_served_folder_is_never_written_by_reading(served_copy, server_for):
    url = server_for(served_copy)
    before = snapshot(served_copy)
    call(url, "/api/scans")
    call(url, f"/api/scan?id={SCAN}")
    call(url, f"/api/scan/texture?id={SCAN}")
    call(url, "/api/scan/render", {"id": SCAN, "wireframe": True})
    call(url, "/api/mesh/render", {"path": f"{SCAN}.obj"})
    call(url, "/api/model/face", {"path": "build/model.h5", "shape": [1.0]})
    call(url, "/api/model/export", {"path": "build/model.h5", "format": "obj"})
    call(url, "/api/mesh/render", {"path": "bad/broken.obj"})
    assert snapshot(served_copy) == before


# -- renders and the model explorer -------------------------------------------------------------
def test_renders_are_pngs_of_the_requested_size(served, server_for):
    url = server_for(served)
    status, body, _ = call(url, "/api/scan/render", {"id": SCAN, "size": 200, "yaw": 30})
    assert status == 200 and decode(body["image"]).shape == (200, 200, 3)
    status, body, _ = call(url, "/api/mesh/render", {"path": f"{SCAN}.obj", "size": 160})
    image = decode(body["image"])
    assert image.shape == (160, 160, 3) and body["textured"] and body["landmarks"] == 112
    request = {"path": f"{SCAN}.obj", "size": 160, "wireframe": True}
    status, wire, _ = call(url, "/api/mesh/render", request)
    assert np.abs(decode(wire["image"]).astype(int) - image).mean() > 1.0
    status, texture, headers = call(url, f"/api/scan/texture?id={SCAN}")
    assert status == 200 and headers["Content-Type"] == "image/png"
    assert Image.open(io.BytesIO(texture)).size == (240, 300)


def test_model_info_emotion_directions_and_mahalanobis(served, server_for):
    from morphable.model.h5 import read_model_h5

    url = server_for(served)
    status, info, _ = call(url, "/api/model?path=build/model.h5")
    assert status == 200 and info["emotions"] == ["happy"], info
    assert "neutral model's mean" in info["emotion_note"]
    assert info["shape_components"] == 7 and len(info["shape_sigma_mm"]) == 7
    status, plain, _ = call(url, "/api/model?path=plain.h5")
    assert plain["emotions"] == [] and "no emotion labels" in plain["emotion_note"]

    status, face, _ = call(url, "/api/model/face", {"path": "build/model.h5"})
    assert face["mahalanobis"]["shape"] == {"distance": 0.0, "probability": 1.0, "k": 7}
    status, face, _ = call(url, "/api/model/face",
                           {"path": "build/model.h5", "shape": [0.0, 3.0], "colour": [4.0]})
    shape = face["mahalanobis"]["shape"]
    assert shape["distance"] == pytest.approx(3.0)
    assert shape["probability"] == pytest.approx(stats.chi2.sf(9.0, 7))
    assert face["mahalanobis"]["joint"]["distance"] == pytest.approx(5.0)

    # the happy direction: happy mean minus neutral mean, in the mixed model's components
    model = read_model_h5(served / "build" / "model.h5")
    happy = read_model_h5(served / "build" / "models" / "happy.h5")
    neutral = read_model_h5(served / "build" / "models" / "neutral.h5")
    direction = model.shape.project(happy.shape.mean) - model.shape.project(neutral.shape.mean)
    status, face, _ = call(url, "/api/model/face",
                           {"path": "build/model.h5", "emotions": {"happy": 1.0}})
    assert face["mahalanobis"]["shape"]["distance"] == pytest.approx(np.linalg.norm(direction))
    status, body, _ = call(url, "/api/model/face", {"path": "plain.h5", "emotions": {"happy": 1}})
    assert status == 400


def test_export_is_the_face_of_the_sliders(served, server_for, tmp_path):
    from morphable.io import read_mesh
    from morphable.model.h5 import read_model_h5

    url = server_for(served)
    model = read_model_h5(served / "build" / "model.h5")
    alpha = np.array([1.5, -2.0, 0.5])
    expected = model.instance(alpha, np.array([1.0]))
    for kind in ("ply", "obj"):
        status, body, headers = call(url, "/api/model/export", {
            "path": "build/model.h5", "shape": alpha.tolist(), "colour": [1.0], "format": kind,
        })  # fmt: skip
        assert status == 200 and f'filename="model_face.{kind}"' in headers["Content-Disposition"]
        target = tmp_path / f"face.{kind}"
        target.write_bytes(body)
        mesh = read_mesh(target)
        np.testing.assert_allclose(mesh.points, expected.points, atol=1e-9)
        np.testing.assert_array_equal(mesh.colours, expected.colours)
    assert call(url, "/api/model/export", {"path": "build/model.h5", "format": "stl"})[0] == 400


def test_random_samples_lie_in_the_box(served, server_for):
    url = server_for(served)
    info = call(url, "/api/model?path=build/model.h5")[1]
    status, body, _ = call(url, "/api/model/sample", {"path": "build/model.h5", "seed": 3})
    assert status == 200 and len(body["shape"]) == info["shape_components"]
    assert len(body["colour"]) == info["colour_components"]
    assert max(abs(c) for c in body["shape"] + body["colour"]) <= 3.0
    again = call(url, "/api/model/sample", {"path": "build/model.h5", "seed": 3})[1]
    assert again == body


def test_cli_serve_rejects_a_missing_folder(tmp_path, capsys):
    from morphable.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["serve", str(tmp_path / "nope")])
    assert exit_info.value.code == 1
    assert "nope: not a folder" in capsys.readouterr().err
