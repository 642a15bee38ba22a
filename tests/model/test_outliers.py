"""Tests for morphable.model.outliers: whitened-coefficient ranking and screening."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.model import build_model, rank_outliers, screen_outliers


def _faces(rng, k=40, n=30):
    base = rng.normal(size=(n, 3)) * 50 + [0, 0, 100]
    basis = np.linalg.qr(rng.normal(size=(3 * n, 5)))[0]
    w = rng.normal(size=(k, 5)) * np.array([6, 4, 3, 2, 1])
    return base + (w @ basis.T).reshape(k, n, 3) + rng.normal(size=(k, n, 3)) * 0.05


@pytest.mark.parametrize("tangent", [False, True])
def test_bad_registrations_rank_first_and_are_dropped(rng, tangent):
    faces = _faces(rng)
    bad = [7, 23]
    faces[7, :10] += 40.0  # a failed correspondence: part of the face displaced
    faces[23] = faces[23][::-1]  # vertex order scrambled
    screen = screen_outliers(faces, fraction=0.05, tangent=tangent)
    assert sorted(screen.ranking.order[:2].tolist()) == bad
    assert screen.dropped.tolist() == bad
    assert len(screen.kept) == 38 and not set(screen.kept) & set(bad)
    assert np.all(np.diff(screen.kept) > 0)
    scores = screen.ranking.scores
    assert np.all(np.diff(scores[screen.ranking.order]) <= 0)


def test_scores_are_whitened_coefficient_norms(rng):
    faces = _faces(rng, k=20)
    model = build_model(faces, None, [[0, 1, 2]], tangent=False)
    r = rank_outliers(model.shape, faces, n_components=3)
    c = model.shape.project(faces.reshape(20, -1), n_components=3)
    np.testing.assert_allclose(r.scores, np.linalg.norm(c, axis=1))
    assert r.n_components == 3
    default = rank_outliers(model.shape, faces)
    assert 1 <= default.n_components <= 9


def test_screen_validation(rng):
    with pytest.raises(ValueError, match="fraction"):
        screen_outliers(_faces(rng, k=5), fraction=1.0)
    assert screen_outliers(_faces(rng, k=6), fraction=0.0).dropped.size == 0
