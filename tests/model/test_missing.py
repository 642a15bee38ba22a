"""Missing data in the builder (issue 17): a known subspace recovered despite missing entries."""

import numpy as np
import pytest

from morphable.model.missing import complete_missing
from morphable.model.pca import fit_pca


def _subspace_faces(rng, k=40, d=300, rank=3, noise=0.0):
    basis = np.linalg.qr(rng.normal(size=(d, rank)))[0].T  # (rank, d) orthonormal
    scales = np.array([20.0, 10.0, 5.0])[:rank]
    faces = 50.0 + (rng.normal(size=(k, rank)) * scales) @ basis
    return faces + rng.normal(0.0, noise, faces.shape), basis


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """Largest principal angle (degrees) between the row spaces of a and b."""
    qa, qb = np.linalg.qr(a.T)[0], np.linalg.qr(b.T)[0]
    cosines = np.linalg.svd(qa.T @ qb, compute_uv=False)
    return float(np.degrees(np.arccos(np.clip(cosines.min(), -1, 1))))


def test_a_known_subspace_is_recovered_from_faces_with_missing_patches():
    rng = np.random.default_rng(0)
    faces, basis = _subspace_faces(rng, noise=0.05)
    observed = np.ones(faces.shape, dtype=bool)
    for i in range(len(faces)):  # each face misses a contiguous patch of 20-30 %
        start = rng.integers(0, 200)
        observed[i, start : start + rng.integers(60, 90)] = False
    guess = np.where(observed, faces, faces[observed].mean())  # a poor first fill
    result = complete_missing(guess, observed, noise=0.05**2, max_iter=20)
    assert result.n_iter >= 2
    np.testing.assert_array_equal(result.faces[observed], faces[observed])
    error = np.abs(result.faces - faces)[~observed]
    assert error.mean() < 0.1  # noise is 0.05 per entry; the patches span 40 units
    # the subspace is as close to the truth as the complete faces' own (noise: ~2 deg)
    complete = _angle(fit_pca(faces, tangent=False, n_components=3).components, basis)
    recovered = _angle(fit_pca(result.faces, tangent=False, n_components=3).components, basis)
    naive = _angle(fit_pca(guess, tangent=False, n_components=3).components, basis)
    assert recovered < complete + 1.0
    assert naive > 5 * recovered


def test_nothing_missing_changes_nothing():
    rng = np.random.default_rng(1)
    faces, _ = _subspace_faces(rng)
    result = complete_missing(faces, np.ones(faces.shape, dtype=bool), noise=1.0)
    assert result.n_iter == 0 and result.unobserved_fraction == 0.0
    np.testing.assert_array_equal(result.faces, faces)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="one \\(k, D\\) shape"):
        complete_missing(np.zeros((3, 4)), np.ones((3, 5), dtype=bool), noise=1.0)
    with pytest.raises(ValueError, match="NaN"):
        complete_missing(np.full((3, 4), np.nan), np.ones((3, 4), dtype=bool), noise=1.0)
