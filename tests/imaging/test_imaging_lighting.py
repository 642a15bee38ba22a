"""SH lighting: basis orthonormality, shading/estimation round trip, Phong estimation."""

import numpy as np

from morphable.imaging.lighting import (
    PhongLighting,
    SHLighting,
    estimate_phong,
    estimate_sh,
    sh_basis,
    sh_from_directional,
    shade,
)


def _sphere_normals(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_sh_basis_is_orthonormal_on_the_sphere(rng):
    y = sh_basis(_sphere_normals(rng, 200_000))
    gram = 4 * np.pi * (y.T @ y) / len(y)
    np.testing.assert_allclose(gram, np.eye(9), atol=0.02)


def test_estimate_sh_recovers_coefficients(rng):
    normals = _sphere_normals(rng, 3000)
    normals[:, 2] = np.abs(normals[:, 2])  # the visible hemisphere only
    albedo = rng.uniform(0.2, 0.9, size=(3000, 3))
    truth = SHLighting(rng.normal(size=(3, 9)) * 0.3 + np.array([3.0] + [0] * 8))
    observed = shade(albedo, normals, truth)
    estimate = estimate_sh(albedo, normals, observed, regularisation=0.0)
    np.testing.assert_allclose(estimate.coefficients, truth.coefficients, atol=1e-8)


def test_directional_sh_approximates_lambert(rng):
    normals = _sphere_normals(rng, 5000)
    d = np.array([0.3, 0.5, 0.8])
    d /= np.linalg.norm(d)
    sh = sh_from_directional(np.full(3, 0.2), np.ones(3), d)
    exact = 0.2 + np.maximum(normals @ d, 0.0)
    approx = sh.irradiance(normals)[:, 0]
    # order 2 smooths the clamped cosine's kink: a few percent on average
    assert np.abs(approx - exact).mean() < 0.04
    assert np.abs(approx - exact).max() < 0.2


def test_ambient_is_neutral(rng):
    albedo = rng.uniform(size=(10, 3))
    normals = _sphere_normals(rng, 10)
    np.testing.assert_allclose(SHLighting.ambient(1.0).shade(albedo, normals), albedo)


def test_phong_estimation_round_trip(rng):
    normals = _sphere_normals(rng, 2000)
    normals[:, 2] = np.abs(normals[:, 2])
    albedo = rng.uniform(0.3, 0.8, size=(2000, 3))
    truth = PhongLighting([0.3, 0.25, 0.2], [0.7, 0.6, 0.6], [0.4, 0.3, 1.0], 0.2, 20.0)
    observed = truth.shade(albedo, normals)
    estimate = estimate_phong(albedo, normals, observed)
    np.testing.assert_allclose(estimate.direction, truth.direction, atol=1e-3)
    np.testing.assert_allclose(estimate.ambient, truth.ambient, atol=1e-3)
    np.testing.assert_allclose(estimate.specular, truth.specular, atol=1e-3)
