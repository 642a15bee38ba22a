import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from morphable.transforms import Similarity, compose


def random_rotation(rng, dim):
    q, r = np.linalg.qr(rng.normal(size=(dim, dim)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def random_similarity(rng, dim):
    return Similarity(random_rotation(rng, dim), rng.uniform(0.1, 10), rng.normal(0, 50, dim))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), dim=st.sampled_from([2, 3]))
def test_inverse_and_compose(seed, dim):
    rng = np.random.default_rng(seed)
    a, b = random_similarity(rng, dim), random_similarity(rng, dim)
    points = rng.normal(0, 100, (20, dim))
    np.testing.assert_allclose(a.inverse().apply(a.apply(points)), points, atol=1e-9)
    np.testing.assert_allclose(a.compose(b).apply(points), b.apply(a.apply(points)), atol=1e-9)
    np.testing.assert_allclose(compose(a, b).apply(points), b.apply(a.apply(points)), atol=1e-9)
    assert not a.compose(b).is_reflection


def test_apply_formula(rng):
    t = random_similarity(rng, 3)
    points = rng.normal(size=(5, 3))
    expected = np.array([t.scale * t.rotation @ p + t.translation for p in points])
    np.testing.assert_allclose(t.apply(points), expected, atol=1e-12)
    homogeneous = np.column_stack([points, np.ones(5)]) @ t.as_matrix().T
    np.testing.assert_allclose(homogeneous[:, :3], expected, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_matrix_round_trip(rng, dim):
    t = random_similarity(rng, dim)
    back = Similarity.from_matrix(t.as_matrix())
    assert back.allclose(t, atol=1e-12)
    assert back.as_matrix().shape == (dim + 1, dim + 1)


def test_from_matrix_rejects_non_similarities():
    shear = np.eye(3)
    shear[0, 1] = 0.5
    with pytest.raises(ValueError, match="scaled rotation"):
        Similarity.from_matrix(shear)
    projective = np.eye(3)
    projective[2, 0] = 0.1
    with pytest.raises(ValueError, match="bottom row"):
        Similarity.from_matrix(projective)
    with pytest.raises(ValueError, match="singular"):
        Similarity.from_matrix(np.diag([0.0, 0.0, 1.0]))


def test_json_round_trip_is_exact(rng):
    t = random_similarity(rng, 3)
    back = Similarity.from_dict(json.loads(json.dumps(t.to_dict())))
    assert np.array_equal(back.rotation, t.rotation)
    assert back.scale == t.scale
    assert np.array_equal(back.translation, t.translation)
    with pytest.raises(ValueError, match="not a similarity"):
        Similarity.from_dict({"type": "tps"})
    with pytest.raises(ValueError, match="lacks"):
        Similarity.from_dict({"type": "similarity", "rotation": np.eye(3).tolist()})


def test_validation():
    with pytest.raises(ValueError, match="orthogonal"):
        Similarity(np.diag([1.0, 2.0, 1.0]))
    with pytest.raises(ValueError, match="scale"):
        Similarity(np.eye(2), 0.0)
    with pytest.raises(ValueError, match="translation"):
        Similarity(np.eye(2), 1.0, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        Similarity.identity(3).apply(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="NaN"):
        Similarity.identity(2).apply(np.array([[0.0, np.nan]]))
    with pytest.raises(ValueError, match="compose"):
        Similarity.identity(2).compose(Similarity.identity(3))


def test_reflection_flag_and_no_aliasing():
    mirror = np.diag([-1.0, 1.0, 1.0])
    t = Similarity(mirror, 2.0)
    assert t.is_reflection
    mirror[1, 1] = 5.0  # the caller's array changes; the transform must not
    assert t.rotation[1, 1] == 1.0
    assert not t.rotation.flags.writeable
    points = np.ones((2, 3))
    t.apply(points)
    np.testing.assert_array_equal(points, 1.0)
