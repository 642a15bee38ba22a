"""Tests for morphable.model.pca: routes, ordering, signs, tangent space, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.model.pca import fit_pca, normalise_signs, to_tangent

FACE_VERTICES = 9409  # ICT-FaceKit full face area


def _synthetic(rng, k=12, n=40, modes=5):
    base = rng.normal(size=(n * 3,)) * 60.0
    basis = np.linalg.qr(rng.normal(size=(n * 3, modes)))[0]
    weights = rng.normal(size=(k, modes)) * np.array([8.0, 5.0, 3.0, 2.0, 1.0])[:modes]
    return base + weights @ basis.T + rng.normal(size=(k, n * 3)) * 0.01


def ict_identities(path, rng, k, n_modes):
    data = np.load(path)
    neutral = data["neutral"][:FACE_VERTICES].astype(np.float64)
    modes = data["identity"][:n_modes, :FACE_VERTICES].astype(np.float64)
    w = rng.normal(size=(k, n_modes))
    faces = neutral + np.einsum("km,mnd->knd", w, modes)
    return faces, neutral, modes


@pytest.mark.parametrize("tangent", [False, True])
def test_gram_and_covariance_routes_agree(rng, tangent):
    x = _synthetic(rng, k=30, n=8)  # D = 24 < k: both routes are possible
    gram = fit_pca(x, tangent=tangent, route="gram")
    cov = fit_pca(x, tangent=tangent, route="covariance")
    assert gram.route == "gram" and cov.route == "covariance"
    assert fit_pca(x, tangent=tangent).route == "covariance"  # auto: D < k
    assert gram.n_components == cov.n_components
    floor = 1e-12 * cov.variances[0]
    np.testing.assert_allclose(gram.variances, cov.variances, rtol=1e-9, atol=floor)
    np.testing.assert_allclose(gram.components, cov.components, atol=1e-8)
    np.testing.assert_allclose(gram.mean, cov.mean, atol=1e-12)


def test_auto_route_uses_gram_when_fewer_faces_than_dimensions(rng):
    assert fit_pca(_synthetic(rng)).route == "gram"


@pytest.mark.parametrize("tangent", [False, True])
def test_components_orthonormal_sorted_and_variances_match_numpy(rng, tangent):
    x = _synthetic(rng)
    pca = fit_pca(x, tangent=tangent)
    c = pca.components
    assert c.shape == (len(x) - 1, x.shape[1])
    np.testing.assert_allclose(c @ c.T, np.eye(len(c)), atol=1e-12)
    assert np.all(np.diff(pca.variances) <= 0)
    y = to_tangent(x, pca.tangent_normal)[0] if tangent else x
    projected = (y - pca.mean) @ c.T
    np.testing.assert_allclose(projected.mean(axis=0), 0, atol=1e-9)
    np.testing.assert_allclose(np.var(projected, axis=0, ddof=1), pca.variances, rtol=1e-9)
    np.testing.assert_allclose(pca.total_variance, np.var(y, axis=0, ddof=1).sum(), rtol=1e-9)


def test_plain_pca_matches_numpy_covariance_eigendecomposition(rng):
    x = rng.normal(size=(50, 6)) * np.arange(1, 7)
    pca = fit_pca(x, tangent=False)
    vals, vecs = np.linalg.eigh(np.cov(x.T))
    np.testing.assert_allclose(pca.variances, vals[::-1], rtol=1e-10)
    np.testing.assert_allclose(np.abs(pca.components), np.abs(vecs[:, ::-1].T), atol=1e-9)
    np.testing.assert_allclose(pca.mean, x.mean(axis=0))


def test_tangent_projection_follows_thesis_equations(rng):
    x = _synthetic(rng)
    pca = fit_pca(x, tangent=True)
    unit = x / np.linalg.norm(x, axis=1, keepdims=True)  # eq. 6.8
    f_m = unit.mean(axis=0)  # eq. 6.11
    gamma = 1.0 / (unit @ f_m)  # eq. 6.14
    tangent_faces = gamma[:, None] * unit  # eq. 6.12
    np.testing.assert_allclose(tangent_faces @ f_m, 1.0)  # eq. 6.13
    s = np.mean(x @ f_m)
    np.testing.assert_allclose(pca.mean, s * tangent_faces.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(pca.tangent_normal, f_m / s, rtol=1e-12)
    # components are orthogonal to the mean direction (they live in the tangent plane)
    np.testing.assert_allclose(pca.components @ f_m, 0, atol=1e-10)
    # and a uniformly rescaled face lands on the same tangent point
    a, _ = to_tangent(x[0], pca.tangent_normal)
    b, _ = to_tangent(3.0 * x[0], pca.tangent_normal)
    np.testing.assert_allclose(a, b)


def test_tangent_rejects_face_opposite_the_mean():
    x = np.array([[1.0, 0.0], [1.0, 0.1], [-5.0, 0.0]])
    with pytest.raises(ValueError, match="away from the mean"):
        fit_pca(x, tangent=True)


def test_truncation_by_count_and_variance_fraction(rng):
    x = _synthetic(rng, k=20)
    full = fit_pca(x, tangent=False)
    assert fit_pca(x, tangent=False, n_components=3).n_components == 3
    frac = fit_pca(x, tangent=False, variance_fraction=0.9)
    cum = np.cumsum(full.variances) / full.total_variance
    assert cum[frac.n_components - 1] >= 0.9 > cum[frac.n_components - 2]
    assert frac.total_variance == pytest.approx(full.total_variance)


def test_rank_deficient_data_keeps_only_real_components(rng):
    modes = np.linalg.qr(rng.normal(size=(300, 4)))[0]
    x = 100 + rng.normal(size=(25, 4)) @ modes.T * 10
    pca = fit_pca(x, tangent=False)
    assert pca.n_components == 4
    np.testing.assert_allclose(pca.components @ pca.components.T, np.eye(4), atol=1e-12)


def test_sign_normalisation_and_shuffled_order_are_bit_identical(rng):
    x = _synthetic(rng, k=15)
    a = fit_pca(x)
    b = fit_pca(x[rng.permutation(len(x))])
    assert np.array_equal(a.components, b.components)
    assert np.array_equal(a.variances, b.variances)
    assert np.array_equal(a.mean, b.mean)
    biggest = np.argmax(np.abs(a.components), axis=1)
    assert np.all(a.components[np.arange(a.n_components), biggest] > 0)
    flipped = normalise_signs(-a.components)
    np.testing.assert_array_equal(flipped, a.components)


def test_normalise_signs_of_a_fortran_ordered_basis_only_flips_signs():
    # (q @ u).T of an orthonormal basis is Fortran-ordered: its rows are strided, where
    # numpy 2.4's in-place negative writes wrong values (model.joint_shape met this).
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3000, 8)))
    rows = np.asfortranarray((q * np.sign(rng.normal(size=8))).T)
    out = normalise_signs(rows)
    np.testing.assert_array_equal(np.abs(out), np.abs(rows))
    np.testing.assert_allclose(out @ out.T, np.eye(8), atol=1e-12)


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="at least 2"):
        fit_pca(np.ones((1, 3)))
    with pytest.raises(ValueError, match="NaN"):
        fit_pca(np.array([[1.0, np.nan], [1.0, 2.0]]))
    with pytest.raises(ValueError, match="shape"):
        fit_pca(np.ones(3))
    with pytest.raises(ValueError, match="variance_fraction"):
        fit_pca(np.eye(3), variance_fraction=1.5)


def test_ict_identity_subspace_is_recovered(ict_model_path, rng):
    faces, _, modes = ict_identities(ict_model_path, rng, k=40, n_modes=10)
    x = faces.reshape(40, -1)
    pca = fit_pca(x, tangent=False)
    assert pca.route == "gram"
    significant = pca.variances > 1e-9 * pca.variances[0]
    assert significant.sum() == 10
    true_basis = np.linalg.qr(modes.reshape(10, -1).T)[0]  # (D, 10)
    # principal angles between spans: all cosines 1
    cosines = np.linalg.svd(true_basis.T @ pca.components[:10].T, compute_uv=False)
    np.testing.assert_allclose(cosines, 1.0, atol=1e-9)
    # tangent-space PCA of the same faces is also a 10-dimensional affine subspace
    tan = fit_pca(x, tangent=True)
    assert (tan.variances > 1e-9 * tan.variances[0]).sum() == 10
