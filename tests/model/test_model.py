"""Tests for morphable.model.model: instances, sampling, projection, Mahalanobis, clipping."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from morphable.geometry import TexturedMesh
from morphable.model.model import (
    BoxRegion,
    MahalanobisBall,
    MorphableModel,
    SubModel,
    build_model,
    mahalanobis,
)

FACE_VERTICES = 9409


def _toy_model(rng, n=20, k_shape=4, k_colour=3):
    qs = np.linalg.qr(rng.normal(size=(3 * n, k_shape)))[0]
    qc = np.linalg.qr(rng.normal(size=(3 * n, k_colour)))[0]
    shape = SubModel(rng.normal(size=3 * n) * 50, qs, [16.0, 9.0, 4.0, 1.0][:k_shape])
    colour = SubModel(np.full(3 * n, 0.5), qc, [0.01, 0.004, 0.001][:k_colour])
    tri = np.array([[0, 1, 2], [1, 2, 3]])
    return MorphableModel(shape, colour, tri, landmark_indices=[0, 5], landmark_names=["a", "b"])


def _faces(rng, k=30, n=25, modes=6):
    base = rng.normal(size=(n, 3)) * 60 + [0, 0, 100]
    basis = np.linalg.qr(rng.normal(size=(3 * n, modes)))[0]
    w = rng.normal(size=(k, modes)) * np.linspace(6, 1, modes)
    shapes = base + (w @ basis.T).reshape(k, n, 3)
    cbase = rng.uniform(0.3, 0.7, size=(n, 3))
    cbasis = np.linalg.qr(rng.normal(size=(3 * n, 3)))[0]
    colours = cbase + (rng.normal(size=(k, 3)) * 0.05 @ cbasis.T).reshape(k, n, 3)
    return shapes, colours


def test_instance_is_mean_plus_sigma_scaled_components(rng):
    model = _toy_model(rng)
    mean = model.instance()
    assert isinstance(mean, TexturedMesh)
    np.testing.assert_allclose(mean.points.reshape(-1), model.shape.mean)
    assert mean.colours.dtype == np.uint8 and np.all(mean.colours == 128)
    face = model.instance([0.0, 2.0])
    expected = model.shape.mean + 2.0 * 3.0 * model.shape.basis[:, 1]
    np.testing.assert_allclose(face.points.reshape(-1), expected)
    np.testing.assert_array_equal(face.landmarks.vertex_indices, [0, 5])
    np.testing.assert_allclose(face.landmarks.points, face.points[[0, 5]])
    with pytest.raises(ValueError, match="K <= 4"):
        model.instance(np.zeros(5))


def test_sample_statistics_match_the_model_gaussian(rng):
    model = _toy_model(rng, n=6)
    draws = np.array([model.sample(rng).points.reshape(-1) for _ in range(4000)])
    np.testing.assert_allclose(draws.mean(axis=0), model.shape.mean, atol=0.25)
    b, sd = model.shape.basis, model.shape.stddevs
    covariance = (b * sd**2) @ b.T
    np.testing.assert_allclose(np.cov(draws.T), covariance, atol=1.2)
    # variance along each component (the projections) is sigma_i^2
    proj = (draws - model.shape.mean) @ b
    np.testing.assert_allclose(proj.var(axis=0, ddof=1), sd**2, rtol=0.08)


def test_box_and_ball_clipping_of_samples(rng):
    model = _toy_model(rng)
    box = model.shape.sample_coefficients(rng, n=2000, clip=BoxRegion(3.0))
    assert np.abs(box).max() <= 3.0 and np.isclose(np.abs(box).max(), 3.0)
    ball = MahalanobisBall(0.9)
    c = model.shape.sample_coefficients(rng, n=4000, clip=ball)
    d, p = mahalanobis(c)
    r = np.sqrt(stats.chi2.ppf(0.9, 4))
    assert d.max() == pytest.approx(r)
    assert np.mean(np.isclose(d, r)) == pytest.approx(0.1, abs=0.02)
    assert np.all(p >= 0.1 - 1e-9)
    # radial projection keeps the direction
    raw = np.array([10.0, 0, 0, 10.0])
    clipped = ball.clip(raw)
    np.testing.assert_allclose(clipped / np.linalg.norm(clipped), raw / np.linalg.norm(raw))
    alpha, beta = model.sample_coefficients(rng, clip=BoxRegion(1.0))
    assert np.abs(alpha).max() <= 1 and np.abs(beta).max() <= 1


def test_mahalanobis_of_known_coefficients(rng):
    model = _toy_model(rng)
    c = np.array([1.0, -2.0, 0.5, 2.0])
    face = model.instance(c, [0.3, 0.0, 0.0])
    coeffs = model.project(face.points)
    np.testing.assert_allclose(coeffs.alpha, c, atol=1e-10)
    assert coeffs.beta is None  # colours not given
    d, p = model.mahalanobis(coeffs.alpha)
    assert d == pytest.approx(np.sqrt(1 + 4 + 0.25 + 4))
    assert p == pytest.approx(stats.chi2.sf(9.25, 4))
    # many draws: the tail probability is uniform on [0, 1]
    _, probs = mahalanobis(rng.standard_normal((5000, 4)))
    assert stats.kstest(probs, "uniform").pvalue > 1e-3


def test_project_colours_and_regularisation(rng):
    model = _toy_model(rng)
    face = model.instance([1.0, 0, 0, 0], [1.0, -1.0, 0.5])
    rgb = model.colour.vector([1.0, -1.0, 0.5]).reshape(-1, 3)
    coeffs = model.project(face.points, rgb)
    np.testing.assert_allclose(coeffs.beta, [1.0, -1.0, 0.5], atol=1e-10)
    # uint8 colours of the mesh are used (quantised to 1/255)
    assert np.allclose(model.project(face).beta, [1.0, -1.0, 0.5], atol=0.05)
    reg = model.shape.project(face.points.reshape(-1), regularisation=16.0)
    assert reg[0] == pytest.approx(4.0 * 4.0 / (16.0 + 16.0))  # sigma alpha / (sigma^2 + l)


def test_reconstruct_out_of_subspace_face_is_orthogonal_projection(rng):
    model = _toy_model(rng)
    off = rng.normal(size=model.shape.mean.size)
    x = model.shape.vector([1.0, 1.0, 0, 0]) + off
    rec = model.reconstruct(x.reshape(-1, 3)).points.reshape(-1)
    residual = x - rec
    np.testing.assert_allclose(model.shape.basis.T @ residual, 0, atol=1e-9)
    two = model.reconstruct(x.reshape(-1, 3), n_components=2).points.reshape(-1)
    assert np.linalg.norm(x - two) >= np.linalg.norm(residual) - 1e-9


def test_build_model_in_mm_for_both_tangent_settings(rng):
    shapes, colours = _faces(rng)
    k = len(shapes)
    plain = build_model(shapes, colours, [[0, 1, 2]], tangent=False, sample_ids=map(str, range(k)))
    tan = build_model(shapes, colours, [[0, 1, 2]], tangent=True)
    np.testing.assert_allclose(plain.shape.mean, shapes.reshape(k, -1).mean(axis=0))
    assert plain.shape.tangent_normal is None and tan.shape.tangent_normal is not None
    # both mm: means within a fraction of a mm, leading variances comparable (mm^2)
    assert np.abs(tan.shape.mean - plain.shape.mean).max() < 0.5
    assert tan.shape.variances[0] == pytest.approx(plain.shape.variances[0], rel=0.3)
    assert np.all(tan.colour.mean > 0.2) and np.all(tan.colour.mean < 0.8)
    # training faces reconstruct exactly with all components, either way
    for model in (plain, tan):
        rec = model.reconstruct(shapes[3], colours[3])
        np.testing.assert_allclose(rec.points, shapes[3], atol=1e-8)
        assert np.abs(rec.colours.astype(int) - np.round(colours[3] * 255)).max() <= 1
    assert plain.n_samples == k and plain.sample_ids[-1] == str(k - 1)


def test_build_model_validates(rng):
    shapes, colours = _faces(rng, k=5)
    with pytest.raises(ValueError, match="colours must have shape"):
        build_model(shapes, colours[:, :3], [[0, 1, 2]])
    with pytest.raises(ValueError, match="out of range"):
        build_model(shapes, None, [[0, 1, 99]])
    with pytest.raises(ValueError, match="5 entries"):
        build_model(shapes, None, [[0, 1, 2]], sample_ids=["a"])
    with pytest.raises(ValueError, match="orthonormal"):
        SubModel(np.zeros(6), np.ones((6, 2)), [1.0, 1.0])


def test_ict_model_generalises_held_out_identity(ict_model_path, rng):
    data = np.load(ict_model_path)
    neutral = data["neutral"][:FACE_VERTICES].astype(np.float64)
    modes = data["identity"][:10, :FACE_VERTICES].astype(np.float64)
    w = rng.normal(size=(41, 10))
    faces = neutral + np.einsum("km,mnd->knd", w, modes)
    tri = data["triangles"]
    tri = tri[(tri < FACE_VERTICES).all(axis=1)]
    for tangent in (False, True):
        model = build_model(faces[:40], None, tri, tangent=tangent, n_components=10)
        held_out = faces[40]
        rec = model.reconstruct(held_out, n_components=10)
        error = np.linalg.norm(rec.points - held_out, axis=1).mean()
        assert error < 1e-6, (tangent, error)
        # the projection recovers the generating weights through the sigma-unit scale
        c = model.project(held_out).alpha
        d, p = model.mahalanobis(c)
        assert 0 < p < 1 and d > 0
        mean_err = np.linalg.norm(model.instance().points - neutral, axis=1).mean()
        assert mean_err < 10.0  # 40 samples: the mean is near the neutral face (mm)
