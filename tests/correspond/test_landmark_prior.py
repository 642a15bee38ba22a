"""Landmark prior: leave-one-subject-out ridge predictions and tangential pulls."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from morphable.correspond.landmark_prior import (
    LandmarkPriorConfig,
    landmark_predictions,
    landmark_prior,
)
from morphable.geometry.ops import vertex_normals


def _sheet(n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A gently curved (n*n, 3) sheet, mm, and its triangles."""
    u, v = np.meshgrid(np.linspace(-40, 40, n), np.linspace(-40, 40, n))
    points = np.column_stack([u.ravel(), v.ravel(), 0.004 * (u**2 + v**2).ravel()])
    quads = np.arange(n * n).reshape(n, n)[:-1, :-1].ravel()
    triangles = np.concatenate(
        [
            np.column_stack([quads, quads + 1, quads + n]),
            np.column_stack([quads + 1, quads + n + 1, quads + n]),
        ]
    )
    return points, triangles


def _population(rng, subjects: int = 15, per_subject: int = 3):
    """True shapes linear in a few smooth in-plane modes, registrations that err along
    the surface away from the landmarks, each in its own rigid frame."""
    base, triangles = _sheet()
    xy = base[:, :2] / 40.0
    modes = np.stack(
        [
            np.column_stack([xy[:, 0], np.zeros(len(xy)), np.zeros(len(xy))]),
            np.column_stack([np.zeros(len(xy)), xy[:, 0] * xy[:, 1], np.zeros(len(xy))]),
            np.column_stack([np.sin(xy[:, 1]), np.zeros(len(xy)), np.zeros(len(xy))]),
        ]
    )
    landmarks = np.array([0, 11, 60, 66, 132, 143, 5, 77])
    groups, truth, registered = [], [], []
    for subject in range(subjects):
        identity = rng.normal(scale=3.0, size=len(modes))
        for _ in range(per_subject):
            shape = base + np.einsum("k,knd->nd", identity + rng.normal(size=len(modes)), modes)
            error = np.zeros_like(shape)
            error[:, :2] = rng.normal(scale=1.0, size=2) * np.exp(-(xy**2).sum(axis=1))[:, None]
            error[landmarks] = 0.0
            turn = Rotation.random(random_state=rng).as_matrix()
            shift = rng.normal(scale=50.0, size=3)
            groups.append(subject)
            truth.append(shape @ turn.T + shift)
            registered.append((shape + error) @ turn.T + shift)
    return np.stack(truth), np.stack(registered), triangles, landmarks, groups


def test_prior_moves_registrations_towards_the_truth_along_the_surface():
    truth, registered, triangles, landmarks, groups = _population(np.random.default_rng(3))
    config = LandmarkPriorConfig(
        shared_weight=0.5, within_weight=0.5, ridge_mm2=1.0, min_training=5
    )
    moved, predicted = landmark_prior(list(registered), triangles, landmarks, groups, config)
    assert predicted.all()
    before = np.linalg.norm(registered - truth, axis=2).mean()
    after = np.linalg.norm(np.stack(moved) - truth, axis=2).mean()
    assert after < 0.7 * before
    for p, q in zip(registered, moved, strict=True):
        normals = vertex_normals(p, triangles)
        along_normal = np.abs(np.einsum("nd,nd->n", q - p, normals))
        assert along_normal.max() < 1e-6 + 0.05 * np.linalg.norm(q - p, axis=1).max()


def test_weight_zero_leaves_the_registrations_alone():
    _, registered, triangles, landmarks, groups = _population(np.random.default_rng(4))
    moved, _ = landmark_prior(
        list(registered),
        triangles,
        landmarks,
        groups,
        LandmarkPriorConfig(shared_weight=0.0, within_weight=0.0),
    )
    np.testing.assert_allclose(np.stack(moved), registered, atol=1e-9)


def test_a_subject_does_not_predict_itself():
    rng = np.random.default_rng(5)
    shapes = rng.normal(size=(12, 6, 3))
    shapes[:2, 3:] += 100.0  # subject 0: far off the others away from its landmarks
    groups = [0, 0] + list(range(1, 11))
    predictions, predicted = landmark_predictions(
        shapes, np.array([0, 1, 2]), groups, ridge_mm2=1e3
    )
    assert predicted.all()
    # predicted from the other subjects only: nowhere near its own offset
    assert np.abs(predictions[:2, 3:]).max() < 20.0


def test_too_few_other_subjects_leave_everything_alone():
    _, registered, triangles, landmarks, groups = _population(
        np.random.default_rng(6), subjects=3, per_subject=2
    )
    moved, predicted = landmark_prior(
        list(registered), triangles, landmarks, groups, LandmarkPriorConfig(min_training=10)
    )
    assert not predicted.any()
    np.testing.assert_array_equal(np.stack(moved), registered)


def test_bad_options_and_shapes_are_refused():
    with pytest.raises(ValueError, match="shared_weight"):
        LandmarkPriorConfig(shared_weight=1.5)
    with pytest.raises(ValueError, match="within_weight"):
        LandmarkPriorConfig(within_weight=-0.1)
    with pytest.raises(ValueError, match="ridge_mm2"):
        LandmarkPriorConfig(ridge_mm2=0.0)
    with pytest.raises(ValueError, match="groups"):
        landmark_predictions(np.zeros((3, 4, 3)), np.array([0]), [0, 1], ridge_mm2=1.0)
