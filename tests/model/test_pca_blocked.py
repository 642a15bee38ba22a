"""The blocked Gram route of fit_pca: same PCA as a dense reference, bounded memory, float32."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from morphable.model.pca import fit_pca


def _faces(rng, k=40, dim=600, modes=8):
    base = rng.normal(size=dim) * 60.0
    basis = np.linalg.qr(rng.normal(size=(dim, modes)))[0]
    weights = rng.normal(size=(k, modes)) * (10.0 * 0.7 ** np.arange(modes))
    return base + weights @ basis.T + rng.normal(size=(k, dim)) * 0.05


def _dense_reference(x: np.ndarray, tangent: bool):
    """Thesis eqs. 6.8-6.14 and 6.31 written out densely: mean, components, variances."""
    if tangent:
        unit = x / np.linalg.norm(x, axis=1, keepdims=True)
        f_mean = unit.mean(axis=0)
        dots = unit @ f_mean
        x = unit / dots[:, None] * np.mean(np.linalg.norm(x, axis=1) * dots)
    mean = x.mean(axis=0)
    _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
    return mean, vt, s**2 / (len(x) - 1)


@pytest.mark.parametrize("tangent", [False, True])
@pytest.mark.parametrize("block", [1, 7, 40, 128])
def test_blocked_gram_matches_a_dense_reference(rng, tangent, block):
    x = _faces(rng)
    pca = fit_pca(x, tangent=tangent, block_size=block)
    mean, vt, variances = _dense_reference(x, tangent)
    count = pca.n_components
    assert pca.route == "gram" and count == len(x) - 1
    np.testing.assert_allclose(pca.mean, mean, rtol=0, atol=1e-10)
    np.testing.assert_allclose(pca.variances, variances[:count], rtol=1e-9)
    signs = np.sign(np.sum(pca.components * vt[:count], axis=1))
    # well-separated leading components agree to rounding; all are orthonormal
    np.testing.assert_allclose(pca.components[:8], vt[:8] * signs[:8, None], atol=1e-9)
    np.testing.assert_allclose(pca.components @ pca.components.T, np.eye(count), atol=1e-12)


def test_block_size_changes_only_the_last_bits_and_reruns_are_identical(rng):
    x = _faces(rng, k=50)
    a = fit_pca(x, block_size=8)
    b = fit_pca(x, block_size=50)
    np.testing.assert_allclose(a.components[:8], b.components[:8], atol=1e-10)
    np.testing.assert_allclose(a.variances, b.variances, rtol=1e-10)
    again = fit_pca(x[::-1].copy(), block_size=8)
    assert np.array_equal(a.components, again.components)
    assert np.array_equal(a.mean, again.mean)


def test_truncated_components_equal_the_leading_rows_of_the_full_basis(rng):
    x = _faces(rng)
    full = fit_pca(x)
    five = fit_pca(x, n_components=5)
    np.testing.assert_allclose(five.components, full.components[:5], atol=1e-10)
    assert five.total_variance == pytest.approx(full.total_variance, rel=1e-12)


@pytest.mark.parametrize("tangent", [False, True])
def test_float32_products_agree_with_float64(rng, tangent):
    x = _faces(rng, k=60, dim=3000)
    ref = fit_pca(x, tangent=tangent)
    low = fit_pca(x, tangent=tangent, dtype="float32")
    assert low.components.dtype == np.float64
    np.testing.assert_allclose(low.mean, ref.mean, rtol=1e-12)
    np.testing.assert_allclose(low.variances[:8], ref.variances[:8], rtol=1e-4)
    np.testing.assert_allclose(low.components[:5], ref.components[:5], atol=1e-4)
    np.testing.assert_allclose(low.components @ low.components.T, np.eye(59), atol=1e-10)
    # float32 input is read block by block as well
    from32 = fit_pca(x.astype(np.float32), tangent=tangent)
    np.testing.assert_allclose(from32.variances[:8], ref.variances[:8], rtol=1e-4)
    with pytest.raises(ValueError, match="dtype"):
        fit_pca(x, dtype="float16")


def test_memory_beyond_the_input_is_two_blocks_not_a_copy(rng):
    k, dim = 200, 20_000  # 32 MB of float64 faces
    x = 100.0 + rng.normal(size=(k, dim))
    tracemalloc.start()
    try:
        fit_pca(x, n_components=5, block_size=16)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # blocks of 16 faces (2.6 MB each) and a 200 x 200 Gram matrix; a copy would be 32 MB
    assert peak < 0.4 * x.nbytes, peak


def test_block_size_must_be_positive(rng):
    with pytest.raises(ValueError, match="block_size"):
        fit_pca(_faces(rng), block_size=0)
