"""Jaw-contour points on a surface behind the face's outline (landmarks/outline.py)."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.geometry.landmarks import Landmarks
from morphable.geometry.mesh import TexturedMesh
from morphable.landmarks.detect import DetectionResult
from morphable.landmarks.outline import JUMP_MM, behind_outline
from morphable.landmarks.run import landmark_mesh
from morphable.landmarks.texture_to_mesh import texture_to_mesh
from morphable.synth import ScannerConfig, procedural_prior, synthesise_scan

SMALL = ScannerConfig(width=320, height=400, focal=650.0)
SIZE = 100  # texture pixels; one pixel is one mm in both patches


def _patch(x0, x1, y0, y1, z, offset):
    """A grid of 1 mm squares in the plane ``z`` (mm) and its triangles."""
    x, y = np.meshgrid(np.arange(x0, x1 + 1.0), np.arange(y0, y1 + 1.0))
    points = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, z)])
    nx = int(x1 - x0) + 1
    triangles = []
    for r in range(int(y1 - y0)):
        for c in range(nx - 1):
            a = offset + r * nx + c
            triangles += [(a, a + 1, a + nx + 1), (a, a + nx + 1, a + nx)]
    return points, triangles


def _face_and_neck() -> TexturedMesh:
    """A face (z = 100 mm, heights 40-99) in front of a neck (z = 50, heights 0-40), seen
    by an orthographic camera looking down -z: texture pixel (x, 99 - height), so the
    neck shows just below the face's lower edge (pixel rows 59-99)."""
    face, face_tri = _patch(0.0, 99.0, 40.0, 99.0, 100.0, 0)
    neck, neck_tri = _patch(30.0, 70.0, 0.0, 40.0, 50.0, len(face))
    points = np.vstack([face, neck])
    pixels = np.column_stack([points[:, 0], 99.0 - points[:, 1]])
    uv = np.column_stack([(pixels[:, 0] + 0.5) / SIZE, 1.0 - (pixels[:, 1] + 0.5) / SIZE])
    texture = np.zeros((SIZE, SIZE, 3), np.uint8)
    return TexturedMesh(points, np.array(face_tri + neck_tri), uv, texture=texture)


def _pixels() -> np.ndarray:
    """68 texture landmarks: nose tip (30) at height 70, outer eye corners 60 px apart."""
    pixels = np.full((68, 2), 50.0)
    pixels[30] = (50.0, 29.0)
    pixels[36], pixels[45] = (20.0, 20.0), (80.0, 20.0)
    pixels[:17] = np.column_stack([np.linspace(5.0, 95.0, 17), np.full(17, 40.0)])  # on the face
    return pixels


def test_a_point_on_the_neck_is_moved_to_the_face_outline_and_a_face_point_is_not():
    mesh = _face_and_neck()
    pixels = _pixels()
    pixels[8] = (50.0, 63.0)  # 4 px below the face's edge: the neck, 50 mm behind
    pixels[0] = (2.0, 90.0)  # on nothing: missing, skipped
    mapped = texture_to_mesh(mesh, Landmarks(pixels))
    assert mapped.status[8] == "ok" and mapped.landmarks.points[8, 2] == pytest.approx(50.0)
    assert mapped.status[0] == "off_surface"
    forward = np.array([0.0, 0.0, 1.0])
    crossings = behind_outline(mesh, pixels, mapped.landmarks.points, mapped.status, forward)
    assert [c.index for c in crossings] == [8]
    crossing = crossings[0]
    assert crossing.jump_mm == pytest.approx(50.0, abs=1.0) and crossing.jump_mm > JUMP_MM
    # the first sample on the face: its lower edge at the detection's place
    assert crossing.point[2] == pytest.approx(100.0)
    assert crossing.point[1] == pytest.approx(40.0, abs=1.0)
    assert crossing.point[0] == pytest.approx(50.0, abs=0.5)
    # the points are given in mm: a scan in cm gives the same crossing, in mm
    in_cm = TexturedMesh(mesh.points / 10.0, mesh.triangles, mesh.uv, texture=mesh.texture)
    scaled = behind_outline(
        in_cm, pixels, mapped.landmarks.points, mapped.status, forward, scale_to_mm=10.0
    )
    np.testing.assert_allclose(scaled[0].point, crossing.point)


def test_a_surface_stepping_backwards_or_a_short_reach_moves_nothing():
    mesh = _face_and_neck()
    pixels = _pixels()
    pixels[8] = (50.0, 63.0)
    mapped = texture_to_mesh(mesh, Landmarks(pixels))
    # seen from behind, the face lies behind the neck: the step is not forward
    backward = np.array([0.0, 0.0, -1.0])
    assert behind_outline(mesh, pixels, mapped.landmarks.points, mapped.status, backward) == []
    # a reach of 2 px ends before the face's edge, 4 px away
    short = behind_outline(
        mesh,
        pixels,
        mapped.landmarks.points,
        mapped.status,
        np.array([0.0, 0.0, 1.0]),
        reach=2.0 / 60.0,
    )
    assert short == []


class _Given:
    """A landmarker returning fixed texture points."""

    def __init__(self, points: np.ndarray):
        self.points = np.array(points, dtype=np.float64)

    def detect(self, image):
        return DetectionResult(Landmarks(self.points), 1.5, (0, 0, 10, 10), "", 0, 1)


def test_landmark_mesh_moves_a_jaw_point_detected_on_the_neck_onto_the_jaw():
    result = synthesise_scan(
        procedural_prior(), seed=3, subject=0, emotion="neutral", scanner=SMALL
    )[0]
    truth = result.truth
    clean = landmark_mesh(result.mesh, landmarker=_Given(truth.annotation_2d))
    assert clean.outline_note == ""
    detected = _Given(truth.annotation_2d)
    detected.points[7, 1] += 10.0  # 10 px below the jaw's outline in the image: the neck
    out = landmark_mesh(result.mesh, landmarker=detected)
    before = texture_to_mesh(result.mesh, Landmarks(detected.points)).landmarks.points[7]
    true = truth.annotation_3d[7]
    after = out.mesh_landmarks.points[7]
    assert "7 (" in out.outline_note and "behind the face's outline" in out.outline_note
    assert np.linalg.norm(after - true) < 0.5 * np.linalg.norm(before - true)
    assert out.status[7] == "ok"
    others = np.arange(68) != 7
    np.testing.assert_allclose(
        out.mesh_landmarks.points[others], clean.mesh_landmarks.points[others]
    )
    # points given by hand are never moved
    given = landmark_mesh(result.mesh, texture_landmarks=Landmarks(detected.points))
    assert given.outline_note == ""
    np.testing.assert_allclose(given.texture_landmarks.points, detected.points)
