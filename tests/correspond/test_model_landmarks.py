"""A shape model fitted to a surface by closest points, and landmarks checked against it."""

import numpy as np
import pytest

from morphable.correspond.model_landmarks import (
    check_landmarks,
    fit_to_surface,
    shape_basis,
)
from morphable.transforms.similarity import Similarity


def grid_faces(rng, k: int = 12, side: int = 25):
    """``k`` smooth bumpy height fields (mm) on one 100 x 100 mm grid, their triangles, and
    the grid's (u, v)."""
    u, v = np.meshgrid(np.linspace(-50, 50, side), np.linspace(-50, 50, side))
    u, v = u.ravel(), v.ravel()
    modes = np.stack(
        [
            np.stack([0 * u, 0 * u, 20 * np.exp(-(u**2 + v**2) / 800)], axis=1),
            np.stack([0 * u, 0 * u, 8 * np.exp(-((u - 20) ** 2 + v**2) / 300)], axis=1),
            np.stack([0 * u, 0 * u, 6 * np.exp(-(u**2 + (v + 20) ** 2) / 300)], axis=1),
        ]
    )
    base = np.stack([u, v, 60 * np.exp(-(u**2 + 2 * v**2) / 2500)], axis=1)  # a dome
    coefficients = rng.normal(size=(k, 3)) * [1.0, 1.5, 1.5]
    faces = base + np.tensordot(coefficients, modes, axes=1)
    i, j = np.meshgrid(np.arange(side - 1), np.arange(side - 1))
    a = (j * side + i).ravel()
    triangles = np.concatenate(
        [np.stack([a, a + 1, a + side], 1), np.stack([a + 1, a + side + 1, a + side], 1)]
    )
    return faces, triangles


def test_shape_basis_is_orthonormal_and_ordered(rng):
    faces, _ = grid_faces(rng)
    basis = shape_basis(faces, n_components=10)
    flat = basis.components.reshape(len(basis.variance), -1)
    assert len(basis.variance) == 3  # three modes of variation, the rest is zero
    np.testing.assert_allclose(flat @ flat.T, np.eye(3), atol=1e-10)
    assert np.all(np.diff(basis.variance) <= 0)
    with pytest.raises(ValueError, match="faces must be"):
        shape_basis(faces[:1], n_components=2)


def test_fit_to_surface_recovers_a_new_face_and_its_pose_from_closest_points(rng):
    faces, triangles = grid_faces(rng)
    basis = shape_basis(faces[1:], n_components=3)
    truth = Similarity(_rotation(0.1), 1.05, np.array([5.0, -3.0, 2.0]))
    scan = truth.apply(faces[0])  # a face the model did not see, moved and scaled
    # started as a first registration would start it: near, from the mean face
    start = Similarity(_rotation(0.08), 1.04, np.array([6.0, -2.0, 2.0]))
    fit = fit_to_surface(basis, scan, triangles, start, iterations=50, noise_mm2=1e-4)
    assert np.linalg.norm(fit.points - scan, axis=1).max() < 0.5  # mm
    assert fit.residual_mm < 0.05
    assert abs(fit.pose.scale - 1.05) < 0.005


def test_fit_to_surface_ignores_what_is_not_on_the_model(rng):
    faces, triangles = grid_faces(rng)
    basis = shape_basis(faces[1:], n_components=3)
    scan = faces[0].copy()
    scan[:60, 2] += 40.0  # a flap of hair in front of one edge of the scan
    fit = fit_to_surface(basis, scan, triangles, Similarity(np.eye(3)), iterations=15)
    inner = np.arange(100, len(scan))
    assert np.abs(fit.points[inner] - faces[0][inner]).max() < 1.0


def test_check_landmarks_replaces_only_replaceable_points_farther_than_the_threshold():
    given = np.array([[0.0, 0, 0], [50.0, 0, 0], [80.0, 0, 0], [0.0, 3, 0]])
    model = np.array([[2.0, 0, 0], [10.0, 0, 0], [20.0, 0, 0], [0.0, 0, 0]])
    check = check_landmarks(
        given, model, replaceable=np.array([True, True, False, True]), threshold_mm=5.0
    )
    assert check.replaced.tolist() == [False, True, False, False]  # the 3rd: a hand correction
    np.testing.assert_array_equal(check.points[1], model[1])
    np.testing.assert_array_equal(check.points[2], given[2])
    np.testing.assert_allclose(check.distance_mm, [2.0, 40.0, 60.0, 3.0])
    with pytest.raises(ValueError, match="threshold_mm"):
        check_landmarks(given, model, replaceable=np.ones(4, bool), threshold_mm=0.0)


def _rotation(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
