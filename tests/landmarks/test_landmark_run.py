"""landmark_mesh and the landmark stage (morphable.pipeline.landmark): files written,
hand corrections kept, bad scans survived, fallback."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from morphable.dataset import find_scans
from morphable.geometry.landmarks import Landmarks
from morphable.geometry.mesh import TexturedMesh
from morphable.io import write_mesh
from morphable.io.landmarks import read_landmarks, write_landmarks
from morphable.landmarks.detect import NO_FACE, DetectionResult
from morphable.landmarks.qa import NOSE_TIP_MM
from morphable.landmarks.render import map_to_surface, render_frontal
from morphable.landmarks.run import (
    RETRY_GAIN,
    RETRY_YAWS_DEG,
    is_manual,
    landmark_mesh,
    read_mesh_landmarks,
)
from morphable.landmarks.texture_to_mesh import texture_to_mesh
from morphable.pipeline.landmark import LandmarkConfig, landmark_dataset

TEX_W, TEX_H = 96, 128


def face_mesh(n: int = 16, bump: float = 30.0) -> TexturedMesh:
    xs = np.linspace(-60.0, 60.0, n + 1)
    ys = np.linspace(-80.0, 80.0, n + 1)
    gx, gy = np.meshgrid(xs, ys)
    gz = bump * np.exp(-(gx**2 + gy**2) / 3000) + 20.0 * np.exp(-(gx**2 + gy**2) / 150)  # + nose
    points = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])
    cols = n + 1
    tris = []
    for r in range(n):
        for c in range(n):
            a, b, d, e = r * cols + c, r * cols + c + 1, (r + 1) * cols + c, (r + 1) * cols + c + 1
            tris += [[a, b, e], [a, e, d]]
    uv = np.column_stack([(gx.ravel() + 60) / 120, (gy.ravel() + 80) / 160])
    texture = np.full((TEX_H, TEX_W, 3), 180, np.uint8)
    return TexturedMesh(points, np.array(tris), uv, texture=texture)


def grid_68(width: int, height: int, shift: float = 0.0) -> np.ndarray:
    """A 'face' of 68 points in a ``width`` x ``height`` image: a grid, with the nose tip
    (30) at the centre, where the bump of :func:`face_mesh` is in the texture and in a
    render."""
    u = np.linspace(0.2, 0.8, 17)
    v = np.linspace(0.2, 0.8, 4)
    gu, gv = np.meshgrid(u, v)
    points = np.column_stack([gu.ravel() * width + shift, gv.ravel() * height])
    points[30] = [0.5 * width + shift, 0.5 * height]
    return points


class FakeLandmarker:
    """Finds a 'face' (a fixed grid of 68 points) in images of chosen sizes only."""

    def __init__(self, find_in=lambda image: True):
        self.find_in = find_in
        self.calls = []

    def face_score(self, image, *, upsample=1):
        return 1.5 if self.find_in(image) else -np.inf

    def detect(self, image):
        self.calls.append(image.shape)
        if not self.find_in(image):
            return DetectionResult(None, float("nan"), None, NO_FACE)
        h, w = image.shape[:2]
        return DetectionResult(Landmarks(grid_68(w, h)), 1.5, (0, 0, w - 1, h - 1), "", 0, 1)


@pytest.fixture
def dataset_root(tmp_path: Path) -> Path:
    root = tmp_path / "scans"
    write_mesh(root / "A" / "000.obj", face_mesh())
    write_mesh(root / "B" / "000.obj", face_mesh(bump=20.0))
    bad = root / "C" / "000.obj"
    bad.parent.mkdir(parents=True)
    bad.write_text("v 0 0 0\nf 1 2 3\n")  # face indexes missing vertices
    return root


def test_run_writes_files_and_survives_a_bad_scan(dataset_root, tmp_path):
    dataset = find_scans(dataset_root)
    out = tmp_path / "out"
    seen = []
    result = landmark_dataset(
        dataset, out=out, landmarker=FakeLandmarker(), progress=lambda *a: seen.append(a)
    )
    assert [s[0] for s in seen] == [1, 2, 3] and seen[-1][1] == 3
    assert result.n_landmarked == 2
    (bad,) = result.failed
    assert bad.scan_id == "C/000" and "000.obj" in bad.error
    # The QA report lists the failure first, with its error.
    assert result.qa[0].scan_id == "C/000" and result.qa[0].flagged
    assert {p.name for p in result.report_paths} == {"landmarks_qa.csv", "landmarks_qa.json"}
    assert "C/000" in (out / "landmarks_qa.csv").read_text()
    for scan_id in ("A/000", "B/000"):
        pts = out / f"{scan_id}.pts"
        texture_lm = read_landmarks(pts)
        np.testing.assert_allclose(texture_lm.points, grid_68(TEX_W, TEX_H), atol=1e-9)
        # 1-based on disk: the first point's x is written plus one.
        first = [line for line in pts.read_text().splitlines() if line[:1].isdigit()][0]
        assert float(first.split()[0]) == pytest.approx(grid_68(TEX_W, TEX_H)[0, 0] + 1)
        mesh = dataset[scan_id].load()
        expected = texture_to_mesh(mesh, texture_lm).landmarks.points
        np.testing.assert_allclose(
            read_mesh_landmarks(out / f"{scan_id}.mesh.csv").points, expected, atol=1e-9
        )
        assert read_landmarks(out / f"{scan_id}.mesh.csv").space == "mesh"
    assert not (out / "C" / "000.pts").exists()
    assert not (dataset_root / "A" / "000.pts").exists()  # nothing beside the scans


def test_run_never_overwrites_a_hand_corrected_file(dataset_root):
    dataset = find_scans(dataset_root)
    pts = dataset_root / "A" / "000.pts"
    corrected = Landmarks(grid_68(TEX_W, TEX_H, shift=3.25))
    write_landmarks(pts, corrected)
    pts.with_name("000.pts.manual").write_text("")
    before = pts.read_bytes()
    assert is_manual(pts)
    nearest = LandmarkConfig(mapping="nearest")
    result = landmark_dataset(dataset, nearest, landmarker=FakeLandmarker())
    assert pts.read_bytes() == before  # untouched
    by_id = {s.scan_id: s for s in result.scans}
    assert by_id["A/000"].source == "manual" and pts not in by_id["A/000"].files
    # The mesh landmarks are derived from the corrected points.
    mesh = dataset["A/000"].load()
    expected = texture_to_mesh(mesh, corrected, method="nearest").landmarks
    got = read_mesh_landmarks(dataset_root / "A" / "000.mesh.csv")
    np.testing.assert_allclose(got.points, expected.points)
    np.testing.assert_array_equal(got.vertex_indices, expected.vertex_indices)
    # The other scan got fresh automatic landmarks beside it.
    assert by_id["B/000"].source == "texture"
    assert (dataset_root / "B" / "000.pts").is_file()


def test_a_manual_marker_without_its_file_is_an_error_not_a_crash(dataset_root):
    (dataset_root / "A" / "000.pts.manual").write_text("")
    result = landmark_dataset(find_scans(dataset_root), landmarker=FakeLandmarker())
    by_id = {s.scan_id: s for s in result.scans}
    assert not by_id["A/000"].ok and "corrected by hand" in by_id["A/000"].error
    assert by_id["B/000"].ok


def test_scheme_112_and_render_fallback():
    mesh = face_mesh()
    # No face in the (small) texture; a face in the larger render.
    landmarker = FakeLandmarker(find_in=lambda image: image.shape[0] > TEX_H)
    # The fake's grid of points has no eyes above a mouth: give the up direction.
    result = landmark_mesh(
        mesh, scheme=112, landmarker=landmarker, render_size=300, up=np.array([0.0, 1.0, 0.0])
    )
    assert result.frame.up_source == "given" and result.frame.unit == "mm"
    # texture, the orientation search's best render, the upright render
    assert result.source == "render" and len(landmarker.calls) == 3
    assert result.mesh_landmarks.n_points == 112 and result.texture_landmarks.n_points == 112
    view = render_frontal(mesh, size=300)
    h, w = view.image.shape[:2]
    from morphable.landmarks.schemes import propose_112

    render_points = propose_112(Landmarks(grid_68(w, h))).points
    surface = map_to_surface(view, mesh, render_points)
    np.testing.assert_allclose(result.mesh_landmarks.points, surface.points)
    # The texture landmarks are the render points' texture pixels, and map back to
    # the same surface points.
    back = texture_to_mesh(mesh, result.texture_landmarks)
    np.testing.assert_allclose(back.landmarks.points, result.mesh_landmarks.points, atol=1e-9)


class OffNoseLandmarker(FakeLandmarker):
    """The grid 'face' everywhere, but in the texture its nose tip is ``shift`` px to the
    side of the mesh's nose (a face found and placed wrong), in renders ``render_shift``
    px."""

    def __init__(self, shift: float, render_shift: float = 0.0):
        super().__init__()
        self.shift, self.render_shift = shift, render_shift

    def detect(self, image):
        found = super().detect(image)
        points = found.landmarks.points.copy()
        in_texture = image.shape[:2] == (TEX_H, TEX_W)
        points[30, 0] += self.shift if in_texture else self.render_shift
        return replace(found, landmarks=Landmarks(points))


def _apex_distance(result) -> float:
    """mm from the landmarks' nose tip to :func:`face_mesh`'s nose apex."""
    mesh = face_mesh()
    apex = mesh.points[np.argmax(mesh.points[:, 2])]
    return float(np.linalg.norm(result.mesh_landmarks.points[30] - apex))


def test_a_texture_face_off_the_scan_s_nose_is_checked_against_turned_renders():
    landmarker = OffNoseLandmarker(shift=20.0)  # 20 px of a 96 px texture: 25 mm
    result = landmark_mesh(face_mesh(), landmarker=landmarker, up=np.array([0.0, 1.0, 0.0]))
    # texture, then one render per turn
    assert len(landmarker.calls) == 1 + len(RETRY_YAWS_DEG)
    assert result.source == "render" and result.view.startswith("render ")
    assert "texture detection's nose tip 2" in result.note and f"kept {result.view}" in result.note
    assert _apex_distance(result) < NOSE_TIP_MM
    # the kept render's texture pixels are what the .pts will hold, and map back onto it
    back = texture_to_mesh(face_mesh(), result.texture_landmarks)
    np.testing.assert_allclose(back.landmarks.points, result.mesh_landmarks.points, atol=1e-6)


def test_a_render_replaces_the_texture_only_for_a_clear_gain():
    # texture 9.8 mm off the nose, the frontal render 6.8 mm: within the limit, but not
    # half the texture's offset, so the texture stays (and says what was tried)
    result = landmark_mesh(
        face_mesh(), landmarker=OffNoseLandmarker(5.0, 16.0), up=np.array([0.0, 1.0, 0.0])
    )
    assert result.view == "texture" and "kept texture" in result.note
    assert "render +0 deg 6.8 mm" in result.note and "texture 9.8 mm" in result.note
    assert RETRY_GAIN == 0.5
    # the same texture against a render on the nose: replaced
    result = landmark_mesh(
        face_mesh(), landmarker=OffNoseLandmarker(5.0, 0.0), up=np.array([0.0, 1.0, 0.0])
    )
    assert result.view == "render +0 deg"


def test_a_texture_face_on_the_scan_s_nose_is_kept_without_renders():
    landmarker = OffNoseLandmarker(shift=2.0)
    result = landmark_mesh(face_mesh(), landmarker=landmarker, up=np.array([0.0, 1.0, 0.0]))
    assert len(landmarker.calls) == 1
    assert result.source == "texture" and result.view == "texture" and result.note == ""


def test_the_turned_view_is_recorded_in_the_frame_file(dataset_root, tmp_path):
    import json

    out = tmp_path / "out"
    config = LandmarkConfig(up=(0.0, 1.0, 0.0))  # the grid 'face' has no eyes over a mouth
    landmark_dataset(find_scans(dataset_root), config, out=out, landmarker=OffNoseLandmarker(20.0))
    document = json.loads((out / "A" / "000.frame.json").read_text())
    assert document["view"].startswith("render ") and "nose tip" in document["view_note"]
    assert document["source"] == "render"


def test_no_face_anywhere_is_reported():
    result = landmark_mesh(face_mesh(), landmarker=FakeLandmarker(find_in=lambda im: False))
    assert result.mesh_landmarks is None and result.source == ""
    assert "texture: no face found" in result.error and "render (" in result.error


def test_bad_options():
    with pytest.raises(ValueError, match="scheme"):
        landmark_mesh(face_mesh(), scheme=83, landmarker=FakeLandmarker())
    with pytest.raises(ValueError, match="mapping"):
        landmark_mesh(face_mesh(), mapping="closest", landmarker=FakeLandmarker())


def test_landmark_config_is_validated_when_made():
    import pytest

    from morphable.pipeline.landmark import LandmarkConfig

    assert LandmarkConfig() == LandmarkConfig(scheme=68, mapping="barycentric")
    for options, name in (
        ({"scheme": 70}, "scheme"),
        ({"mapping": "closest"}, "mapping"),
        ({"render_size": 8}, "render_size"),
        ({"unit": "ft"}, "unit"),
        ({"up": (0.0, 0.0, 0.0)}, "up"),
        ({"up": (1.0, 2.0)}, "up"),
    ):
        with pytest.raises(ValueError, match=name):
            LandmarkConfig(**options)
