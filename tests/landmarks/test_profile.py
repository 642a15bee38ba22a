"""The scan's lip line and chin from its midline profile; the mouth and chin moved onto them."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.geometry.landmarks import Landmarks
from morphable.landmarks.detect import DetectionResult
from morphable.landmarks.profile import lip_line_height, midline_frame, mouth_offset
from morphable.landmarks.qa import CHIN_NECK_MM, GROSS, MOUTH_MM, ScanLandmarks, qa_report
from morphable.landmarks.run import MOUTH_MOVE_MM, landmark_mesh
from morphable.synth import ScannerConfig, procedural_prior, synthesise_scan
from morphable.synth.conditions import PRESETS, mouth_opens
from morphable.synth.priors import emotion_code

SMALL = ScannerConfig(width=320, height=400, focal=650.0)
MOUTH = np.arange(48, 68)
#: The lip line is found within this of the true annotation's, mm (varied 30 x 3: 1.4).
TOLERANCE_MM = 2.5


@pytest.fixture(scope="module")
def prior():
    return procedural_prior()


@pytest.fixture(scope="module")
def scans(prior):
    """Plain scans of three subjects (neutral, happy, sad) and one with an open mouth."""
    out = [
        synthesise_scan(prior, seed=3, subject=s, emotion=e, scanner=SMALL)[0]
        for s, e in ((0, "neutral"), (1, "happy"), (2, "sad"))
    ]
    assert mouth_opens(1, emotion_code("sad"), PRESETS["hard"].open_mouths, seed=0)
    out.append(
        synthesise_scan(
            prior, seed=0, subject=1, emotion="sad", scanner=SMALL, conditions="hard"
        )[0]
    )
    return out


def _turned(vector: np.ndarray, about: np.ndarray, degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    about = about / np.linalg.norm(about)
    return (
        vector * np.cos(a)
        + np.cross(about, vector) * np.sin(a)
        + about * (about @ vector) * (1 - np.cos(a))
    )


def _estimated_frame(result) -> tuple[np.ndarray, np.ndarray]:
    """The head's up and forward as a landmark stage might estimate them: up pitched by
    13° (the face plane's tilt) and forward turned 25° off (a turned head)."""
    rotation = result.truth.pose.rotation
    up, forward, lateral = rotation[:, 1], rotation[:, 2], rotation[:, 0]
    return _turned(up, lateral, 13.0), _turned(forward, up, 25.0)


def _lip_line(points: np.ndarray, up: np.ndarray) -> float:
    return float(points[[62, 66]].mean(axis=0) @ up)


def test_profile_finds_the_true_lip_line_and_a_moved_mouth(scans):
    for result in scans:
        mesh, truth = result.mesh, result.truth.annotation_3d
        up, forward = _estimated_frame(result)
        assert abs(mouth_offset(mesh.points, truth, up, forward)) < TOLERANCE_MM
        face_up = midline_frame(truth, up, forward)[0]
        for shift in (-12.0, 10.0):  # the mouth placed 12 mm low, then 10 mm high
            moved = truth.copy()
            moved[MOUTH] += shift * face_up
            offset = mouth_offset(mesh.points, moved, up, forward)
            assert offset == pytest.approx(shift, abs=TOLERANCE_MM)


def test_no_lip_line_on_a_flat_profile_or_too_few_points():
    heights = np.arange(-75.0, -2.0)
    assert np.isnan(lip_line_height(heights, 0.5 * heights))  # a plane: no notch at all
    sparse = np.full(len(heights), np.nan)
    sparse[:10] = 0.0
    assert np.isnan(lip_line_height(heights, sparse))
    flat = np.zeros((68, 3))  # coincident eye corners: no midline
    assert np.isnan(mouth_offset(np.zeros((10, 3)), flat, np.array([0, 1, 0]), np.array([0, 0, 1])))


class _MouthHigh:
    """A detector that returns the scan's true 2D annotation with the mouth ``px`` higher."""

    def __init__(self, annotation: np.ndarray, px: float):
        self.points = annotation.copy()
        self.points[MOUTH, 1] -= px  # image y points down

    def face_score(self, image, *, upsample=1):
        return 1.5

    def detect(self, image):
        return DetectionResult(Landmarks(self.points), 1.5, (0, 0, 10, 10), "", 0, 1)


def test_landmark_mesh_moves_a_mouth_detected_high_onto_the_lip_line(scans):
    result = scans[0]
    truth = result.truth
    landmarker = _MouthHigh(truth.annotation_2d, px=14.0)
    out = landmark_mesh(result.mesh, landmarker=landmarker)
    up = truth.pose.rotation[:, 1]
    assert out.mouth_offset_mm > MOUTH_MOVE_MM
    assert "mouth moved" in out.mouth_note and "down" in out.mouth_note
    points = out.mesh_landmarks.points
    assert abs(_lip_line(points, up) - _lip_line(truth.annotation_3d, up)) < TOLERANCE_MM
    # the other points are where the detector put them; the texture points followed
    # the mouth down the image (y grows downwards)
    np.testing.assert_allclose(out.texture_landmarks.points[:48], landmarker.points[:48])
    assert (out.texture_landmarks.points[MOUTH, 1] > landmarker.points[MOUTH, 1] + 5).all()
    assert all(out.status[i] == "ok" for i in MOUTH)


def test_landmark_mesh_leaves_a_mouth_on_the_lip_line_and_hand_marks_alone(scans):
    result = scans[1]
    truth = result.truth
    out = landmark_mesh(result.mesh, landmarker=_MouthHigh(truth.annotation_2d, px=0.0))
    assert abs(out.mouth_offset_mm) <= MOUTH_MOVE_MM and out.mouth_note == ""
    high = _MouthHigh(truth.annotation_2d, px=14.0).points
    given = landmark_mesh(result.mesh, texture_landmarks=Landmarks(high))
    assert given.source == "manual" and given.mouth_note == ""
    np.testing.assert_allclose(given.texture_landmarks.points, high)


def test_qa_flags_a_mouth_off_the_lip_line(scans):
    shape = Landmarks(scans[0].truth.annotation_3d, "mesh")
    records = [
        ScanLandmarks(name, mesh_landmarks=shape, source="texture", mouth_mm=mm)
        for name, mm in (("high", MOUTH_MM + 4), ("low", -(MOUTH_MM + 1)), ("fine", MOUTH_MM - 1))
    ]
    entries = {e.scan_id: e for e in qa_report(records)}
    assert any("mm above the scan's lip line" in r for r in entries["high"].reasons)
    assert any("mm below the scan's lip line" in r for r in entries["low"].reasons)
    assert not entries["fine"].flagged


def _height_field(local_notch: bool) -> tuple[np.ndarray, np.ndarray]:
    """Points of a face-like height field (x lateral, y up, z forward; nose tip at the
    origin, lips meeting at y = -31 mm) and its landmarks. With ``local_notch`` the lips
    meet in a groove 4 mm wide only (a philtrum-like notch), not along a line across."""
    x, y = np.meshgrid(np.arange(-30.0, 30.5, 1.0), np.arange(-80.0, 15.0, 0.5))
    x, y = x.ravel(), y.ravel()
    lips = -14 - 2 * np.cos((y + 31) * np.pi / 7)  # lips at -24 and -38, meeting at -31
    if local_notch:
        bulge = -12 - 0.02 * (y + 31) ** 2
        lips = np.where(np.abs(x) < 2, lips, bulge)
    z = np.where(y >= -20, -0.9 * np.abs(y), lips) - 0.01 * x**2
    landmarks = np.zeros((68, 3))
    landmarks[36], landmarks[45] = (-45.0, 30.0, -20.0), (45.0, 30.0, -20.0)
    landmarks[[27, 28, 29]] = [(0.0, 25.0, -22.0), (0.0, 16.0, -14.0), (0.0, 8.0, -7.0)]
    landmarks[33] = (0.0, -15.0, -13.5)
    landmarks[48:68] = (0.0, -31.0, -16.0)  # the mouth where the lips meet
    return np.column_stack([x, y, z]), landmarks


def test_a_lip_line_must_run_across_the_mouth():
    up, forward = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    points, landmarks = _height_field(local_notch=False)
    assert mouth_offset(points, landmarks, up, forward) == pytest.approx(0.0, abs=1.0)
    landmarks[48:68, 1] += 9.0  # a mouth detected 9 mm high
    assert mouth_offset(points, landmarks, up, forward) == pytest.approx(9.0, abs=1.0)
    points, landmarks = _height_field(local_notch=True)
    assert np.isnan(mouth_offset(points, landmarks, up, forward))


def test_a_chin_found_on_the_neck_is_moved_to_the_scans_menton(scans):
    for result in scans[:3]:
        truth = result.truth
        on_face = landmark_mesh(result.mesh, landmarker=_MouthHigh(truth.annotation_2d, 0.0))
        assert on_face.chin_depth_mm < CHIN_NECK_MM and on_face.chin_note == ""
        landmarker = _MouthHigh(truth.annotation_2d, px=0.0)
        landmarker.points[8, 1] += 30.0  # the chin's outline 30 px down the image: the neck
        out = landmark_mesh(result.mesh, landmarker=landmarker)
        assert out.chin_depth_mm > CHIN_NECK_MM and "on the neck" in out.chin_note
        assert np.linalg.norm(out.mesh_landmarks.points[8] - truth.annotation_3d[8]) < 15.0
        others = np.arange(68) != 8
        np.testing.assert_allclose(
            out.mesh_landmarks.points[others], on_face.mesh_landmarks.points[others]
        )
        assert out.texture_landmarks.points[8, 1] < landmarker.points[8, 1]  # back up the image


def test_qa_flags_a_chin_on_the_neck(scans):
    shape = Landmarks(scans[0].truth.annotation_3d, "mesh")
    records = [
        ScanLandmarks(name, mesh_landmarks=shape, source="texture", chin_mm=mm)
        for name, mm in (("neck", CHIN_NECK_MM + 20), ("chin", CHIN_NECK_MM - 20))
    ]
    entries = {e.scan_id: e for e in qa_report(records)}
    assert entries["neck"].severity == GROSS
    assert any("on the neck" in r for r in entries["neck"].reasons)
    assert not entries["chin"].flagged
