import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from morphable.alignment import optimal_rotation, procrustes
from morphable.transforms import Similarity


def random_rotation(rng, dim):
    q, r = np.linalg.qr(rng.normal(size=(dim, dim)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), dim=st.sampled_from([2, 3]))
def test_recovers_known_similarity(seed, dim):
    rng = np.random.default_rng(seed)
    truth = Similarity(random_rotation(rng, dim), rng.uniform(0.2, 5), rng.normal(0, 100, dim))
    source = rng.normal(0, 30, (25, dim))
    result = procrustes(source, truth.apply(source))
    assert result.transform.allclose(truth, atol=1e-8)
    assert result.residual < 1e-16 * 1e4 * truth.scale**2


def test_reflection_is_excluded_by_default(rng):
    source = rng.normal(0, 10, (30, 3))
    mirrored = source * [-1.0, 1.0, 1.0]
    proper = procrustes(source, mirrored)
    assert not proper.transform.is_reflection
    assert np.linalg.det(proper.transform.rotation) == pytest.approx(1.0)
    improper = procrustes(source, mirrored, allow_reflection=True)
    assert improper.transform.is_reflection
    assert improper.residual < 1e-18 * 1e4 < proper.residual
    rotation = optimal_rotation(source - source.mean(0), mirrored - mirrored.mean(0))
    np.testing.assert_allclose(rotation, proper.transform.rotation, atol=1e-12)


def test_rigid_option_and_noise(rng):
    source = rng.normal(0, 10, (40, 2))
    truth = Similarity(random_rotation(rng, 2), 2.0, [5.0, 1.0])
    noisy = truth.apply(source) + rng.normal(0, 0.1, source.shape)
    result = procrustes(source, noisy)
    assert abs(result.transform.scale - 2.0) < 0.02
    rigid = procrustes(source, noisy, scaling=False)
    assert rigid.transform.scale == 1.0 and rigid.residual > result.residual
    # residual is the summed squared distance after alignment
    expected = ((result.transform.apply(source) - noisy) ** 2).sum()
    assert result.residual == pytest.approx(expected)


def test_bad_input():
    with pytest.raises(ValueError, match="coincide"):
        procrustes(np.ones((4, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="target has 3"):
        procrustes(np.eye(4, 3), np.eye(3))
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        procrustes(np.eye(4, 3), np.eye(4, 2))
    with pytest.raises(ValueError, match="scale"):
        procrustes(np.eye(4, 3), np.zeros((4, 3)))
