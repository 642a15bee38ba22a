"""Tests for morphable.model.metrics: compactness, generalisation, specificity."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.model import build_model, compactness, fit_pca, generalisation, specificity

FACE_VERTICES = 9409


def _faces(rng, k=14, n=30, modes=6, noise=0.05):
    base = rng.normal(size=(n, 3)) * 50 + [0, 0, 100]
    basis = np.linalg.qr(rng.normal(size=(3 * n, modes)))[0]
    w = rng.normal(size=(k, modes)) * np.linspace(8, 1, modes)
    return base + (w @ basis.T).reshape(k, n, 3) + rng.normal(size=(k, n, 3)) * noise


def test_compactness_increases_to_one(rng):
    faces = _faces(rng)
    pca = fit_pca(faces.reshape(len(faces), -1), tangent=False)
    c = compactness(pca)
    assert np.all(np.diff(c.values) > 0)
    assert c.values[-1] == pytest.approx(1.0)
    assert c.n_components.tolist() == list(range(1, pca.n_components + 1))
    assert np.all(c.standard_errors > 0)
    # a truncated sub-model keeps the full total through its noise variance
    model = build_model(faces, None, [[0, 1, 2]], tangent=False, n_components=3)
    sub = compactness(model.shape)
    np.testing.assert_allclose(sub.values, c.values[:3], rtol=1e-9)
    assert np.all(np.isnan(sub.standard_errors))


@pytest.mark.parametrize("tangent", [False, True])
def test_generalisation_error_decreases_with_components(rng, tangent):
    faces = _faces(rng)
    g = generalisation(faces, tangent=tangent)
    assert len(g.values) == len(faces) - 2
    assert np.all(np.diff(g.values) <= 1e-12)
    assert g.values[0] > 1.0 > g.values[6]  # 6 true modes, then only noise is left
    assert np.all(g.standard_errors >= 0)
    capped = generalisation(faces, tangent=tangent, n_components=[2, 100])
    assert capped.n_components.tolist() == [2, len(faces) - 2]
    np.testing.assert_allclose(capped.values, g.values[[1, -1]])


def test_specificity_is_small_for_faithful_model_and_reproducible(rng):
    faces = _faces(rng, k=40, modes=2, noise=0.0)
    model = build_model(faces, None, [[0, 1, 2]], tangent=False)
    a = specificity(model.shape, faces, rng=np.random.default_rng(3), n_samples=60,
                    n_components=[1, 2])
    b = specificity(model.shape, faces, rng=np.random.default_rng(3), n_samples=60,
                    n_components=[1, 2])
    np.testing.assert_array_equal(a.values, b.values)
    spread = np.linalg.norm(faces - faces.mean(axis=0), axis=2).mean()
    assert a.values.max() < spread  # samples lie near some training face
    far = specificity(model.shape, faces + 100.0, rng=np.random.default_rng(3), n_samples=60,
                      n_components=[1])
    assert far.values[0] > 90


def test_metric_input_validation(rng):
    with pytest.raises(ValueError, match="at least 3"):
        generalisation(np.zeros((2, 4, 3)))
    model = build_model(_faces(rng, k=5), None, [[0, 1, 2]])
    with pytest.raises(ValueError, match="values"):
        specificity(model.shape, np.zeros((3, 4, 3)), rng=rng)


def test_ict_generalisation_vanishes_at_the_true_rank(ict_model_path, rng):
    data = np.load(ict_model_path)
    neutral = data["neutral"][:FACE_VERTICES].astype(np.float64)
    modes = data["identity"][:5, :FACE_VERTICES].astype(np.float64)
    faces = neutral + np.einsum("km,mnd->knd", rng.normal(size=(12, 5)), modes)
    g = generalisation(faces, tangent=False, n_components=[1, 3, 5, 8])
    assert np.all(np.diff(g.values) <= 1e-12)
    assert g.values[0] > 0.1 and g.values[2] < 1e-6  # mm
